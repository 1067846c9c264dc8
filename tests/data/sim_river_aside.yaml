# Test-only: a short river whose offline hook path passes 0.4 m beside the litter's prior (the
# prior's drift is the river's, well known): without re-planning the hooks miss it; re-planned from
# the prior's track in flight, they catch it.
description: short river, the plan 0.4 m off the prior
rope:    {length: 2.8, mass: 0.25, hook_length: 0.30, attach_offset: 0.12}
robots:  {mass: 2.0, min_separation: 1.0, min_height: 1.0, max_roll_deg: 15}
litter:
  - {prior: [0.0, 0.0, 0.0], sigma: 0.05, drift: [-0.3, 0.0], drift_sigma: 0.02}
weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [-2.5, 0.4, 0.0]
  segments:
    - {line: {velocity: [0.3, 0.0, 0.0], duration: 6.0}}
    - {line: {velocity: [0.3, 0.0, 0.1], duration: 2.0}}
simulation:
  seed: 1
  duration_margin: 1.0
  camera: {enabled: false}
  current: [-0.3, 0.0, 0.0]
  litter: {release: start}
