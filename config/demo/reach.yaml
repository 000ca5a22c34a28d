# The default demo: MP3-BB on reach (temporally sparse reward), the tuned config of
# config/experiments/mp3bb_reach.yaml. 150 iterations took 2 min 52 s in-process on the 2-core
# machine (eval success 0.95 on 20 contexts at the end, 0.8-0.9 from iteration 80 on); 250 give
# margin for the >= 0.9 goal on fresh evaluation contexts.
experiment: config/experiments/mp3bb_reach.yaml
iterations: 250
overrides: []
episodes: 20
eval_seed: 1000
checkpoint: best
train_timeout_s: 1200
eval_timeout_s: 600
