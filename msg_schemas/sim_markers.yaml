# The task scene as markers in the world frame, for viewers: the goal (box pushing: a translucent box with its yaw; reach: a sphere), the box and the rod tip. Published at the first state of every episode and then at most every markers_period_s of wall time (sim_node parameter); after a goal change the next marker message shows the new goal.
name: sim/markers
kind: topic
type: visualization_msgs/msg/MarkerArray
publishers: [sim_node]
subscribers: [any viewer]
rate: episode start, then at most every markers_period_s (0.1 s) of wall time
qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 1}
fields:
  markers: {meaning: "namespaces goal, box (box pushing only), rod_tip; header.frame_id world, header.stamp the sim time t_k of the state they show"}
