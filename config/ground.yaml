# GROUND computer config for `mission push | start | abort | status --config config/ground.yaml`.
# Every key is checked: a typo, a wrong type or a value out of range stops the command (exit 2)
# with a message naming the key. Units: SI (s). Relative paths are relative to this file's folder.

link:                       # Zenoh link to both robots (their link: sections must match this one)
  prefix: litter            # key prefix; each robot pair sharing a network needs its own
  listen: [tls/0.0.0.0:7447]                               # where the ground listens (the ground
                            # commands themselves only connect: they run side by side)
  connect: [tls/192.168.1.11:7447, tls/192.168.1.12:7447]  # robot 1 and robot 2 (their listen endpoints)
  key_file: /etc/litter/link.key   # shared HMAC key, the same file on all three computers:
                            #   openssl rand -hex 32 > link.key && chmod 600 link.key
                            # the ground keeps its message counter next to it (link.key.counter)
  command_max_age_s: 10     # robots refuse commands signed longer ago than this (clocks must agree)
  lease_ms: 1000            # a frozen peer is declared gone after about this long
  multicast_scouting: false # keep false: only the endpoints above are used
  tls:                      # encryption + mutual authentication, the field default (tls/ endpoints above);
    root_ca: /etc/litter/tls/ca.pem      # make the files with scripts/make-link-certs.sh (README, Link)
    cert: /etc/litter/tls/ground.pem     # this computer's certificate (CN ground)
    key: /etc/litter/tls/ground-key.pem  # its private key (mode 600)
    access_control: true    # Zenoh's ACL: each certificate may publish only its own node's keys
  # freshness_s: 1.0        # robots' and ground's messages older/newer than this (sender's clock) are refused
  # plan_max_bytes: 8000000 # plans larger than this are refused before they are read

ack_timeout_s: 10           # mission push: wait this long for both robots to acknowledge the plan
ready_timeout_s: 120        # mission start: wait this long for both robots to reach the start pose
start_lead_s: 5             # mission start: t0 = (time of the start command) + this
start_confirm_timeout_s: 5  # mission start: both must report "executing" within t0 + this
abort_timeout_s: 5          # mission abort: resend until both confirm, at most this long
status_period_s: 0.5        # mission status: table refresh period
replan:                     # re-planning in flight (mission start --replan, mission simulate): planner/replan.py
  lead: 1.0                 # s from a litter estimate to the amendment's switch: both robots check it and vote
                            # meanwhile (their votes must be in limits.amend_vote_margin before the switch)
  max_accel: 0.5            # m/s²: peak horizontal acceleration of the re-aim added to the hook
