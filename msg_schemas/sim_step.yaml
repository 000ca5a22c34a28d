# While paused: advance exactly one control step with the command held for the current state.
name: sim/step
kind: service
type: std_srvs/srv/Trigger
servers: [sim_node]
clients: [any]
fields:
  response.success: {meaning: "true if one control step was taken (only while paused)"}
  response.message: {format: "episode:<n>/step:<k>"}
