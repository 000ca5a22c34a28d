# Simulation time. Relative name: a stack in namespace /env0 publishes /env0/clock; nodes of that
# stack that want use_sim_time remap it (--ros-args -r /clock:=/env0/clock). Stacks at the root
# namespace publish /clock.
name: clock
kind: topic
type: rosgraph_msgs/msg/Clock
publishers: [sim_node]
subscribers: [any node with use_sim_time]
rate: every control step (t_k = k * control_dt, integer ns)
qos: {reliability: best_effort, durability: volatile, history: keep_last, depth: 1}
fields:
  clock: {unit: ns, meaning: "t_k of the state just published on joint_states (sec + nanosec)"}
