# Water channel (paper, "Floating litter collection in channel"): the hook skims the water surface
# (z = 0) along +x at 0.24 m/s until it is closest to the floating litter at the origin, then
# keeps moving forward while ascending at 0.1 m/s. w = 1.0 (not 1.5) keeps the robots closer
# together, away from the vegetation along the channel. World: x north (along the channel), y west, z up.
description: "water channel: sweep along +x over the litter, then forward ascent"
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
litter: [0.0, 0.0, 0.0]
weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [-4.0, 0.0, 0.0]
  litter_tolerance: 0.3
  max_accel: 0.25            # m/s²: from rest to 0.24 m/s in 1.4 s, 0.6 s blend into the ascent, stop at rest (null: velocity steps)
  segments:
    - line: {velocity: [0.24, 0.0, 0.0], until: litter}
    - line: {velocity: [0.24, 0.0, 0.1], duration: 10.0}
simulation:                   # the world of `mission simulate` (keys: mission/sim/settings.py)
  surface: water              # the litter floats and drifts under the robots' downwash
  # Calm by default: the nominal run. The paper flew in 2 m/s wind; a wind along the channel pushes
  # the litter ahead of the hook and this run then misses it, e.g.
  # wind: {velocity: [1.0, 0.0, 0.0], gust_std: 0.3}
