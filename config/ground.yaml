# GROUND computer config for `mission push | start | abort | status --config config/ground.yaml`.
# Every key is checked: a typo, a wrong type or a value out of range stops the command (exit 2)
# with a message naming the key. Units: SI (s). Relative paths are relative to this file's folder.

link:                       # Zenoh link to both robots (their link: sections must match this one)
  prefix: litter            # key prefix; each robot pair sharing a network needs its own
  listen: [tcp/0.0.0.0:7447]                               # where the ground listens
  connect: [tcp/192.168.1.11:7447, tcp/192.168.1.12:7447]  # robot 1 and robot 2 (their listen endpoints)
  key_file: /etc/litter/link.key   # shared HMAC key, the same file on all three computers:
                            #   openssl rand -hex 32 > link.key && chmod 600 link.key
                            # the ground keeps its message counter next to it (link.key.counter)
  command_max_age_s: 10     # robots refuse commands signed longer ago than this (clocks must agree)
  lease_ms: 1000            # a frozen peer is declared gone after about this long
  multicast_scouting: false # keep false: only the endpoints above are used
  # tls:                    # optional encryption + mutual authentication; then use tls/HOST:PORT endpoints
  #   root_ca: tls/ca.pem   # the CA that signed all three certificates
  #   cert: tls/ground.pem  # this computer's certificate
  #   key: tls/ground-key.pem

ack_timeout_s: 10           # mission push: wait this long for both robots to acknowledge the plan
ready_timeout_s: 120        # mission start: wait this long for both robots to reach the start pose
start_lead_s: 5             # mission start: t0 = (time of the start command) + this
start_confirm_timeout_s: 5  # mission start: both must report "executing" within t0 + this
abort_timeout_s: 5          # mission abort: resend until both confirm, at most this long
status_period_s: 0.5        # mission status: table refresh period
