# MP3 (replanning) on box pushing, temporal sparse reward: thesis table B.2, column MP3.
# ProDMP 4 basis + goal per joint, replanning every 25 of 100 steps, conditioned on the last
# desired state; 160 segment samples (= 40 episodes) per iteration.
# Not in table B.2 (choices here): weights/goal scale 0.3 rad per unit output, GAE lambda 1.0
# over segments (the table says n.a.; 1.0 = Monte-Carlo segment returns minus V), the learning
# core's gradient clip 0.5.
name: mp3_box_pushing_temporal_sparse
seed: 0
task:
  name: box_pushing_temporal_sparse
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
  hidden: [128, 128]
  activation: relu
  init_std: 1.0
  normalize_obs: false
value:
  use_critic: true
  hidden: [32, 32]
  activation: relu
  normalize_targets: true
algorithm:
  name: mp3
  surrogate: trpl
  projection: kl
  mean_bound: 0.05
  cov_bound: 0.0005
  trust_region_coef: 10.0
  gamma: 1.0
  gae_lambda: 1.0
  epochs: 20
  value_epochs: 10
  num_minibatches: 1
  lr: 3.0e-4
  value_lr: 3.0e-4
trainer:
  iterations: 3000
  samples_per_iteration: 160
  eval_every: 25
  eval_episodes: 20
  checkpoint_every: 25
  out_dir: runs/mp3_box_pushing_temporal_sparse
