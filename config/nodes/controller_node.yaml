/**/controller_node:
  ros__parameters:
    task: reach_dense
    task_overrides: "{}"
    gains: task
    require_trajectory: false
