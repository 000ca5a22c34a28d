# Vlearn in MP weight space (trpl_ros.learning.trainers.mp3_vlearn) on box pushing, dense reward, with
# replanning: the MP3 task and ProDMP of table B.2 (4 basis + goal per joint, replanning every
# 25 of 100 steps, observation = full state + t/T), the Vlearn learner of table C.1 (batch 64,
# buffer 5e5, lr 5e-4, eps_mu 0.1, eps_Sigma 0.0005, policy update interval 2, [256, 256] relu,
# trust-region weight 10, twin critics with tau 5e-3). Off-policy: learner_node in topic mode
# keeps the episodes of every policy version. gamma is per segment (1.0, as MP3's).
# Not benchmarked: no figure for this config yet.
name: mp3_vlearn_box_pushing_dense
seed: 0
task:
  name: box_pushing_dense
  replan_every: 25
  condition_on_desired: true
  observation: full
  append_phase: true
  num_workers: 2
mp:
  type: prodmp
  num_basis: 4
  weights_scale: 0.3
  goal_scale: 0.3
  relative: true
policy:
  hidden: [256, 256]
  activation: relu
  init_std: 1.0
  normalize_obs: true
value:
  hidden: [256, 256]
  activation: relu
algorithm:
  name: mp3_vlearn
  gamma: 1.0
  lr: 5.0e-4
  critic_lr: 5.0e-4
  batch_size: 64
  buffer_size: 500000
  updates_per_epoch: 100
  policy_update_interval: 2
  polyak: 5.0e-3
  projection: kl
  mean_bound: 0.1
  cov_bound: 0.0005
  trust_region_coef: 10.0
trainer:
  iterations: 3000
  samples_per_iteration: 160
  eval_every: 25
  eval_episodes: 20
  checkpoint_every: 25
  out_dir: runs/mp3_vlearn_box_pushing_dense
