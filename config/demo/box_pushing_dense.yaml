# Box pushing, dense reward: MP3-BB (thesis table B.2) at a demo-sized budget. The thesis needs
# millions of env steps for success >= 0.8; at this budget expect the learning curve to rise,
# not a solved task. Raise --iterations for more.
experiment: config/experiments/mp3bb_box_pushing_dense.yaml
iterations: 100
overrides: []
episodes: 10
eval_seed: 1000
checkpoint: best
train_timeout_s: 1800
eval_timeout_s: 600
