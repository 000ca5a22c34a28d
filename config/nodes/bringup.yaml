# bringup: one stack (sim + controller + planner) at the root namespace, lockstep, evaluating a
# checkpoint. For several stacks feeding one learner: stacks: ["/env0", "/env1"].
stacks: ["/"]
stack_nodes: [sim_node, controller_node, planner_node]
shared_nodes: []
params_file: suite.yaml
node_args:
  planner_node: ["-p", "policy_checkpoint:=box_pushing_mp3", "-p", "episodes:=10", "-p", "deterministic:=true"]
stop_timeout_s: 5.0
