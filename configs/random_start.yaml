# "Arbitrary initial locations and orientations" (paper Sec. V): 5 vehicles placed at random
# (seeded) in a 200 m disc at least 30 m apart, random headings; random-walk target.
name: random_start
description: 5 vehicles at random positions/headings, random-walk target
seed: 7
vehicles:
  count: 5
  items: []
  layout: random
  layout_radius_m: 200.0
  layout_min_separation_m: 30.0
  start_state: airborne_hold
  altitude_m: 50.0
camera:
  pixel_noise_px: 1.0
  miss_probability: 0.05
target:
  motion: {kind: random_walk, speed_sigma_m_s: 3.0, tau_s: 10.0, max_speed_m_s: 8.0}
  start: on_first_offboard
  max_accel_m_s2: 3.0
