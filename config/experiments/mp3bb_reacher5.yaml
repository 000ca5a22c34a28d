# MP3-BB on the five-joint reacher (trpl_ros.sim.reacher5, thesis appendix B.2.1) through the MP
# wrapper: as mp3bb_reacher.yaml with one ProDMP dof per joint. Context: the target x, y
# (observation 10:11); the PD controller reads q, qd of the five arm joints from data (qpos /
# qvel 0:4), same gains as the two-link reacher (same motors: gear 200, armature 1).
# trpl_ros/Reacher5Sparse-v0 (--set env.id=...) has the thesis' sparse reward built in (keep
# env.reward: dense there: the env's own reward is already the sparse one).
# Benchmarked at 5e5 env steps, 3 seeds, against PPO (docs/mp_wrapper.md, figures reacher5_dense /
# reacher5_sparse of bench/bench_mp3.py); not tuned.
name: mp3bb_reacher5
seed: 0
env:
  id: trpl_ros/Reacher5-v0
  reward: dense
  context:
    indices: [10, 11]        # target x, y (m)
  controller:
    type: pd
    kp: [2.0, 2.0, 2.0, 2.0, 2.0]
    kd: [0.2, 0.2, 0.2, 0.2, 0.2]
    state: mujoco
    position_indices: [0, 1, 2, 3, 4]
    velocity_indices: [0, 1, 2, 3, 4]
task:
  replan_every: null
mp:
  type: prodmp
  num_basis: 0
  goal_scale: 1.0
  relative: true
policy:
  hidden: [32, 32]
  activation: tanh
  init_std: 1.0
  normalize_obs: true
value:
  use_critic: false
algorithm:
  name: mp3
  surrogate: trpl
  projection: kl
  mean_bound: 0.2
  cov_bound: 0.005
  trust_region_coef: 10.0
  epochs: 100
  num_minibatches: 1
  lr: 1.0e-3
  gamma: 1.0
  max_grad_norm: null
trainer:
  iterations: 100
  samples_per_iteration: 64
  eval_every: 10
  eval_episodes: 20
  checkpoint_every: 10
  out_dir: runs/mp3bb_reacher5
  progress_bar: false
  tensorboard: false
