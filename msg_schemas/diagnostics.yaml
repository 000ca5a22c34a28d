# Node health, the ROS convention (diagnostic_aggregator, rqt_robot_monitor and Foxglove read it): every trpl_ros node publishes one DiagnosticStatus a second on the absolute topic /diagnostics, whatever its namespace. Level WARN while the node refuses messages (the endpoints and counts of the last second in the message) or, for sim_node, while the realtime watchdog holds the arm; OK otherwise.
name: diagnostics
kind: topic
type: diagnostic_msgs/msg/DiagnosticArray
publishers: [sim_node, controller_node, planner_node, learner_node, goal_switch_node]
subscribers: [any monitor]
rate: 1 Hz per node
qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
fields:
  status[0].name: {meaning: "the node's fully qualified name (/env0/sim_node)"}
  status[0].values: {meaning: "the node's ~/stats snapshot flattened (dotted keys; arrays longer than 16 left out): refused.<endpoint> counts, episode, step, policy version, iteration, ...; rate_hz of the node's main counter (sim: steps, controller: answered states, planner: episodes started, learner: iterations); sim_node adds watchdog (ok / safe hold) and missed_cycles"}
