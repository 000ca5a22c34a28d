# TRPL (frob projection) on Gymnasium MuJoCo tasks with the thesis' table A.1 values:
# 2048 samples / iteration, gamma 0.99, GAE lambda 0.95, eps_mu 0.03, eps_Sigma 0.001,
# 20 epochs at lr 5e-5, critic 10 epochs at lr 4.5e-4, minibatch 32 (64 minibatches),
# trust-region weight 8, [64, 64] tanh, normalized observations, raw rewards, no clipping.
# 488 iterations ~ 1e6 steps. Use --set env.id=Hopper-v5.
name: trpl_frob_mujoco
env: {id: HalfCheetah-v5, num_envs: 1}
policy: {hidden: [64, 64], activation: tanh}
value: {hidden: [64, 64], activation: tanh}
algorithm: {surrogate: trpl, projection: frob, mean_bound: 0.03, cov_bound: 0.001, trust_region_coef: 8.0,
            gamma: 0.99, gae_lambda: 0.95, epochs: 20, value_epochs: 10, num_minibatches: 64, lr: 5.0e-5,
            value_lr: 4.5e-4, max_grad_norm: 0.5, normalize_rewards: false}
trainer: {iterations: 488, samples_per_iteration: 2048, eval_every: 10, eval_episodes: 5, out_dir: runs/trpl_frob_mujoco}
