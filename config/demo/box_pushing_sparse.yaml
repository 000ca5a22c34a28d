# Box pushing, temporally sparse reward: MP3-BB (thesis table B.2) at a demo-sized budget (the
# curve rises; the task is not solved at this budget).
experiment: config/experiments/mp3bb_box_pushing_sparse.yaml
iterations: 100
overrides: []
episodes: 10
eval_seed: 1000
checkpoint: best
train_timeout_s: 1800
eval_timeout_s: 600
