# LONGER copy of grass_straight-short.yaml (litter 9 m ahead: a 25 s flight) for tests that need the
# robots executing for longer than an attack lasts (tests/test_link_attacks.py).
# Grass field, straight sweep (paper, "Grass field validation experiment" and ablation a):
# the hook moves along +y at 0.5 m/s until it is closest to the litter, then keeps moving forward
# while ascending at 0.1 m/s to lift it. World frame: x north, y west, z up; the ground/water is z = 0.
description: "grass field: straight sweep along +y to the litter, then forward ascent"
rope:
  length: 2.8          # m
  mass: 0.25           # kg
  hook_length: 0.30    # m, the middle piece carrying the hooks
  attach_offset: 0.12  # m, robot CoM above its attachment point
robots:
  mass: 2.0                   # kg, each robot with battery and camera
  min_separation: 0.8         # m between the attachment points (two ~0.5 m frames plus margin)
  min_height: 1.0             # m, lowest allowed CoM height
  max_roll_deg: 15            # roll the robots may spend on the rope's pull
  max_separation_rate: null   # m/s; null = the paper's per-step problem
  max_yaw_rate_deg: 30
litter: [-3.6, 12.0, 0.0]
weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [-3.6, 3.0, 0.0]     # the hook touches the ground/water at z = 0
  litter_tolerance: 0.3       # m: `until: litter` must pass this close
  segments:
    - line: {velocity: [0.0, 0.5, 0.0], until: litter}
    - line: {velocity: [0.0, 0.5, 0.1], duration: 4.0}   # lift the litter to 1 m
