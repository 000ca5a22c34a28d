# PPO on the built-in 2-D point mass (20 steps, time-limit truncation bootstrapped).
name: ppo_pointmass_tiny
seed: 0
env: {id: trpl_ros/PointMass-v0, num_envs: 8}
policy: {hidden: [32, 32]}
value: {hidden: [32, 32]}
algorithm: {surrogate: ppo, gamma: 0.99, num_minibatches: 4}
trainer: {iterations: 30, samples_per_iteration: 320, eval_every: 5, eval_episodes: 16, out_dir: runs/ppo_pointmass_tiny}
