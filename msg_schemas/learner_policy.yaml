# The current policy, versioned (metadata iteration = version); transient_local so a late planner gets the latest. Shared by all stacks: planner_node subscribes <learner_ns>/learner/policy (default /learner/policy).
name: learner/policy
kind: topic
type: std_msgs/msg/UInt8MultiArray
publishers: [learner_node]
subscribers: [planner_node]
rate: after every policy update
qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
fields:
  data: {meaning: "safetensors bytes of the policy/* tensors, the same payload as a checkpoint's policy (MP3Trainer.policy_payload); header metadata 'trpl_ros' is JSON with format, iteration (= the version), config and skill (what planner_node rebuilds the MP and policy from)"}
