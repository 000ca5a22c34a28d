# ros__parameters of the node suite; the /** wildcard also matches namespaced stacks (/env0/...).
/**/sim_node:
  ros__parameters:
    task: box_pushing_dense
    task_overrides: "{}"
    seed: 0
    mode: lockstep
    auto_start: false
    resend_after_s: 0.5
    watchdog_s: 0.05
/**/controller_node:
  ros__parameters:
    task: box_pushing_dense
    task_overrides: "{}"
    gains: task
    require_trajectory: true
    use_ruckig: false
    publish_diagnostics: true
/**/planner_node:
  ros__parameters:
    policy_checkpoint: ""
    episodes: 0
    seed: 0
    deterministic: false
