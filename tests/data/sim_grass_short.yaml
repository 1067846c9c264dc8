# Test-only: a short version of the grass-field straight sweep (paper: litter at [-3.6, 7, 0]).
description: short grass field sweep for the simulation tests
rope:    {length: 2.8, mass: 0.25, hook_length: 0.30, attach_offset: 0.12}
robots:  {mass: 2.0, min_separation: 1.0, min_height: 1.0, max_roll_deg: 15}
litter:  [-3.6, 5.5, 0.0]
weights: {w: 1.5, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [-3.6, 3.5, 0.0]
  segments:
    - {line: {velocity: [0.0, 0.5, 0.0], until: litter}}
    - {line: {velocity: [0.0, 0.5, 0.1], duration: 3.0}}
simulation:
  seed: 2
  surface: grass
  duration_margin: 1.0
  wind: {velocity: [0.0, 3.0, 0.0], gust_std: 0.3}    # the paper's 3 m/s
  camera: {enabled: false}
