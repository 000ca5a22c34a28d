# Starts a new episode. The context (goal) comes from the sim_node parameter reset_context
# (double array; empty = sample from the task with the sim's seeded generator), set through the
# standard <sim_node>/set_parameters service before calling reset, so the order is guaranteed.
name: sim/reset
kind: service
type: std_srvs/srv/Trigger
servers: [sim_node]
clients: [planner_node, any]
fields:
  response.success: {meaning: "false if the context was rejected (wrong size, NaN/inf)"}
  response.message: {format: "episode:<n>", meaning: "the new episode; its state at t = 0 is published right after"}
