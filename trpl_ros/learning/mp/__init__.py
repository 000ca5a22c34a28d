"""Movement primitives: ProMP and ProDMP, batched and stateless, shapes [*batch, time, dof].

``mp.trajectory(params, times, init_time, init_pos, init_vel) -> (pos, vel)`` is the one entry
point both share; docs/mp.md lists the conventions.
"""

from trpl_ros.learning.mp.prodmp import ProDMP
from trpl_ros.learning.mp.promp import ProMP

__all__ = ["ProDMP", "ProMP"]
