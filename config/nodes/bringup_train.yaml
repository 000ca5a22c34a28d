# bringup: train MP3 on box pushing over ROS: two lockstep stacks (/env0, /env1; own seeds) feed
# one learner in topic mode (config/nodes/suite.yaml); the learner's policy reaches both planners
# on /learner/policy after every update. `bringup config/nodes/bringup_train.yaml`
stacks: ["/env0", "/env1"]
stack_nodes: [sim_node, controller_node, planner_node]
shared_nodes: [learner_node]
params_file: suite.yaml
node_args:
  learner_node: ["-p", "out_dir:=runs/mp3_box_pushing_dense_ros"]
  env1/planner_node: ["-p", "seed:=1"]
stop_timeout_s: 10.0
