# One record per episode; bytes are a safetensors file (never pickle), metadata is JSON.
# transient_local: a learner (or probe) whose subscription matches after a record went out still
# gets the last 100 records, so none is lost to discovery order; sequence numbers catch the rest.
# Shared by all stacks: planner_node publishes <learner_ns>/learner/episodes (default /learner/episodes).
name: learner/episodes
kind: topic
type: std_msgs/msg/UInt8MultiArray
publishers: [planner_node]
subscribers: [learner_node]
rate: end of each episode
qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 100}
fields:
  data: {meaning: "safetensors bytes"}
  tensors:
    obs: {shape: "[segments, obs_dim]", dtype: float32, meaning: "policy input at each segment start (as the behaviour policy saw it)"}
    actions: {shape: "[segments, act_dim]", dtype: float32, meaning: "MP weights drawn by the behaviour policy"}
    mean: {shape: "[segments, act_dim]", dtype: float32, meaning: "behaviour policy mean"}
    cov: {shape: "[segments, act_dim] or [segments, act_dim, act_dim]", dtype: float32, meaning: "behaviour covariance (variances if diagonal)"}
    log_probs: {shape: "[segments]", dtype: float32, meaning: "log pi_old(w | s)"}
    segment_returns: {shape: "[segments]", dtype: float64, meaning: "sum of the rewards of each segment"}
    segment_steps: {shape: "[segments]", dtype: int64, meaning: "control step k at each segment start"}
  metadata:
    trpl_episode: {meaning: "JSON object: source (namespace), sequence (per source, from 0, +1 per record), policy_version, episode_index, episode_return, steps, success, diverged, deterministic, final_position_error_m, final_rotation_error_rad"}
