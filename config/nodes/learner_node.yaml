# learner_node parameters (ros__parameters; the /** wildcard matches any namespace).
/**/learner_node:
  ros__parameters:
    # MP3 experiment YAML (algorithm.name: mp3): task, replanning interval (null = MP3-BB), MP,
    # policy, TRPL/PPO update, trainer (iterations, samples_per_iteration, checkpoint_every, out_dir);
    # or algorithm.name: mp3_vlearn (e.g. config/experiments/mp3_vlearn_box_pushing_dense.yaml):
    # off-policy Vlearn, which in topic mode also learns from episodes of older policy versions.
    config: config/experiments/mp3bb_reach.yaml
    # train --set style overrides, applied to the config (and to a resumed checkpoint's config).
    overrides: ["trainer.progress_bar=false"]
    # local: in-process rollouts (the fast path, what `train` runs);
    # topic: episodes from learner/episodes (planner_node stacks, any namespaces).
    rollouts: local
    # "" (new run) | a checkpoint path | auto (<out_dir>/checkpoints/latest.safetensors if present).
    resume: ""
    out_dir: ""          # "" = the config's trainer.out_dir
    seed: -1             # -1 = the config's seed
    iterations: 0        # 0 = the config's trainer.iterations
    on_done: exit        # exit | stay (keep serving the final policy, transient_local)
    # on_done: exit blocks until learner/policy has matched at least exit_min_readers readers
    # (e.g. the planners you started; discovery can take seconds) and every matched reader of
    # learner/policy and learner/metrics acked the last message: at most exit_delivery_timeout_s,
    # then one warning line and exit anyway.
    exit_min_readers: 0
    exit_delivery_timeout_s: 10.0
