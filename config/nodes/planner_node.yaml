/**/planner_node:
  ros__parameters:
    policy_checkpoint: runs/mp3_box_pushing_dense/checkpoints/latest.safetensors
    episodes: 10
    seed: 0
    deterministic: true
