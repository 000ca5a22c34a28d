# One JSON object per policy update: the trainer's metrics plus the learner's episode counts (learner/episodes_accepted, _stale, _lost, _duplicate, ...), learner/last_sequence and learner/accepted_by_source per stack.
name: learner/metrics
kind: topic
type: std_msgs/msg/String
publishers: [learner_node]
subscribers: [any]
rate: after every policy update
qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 10}
fields:
  data: {meaning: "JSON object of namespaced metrics (charts/..., losses/..., learner/...)"}
