# Box pushing with a goal switch during the episode: MP3 with replanning (thesis table B.2, the
# dense MP3 config on the goal-switching task; only a replanning agent can react to the switch).
experiment: config/experiments/mp3_box_pushing_dense.yaml
iterations: 60
overrides: ["task.name=box_pushing_goal_switch"]
episodes: 10
eval_seed: 1000
checkpoint: best
train_timeout_s: 1800
eval_timeout_s: 600
