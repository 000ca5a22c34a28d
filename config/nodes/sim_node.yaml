# sim_node alone in realtime mode (a demo, or a robot-like stand for an external controller).
/**/sim_node:
  ros__parameters:
    task: reach_dense
    task_overrides: '{"horizon": 100000}'
    mode: realtime
    realtime_factor: 1.0
    watchdog_s: 0.05
