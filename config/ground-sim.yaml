# GROUND config for the SIMULATION on this machine (loopback only), with config/robot1-sim.yaml and
# config/robot2-sim.yaml: `mission push PLAN.json --config config/ground-sim.yaml`, then start, status...
# Every key is checked (exit 2 naming the key). Relative paths are relative to this file's folder.

link:
  prefix: litter            # must match the robots' configs
  listen: [tcp/127.0.0.1:7450]                      # the ground (robot 1: 7451, robot 2: 7452)
  connect: [tcp/127.0.0.1:7451, tcp/127.0.0.1:7452]
  key_file: sim-keys/link.key   # shared HMAC key, generated on first use by whichever node starts first
  generate_key: true        # simulation only: never set on a real deployment (distribute the key instead)
  command_max_age_s: 10
  lease_ms: 1000
  multicast_scouting: false

ack_timeout_s: 10
ready_timeout_s: 120
start_lead_s: 3
start_confirm_timeout_s: 5
abort_timeout_s: 5
status_period_s: 0.5
