# Test-only: a short river (config/scenarios/river.yaml's world, a 2 m sweep upstream).
description: short river for the campaign tests
rope:    {length: 2.8, mass: 0.25, hook_length: 0.30, attach_offset: 0.12}
robots:  {mass: 2.0, min_separation: 1.0, min_height: 1.0, max_roll_deg: 15}
litter:
  - {prior: [0.0, 0.0, 0.0], sigma: 0.5, drift: [-0.3, 0.0], drift_sigma: 0.1}
weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [-2.0, 0.0, 0.0]
  segments:
    - {line: {velocity: [0.3, 0.0, 0.0], until: litter}}
    - {line: {velocity: [0.3, 0.0, 0.1], duration: 2.0}}
simulation:
  seed: 1
  duration_margin: 1.0
  camera: {enabled: false}
  current: {velocity: [-0.3, 0.0, 0.0], profile: parabolic, width: 12.0}
  litter: {release: start, sweep_radius: 1.0}
