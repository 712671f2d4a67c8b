# Course "wandering" of the course suite (tools/bench_courses.py): a wandering car: OU velocity walk sigma 4 m/s, tau 6 s, <= 10 m/s, <= 3 m/s^2 (0.3 g)
# 3 vehicles on the ground 20 m south of the target; detections with 3 px noise and 15 % misses.
name: course_wandering
description: "a wandering car: OU velocity walk sigma 4 m/s, tau 6 s, <= 10 m/s, <= 3 m/s^2 (0.3 g)"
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
  pixel_noise_px: 3.0
  miss_probability: 0.15

target:
  motion: {kind: random_walk, speed_sigma_m_s: 4.0, tau_s: 6.0, max_speed_m_s: 10.0, dt_s: 1.0}
  start: on_first_offboard
  max_speed_m_s: 10.0
  max_accel_m_s2: 3.0
