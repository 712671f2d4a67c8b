# Issue 10's Follow-Me comparison: the figure-eight x = A sin ωt, y = (A/2) sin 2ωt, A = 50 m,
# 60 s lap (3.5–7.4 m/s), 3 vehicles on the ground 20 m south of the target, 2 px noise, 10 % misses.
name: follow_bench
description: Follow-Me benchmark (issue 10) - figure-eight A=50 m, 60 s lap, ground start 20 m south
seed: 10
vehicles:
  start_state: ground
  altitude_m: 50.0
  gimbal_pitch_deg: -30.0
  items:
    - {system_id: 1, north_m: -20.0, east_m: 0.0, heading_deg: 0.0}
    - {system_id: 2, north_m: -20.0, east_m: 10.0, heading_deg: 0.0}
    - {system_id: 3, north_m: -20.0, east_m: -10.0, heading_deg: 0.0}
camera:
  pixel_noise_px: 2.0
  miss_probability: 0.1
target:
  motion: {kind: figure_eight, center_ned_m: [0.0, 0.0, 0.0], half_length_m: 50.0, speed_m_s: 7.4048, heading_deg: 0.0}
  start: on_first_offboard
  max_speed_m_s: 8.0
