# One record per episode; bytes are a safetensors file (never pickle), metadata is JSON.
name: learner/episodes
kind: topic
type: std_msgs/msg/UInt8MultiArray
publishers: [planner_node]
subscribers: [learner_node]
rate: end of each episode
qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 100}
fields:
  data: {meaning: "safetensors bytes"}
  tensors:
    observations: {shape: "[segments, obs_dim]", dtype: float64, meaning: "observation at each segment start"}
    weights: {shape: "[segments, act_dim]", dtype: float64, meaning: "MP weights sampled by the behaviour policy"}
    log_probs: {shape: "[segments]", dtype: float64, meaning: "behaviour log-probability of each weight vector"}
    segment_returns: {shape: "[segments]", dtype: float64, meaning: "sum of rewards of each segment"}
    segment_steps: {shape: "[segments]", dtype: int64, meaning: "control step at each segment start"}
  metadata:
    json: {meaning: "JSON object: source (namespace), sequence (per source, from 0, +1 per episode), policy_version, episode_return, success, steps, deterministic"}
