/**/planner_node:
  ros__parameters:
    policy_checkpoint: box_pushing_mp3   # a shipped skill (trpl_ros/skills) or a checkpoint path
    episodes: 10
    seed: 0
    deterministic: true
