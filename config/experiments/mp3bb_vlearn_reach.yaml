# Vlearn in MP weight space (trpl_ros.learning.trainers.mp3_vlearn) on the demo's reach task, MP3-BB:
# one ProDMP goal (7 weights) per episode from the goal context. Off-policy: the last 10 iterations stay
# in the replay buffer; the learner node also trains this from /learner/episodes of any policy
# version. Table C.1 values where they carry over (batch 64, twin critics, tau 5e-3,
# policy update interval 2, trust-region weight 10); the trust-region bounds and the small
# networks are the on-policy reach config's (mp3bb_reach.yaml), so the two compare directly.
# Tuned here (60 iterations, seed 0, eval success / final error): a buffer of the last 10
# iterations, 200 updates per epoch and lr 1e-3 reached 0.5 / 2.5 cm where the whole history,
# 100 updates and lr 5e-4 reached 0.0 / 8.3 cm.
name: mp3bb_vlearn_reach
seed: 0
task:
  name: reach_sparse
  replan_every: null
  num_workers: 0
mp:
  type: prodmp
  num_basis: 0
  goal_scale: 0.15
  relative: true
policy:
  hidden: [32, 32]
  activation: tanh
  init_std: 1.0
  normalize_obs: true
value:
  hidden: [64, 64]
  activation: relu
algorithm:
  name: mp3_vlearn
  gamma: 1.0
  lr: 1.0e-3
  critic_lr: 1.0e-3
  batch_size: 64
  buffer_size: 640
  updates_per_epoch: 200
  policy_update_interval: 2
  polyak: 5.0e-3
  projection: kl
  mean_bound: 0.2
  cov_bound: 0.005
  trust_region_coef: 10.0
trainer:
  iterations: 150
  samples_per_iteration: 64
  eval_every: 10
  eval_episodes: 20
  checkpoint_every: 10
  out_dir: runs/mp3bb_vlearn_reach
  progress_bar: false
  tensorboard: false
