# Vlearn on the built-in 2-D point mass (20 steps, optimum: straight to the origin at full
# speed). Table C.1 values except the sizes: [32, 32] networks, 4 envs (4 transitions per update),
# 250 updates per epoch, 4 epochs (4000 env steps, seconds on a laptop). Used by the tests.
name: vlearn_pointmass_tiny
seed: 0
env: {id: trpl_ros/PointMass-v0, num_envs: 4}
policy: {hidden: [32, 32], activation: relu}
value: {hidden: [32, 32], activation: relu}
algorithm:
  name: vlearn
  batch_size: 64
  buffer_size: 100000
  updates_per_epoch: 250
  policy_update_interval: 2
  mean_bound: 0.1
  cov_bound: 0.0005
  trust_region_coef: 10.0
trainer:
  iterations: 4
  eval_every: 1
  eval_episodes: 16
  checkpoint_every: 1
  out_dir: runs/vlearn_pointmass_tiny
