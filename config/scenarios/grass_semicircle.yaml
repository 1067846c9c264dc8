# Grass field, semicircle (paper, ablation b): the hook circles counter-clockwise about the origin
# at 0.5 m/s from [4, 0, 0] until it is closest to the litter at [0, 4, 0], then ascends vertically
# at 0.1 m/s (the yaw is held while it moves only vertically). World: x north, y west, z up.
description: "grass field: quarter arc to the litter about the origin, then vertical ascent"
rope:
  length: 2.8
  mass: 0.25
  hook_length: 0.30
  attach_offset: 0.12
robots:
  mass: 2.0
  min_separation: 1.0         # m between the attachment points: the robots' abort limit
                              # (config/robot*.yaml limits.min_separation 0.8) + 0.2 m margin
  min_height: 1.0
  max_roll_deg: 15
  max_separation_rate: null
  max_yaw_rate_deg: 30
litter: [0.0, 4.0, 0.0]
weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [4.0, 0.0, 0.0]
  litter_tolerance: 0.3
  max_accel: 0.25            # m/s²: from rest along the arc in 3.2 s; after the litter the hook slows from 0.5 m/s
                             # while it starts climbing (3.2 s, ~0.8 m past the litter); stop at rest (null: velocity steps)
  segments:
    - arc: {center: [0.0, 0.0, 0.0], speed: 0.5, direction: ccw, until: litter}
    - line: {velocity: [0.0, 0.0, 0.1], duration: 10.0}
simulation:                   # the world of `mission simulate` (keys: mission/sim/settings.py)
  surface: grass              # the litter stays put (a bottle with a hook, as in the paper)
  wind: {velocity: [0.0, 3.0, 0.0], gust_std: 0.5}   # m/s: the paper flew in 3 m/s wind
