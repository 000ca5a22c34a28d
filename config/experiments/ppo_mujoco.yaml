# PPO on Gymnasium MuJoCo tasks with the thesis' table A.1 values (PPO column): 2048 samples /
# iteration (one env), gamma 0.99, GAE lambda 0.95, 10 epochs, lr 3e-4, critic lr 2.5e-4,
# minibatch 64 (32 minibatches), [64, 64] tanh, normalized observations and rewards (clip 10),
# critic clip 0.2, ratio clip 0.2. 488 iterations ~ 1e6 steps. Use --set env.id=Hopper-v5.
name: ppo_mujoco
env: {id: HalfCheetah-v5, num_envs: 1}
policy: {hidden: [64, 64], activation: tanh, obs_clip: 10.0}
value: {hidden: [64, 64], activation: tanh}
algorithm: {surrogate: ppo, gamma: 0.99, gae_lambda: 0.95, epochs: 10, value_epochs: 10, num_minibatches: 32,
            lr: 3.0e-4, value_lr: 2.5e-4, max_grad_norm: 0.5, normalize_rewards: true, reward_clip: 10.0,
            clip_ratio: 0.2, clip_value: 0.2}
trainer: {iterations: 488, samples_per_iteration: 2048, eval_every: 10, eval_episodes: 5, out_dir: runs/ppo_mujoco}
