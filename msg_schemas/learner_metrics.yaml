name: learner/metrics
kind: topic
type: std_msgs/msg/String
publishers: [learner_node]
subscribers: [any]
rate: after every policy update
qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 10}
fields:
  data: {meaning: "JSON object of namespaced metrics (charts/..., losses/..., learner/...)"}
