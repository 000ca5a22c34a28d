# MP3-BB-PPO on box pushing, dense reward: thesis table B.2, column MP3-BB-PPO (the ablation
# without exact trust regions): 160 episodes per iteration, 100 epochs, lr 1e-4, ratio clip 0.2,
# critic clip 0.2, [128, 128] tanh, ProMP 5 basis + 1 zero basis.
name: mp3bb_ppo_box_pushing_dense
seed: 0
task:
  name: box_pushing_dense
  replan_every: null
  observation: context
  num_workers: 2
mp:
  type: promp
  num_basis: 5
  num_basis_zero_start: 1
  weights_scale: 0.3
  relative: true
policy:
  hidden: [128, 128]
  activation: tanh
  init_std: 1.0
  normalize_obs: false
value:
  use_critic: true
  hidden: [32, 32]
  activation: tanh
algorithm:
  name: mp3
  surrogate: ppo
  clip_ratio: 0.2
  clip_value: 0.2
  gamma: 1.0
  gae_lambda: 1.0
  epochs: 100
  value_epochs: 100
  num_minibatches: 1
  lr: 1.0e-4
  value_lr: 1.0e-4
trainer:
  iterations: 1250
  samples_per_iteration: 160
  eval_every: 25
  eval_episodes: 20
  checkpoint_every: 25
  out_dir: runs/mp3bb_ppo_box_pushing_dense
