# Moves the task's goal mid-episode (any node may publish). sim_node puts it in force from the control step after the current state's, or from the step header.stamp names if later; that step's observation shows it and the rewards from it on score it. Refused (one throttled line, counted as goals_refused in the sim_node stats; the goal in force stays) when non-finite, in another frame, outside the task's goal range, after the episode's last step, or with no episode running.
name: task/goal
kind: topic
type: geometry_msgs/msg/PoseStamped
publishers: [any]
subscribers: [sim_node]
rate: any (an event; a goal lasts until the next one or the episode's end)
qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
fields:
  header.frame_id: {value: world, meaning: "MuJoCo's world frame = the Panda base frame (trpl_ros.robot.WORLD_FRAME); any other frame is refused"}
  header.stamp: {unit: ns, meaning: "sim time t of the episode from which the goal holds: step ceil(t / control_dt), at the earliest the step after the current state's (0 = the next control step); a goal for the same step replaces the earlier one"}
  pose.position: {unit: m, meaning: "box pushing: box-origin target, x in [0.3, 0.6], y in [-0.45, 0.45] (the context ranges, inside the table), z = 0 +- 1 mm; reach: rod-tip target inside the goal box [0.40, 0.55] x [-0.15, 0.15] x [0.20, 0.35]"}
  pose.orientation: {meaning: "unit quaternion (norm 1 +- 1e-6); box pushing: the box's target yaw, a turn about z only (x, y within 1e-6 of 0); reach: unused"}
