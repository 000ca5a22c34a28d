# Reward and end flags of step k (t_k -> t_{k+1}); the last step also carries the final errors.
name: task/reward
kind: topic
type: std_msgs/msg/Float64MultiArray
publishers: [sim_node]
subscribers: [planner_node]
rate: after every control step, right after the state of the next step (or alone at the episode end)
qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 100}
fields:
  layout.dim: {meaning: "one dim labelled 'episode:<n>/step:<k>' (k = index of the step taken)"}
  data: {size: "6, or 8 at the episode's last step", meaning: "[k, reward, terminated (0/1), truncated (0/1), success (0/1), diverged (0/1), final_position_error_m, final_rotation_error_rad]"}
layout:  # data, in order (trpl_ros.nodes.task_codec packs and unpacks by these names)
  - {name: step, type: int}
  - {name: reward, type: float}
  - {name: terminated, type: bool}
  - {name: truncated, type: bool}
  - {name: success, type: bool}
  - {name: diverged, type: bool}
  - {name: final_position_error_m, type: float, last_step: true}
  - {name: final_rotation_error_rad, type: float, last_step: true}
