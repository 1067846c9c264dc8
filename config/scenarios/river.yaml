# River: the rope drifts with the river and lets the litter catch up. The river flows towards -x
# (downstream) at 0.3 m/s on its centreline, slower towards the banks (a parabolic profile across its
# 12 m), with slow eddies. The hook starts 1.5 m downstream of the litter and skims the water
# downstream at 0.15 m/s, so the litter closes in from behind at ~0.15 m/s: robot 1's camera (it looks
# across at the rope and robot 2) sees it beside the rope for several seconds before it arrives,
# time enough to re-aim. The litter's position is a sighting when the plan starts (t = 0) with a
# stated 1-σ of 0.5 m; where it really floats is off by up to 1 m (`mission simulate --fast --runs N`
# draws it per run in a 1 m disc around the prior), so the offline plan misses it unless the rest of
# the hook path is re-aimed at the tracked litter in flight (`--replan on`).
# World: x north (upstream, along the channel), y west, z up.
description: "river: 0.3 m/s current towards -x, the hook drifting downstream at 0.15 m/s as the litter catches up, then ascent"
rope:
  length: 2.8
  mass: 0.25
  hook_length: 0.30
  attach_offset: 0.12
robots:
  mass: 2.0
  min_separation: 1.0         # m: the robots' abort limit (config/robot*.yaml 0.8) + 0.2 m margin
  min_height: 1.0
  max_roll_deg: 15
  max_separation_rate: null
  max_yaw_rate_deg: 30
litter:
  - {prior: [0.0, 0.0, 0.0], sigma: 0.5,       # true: the prior in one flight; sweeps draw it within 1 m
     drift: [-0.3, 0.0], drift_sigma: 0.1}     # the current the team measured at the site (m/s)
weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [-1.5, 0.0, 0.0]     # 1.5 m downstream of the prior
  max_accel: 0.25
  segments:
    - line: {velocity: [-0.15, 0.0, 0.0], duration: 36.0}   # the litter (0.3 m/s less the downwash
                                                            # pushing it back) catches up in 10-30 s
    - line: {velocity: [-0.15, 0.0, 0.1], duration: 6.0}
simulation:
  surface: water
  current:
    velocity: [-0.3, 0.0, 0.0]  # m/s on the centreline, towards -x
    profile: parabolic          # 0 at the banks
    centerline: [0.0, 0.0]
    width: 12.0                 # m, bank to bank
    eddy_std: 0.02              # m/s
    eddy_time_constant: 5.0     # s
  litter:
    release: start              # the litter is where the scenario says when the plan starts
    sweep_radius: 1.0           # m: sweeps (--runs N) draw the true position in this disc around the prior
                                # (one flight: at the prior)
