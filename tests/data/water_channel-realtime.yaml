# Test-only: a short water-channel sweep for the real-time simulation tests (tests/test_sim_realtime*.py):
# the hook sweeps 2 m along +y at 0.5 m/s to the litter (4 s), then lifts it while moving on (3 s).
# 7 s of plan, so that a whole real-time flight (take-off, transit, plan, hold) stays around 20 s.
description: short water channel, real-time simulation tests
rope:    {length: 2.8, mass: 0.25, hook_length: 0.30, attach_offset: 0.12}
robots:  {mass: 2.0, min_separation: 1.0, min_height: 1.0, max_roll_deg: 15}
litter:  [-3.6, 5.0, 0.0]
weights: {w: 1.0, k_gr: 1.0, k_pos: 1.0}
hook_reference:
  rate_hz: 50
  start: [-3.6, 3.0, 0.0]
  segments:
    - {line: {velocity: [0.0, 0.5, 0.0], until: litter}}
    - {line: {velocity: [0.0, 0.5, 0.1], duration: 3.0}}
simulation:
  seed: 1
  duration_margin: 1.0
  camera: {enabled: false}      # the exact-model estimate + noise: the synthetic camera costs ~0.1 s a frame
