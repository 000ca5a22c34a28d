# Step-based Vlearn on trpl_ros/PandaReachDense-v0 with the thesis' Gymnasium values (table C.1,
# Vlearn column; see vlearn_mujoco.yaml for the list): one env step per update, batch 64,
# buffer 5e5, gamma 0.99, eps_mu 0.1, eps_Sigma 0.0005 (KL), 1000 updates per epoch, lr 5e-4,
# policy update interval 2, Polyak 5e-3, trust-region weight 10, [256, 256] relu, tanh squashing
# into the torque box, layer norm after the first linear layer. 1000 epochs = 1e6 env steps.
name: vlearn_reach
seed: 0
env: {id: trpl_ros/PandaReachDense-v0, num_envs: 1}
policy: {hidden: [256, 256], activation: relu, cov_type: diag, contextual_std: false, init_std: 1.0,
         normalize_obs: true}
value: {hidden: [256, 256], activation: relu}
algorithm:
  name: vlearn
  critic_loss: vlearn
  gamma: 0.99
  lr: 5.0e-4
  critic_lr: 5.0e-4
  batch_size: 64
  buffer_size: 500000
  updates_per_epoch: 1000
  learning_starts: 0
  policy_update_interval: 2
  polyak: 5.0e-3
  truncation: 1.0
  projection: kl
  mean_bound: 0.1
  cov_bound: 0.0005
  trust_region_coef: 10.0
  normalize_advantages: true
  squash: true
  layer_norm: true
  max_grad_norm: null
trainer:
  iterations: 1000
  eval_every: 10
  eval_episodes: 20
  checkpoint_every: 10
  out_dir: runs/vlearn_reach
