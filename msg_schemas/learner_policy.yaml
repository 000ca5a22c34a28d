name: learner/policy
kind: topic
type: std_msgs/msg/UInt8MultiArray
publishers: [learner_node]
subscribers: [planner_node]
rate: after every policy update
qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
fields:
  data: {meaning: "safetensors bytes of the policy, the same payload as a checkpoint's policy file; metadata 'json' holds version and policy config"}
