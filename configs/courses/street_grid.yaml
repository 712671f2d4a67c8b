# Course "street_grid" of the course suite (tools/bench_courses.py): 90-degree street corners at speed: 8 m/s on 100 m blocks, 8 m corner radius, <= 3 m/s^2 in the turn
# 3 vehicles on the ground 20 m south of the target; detections with 3 px noise and 15 % misses.
name: course_street_grid
description: "90-degree street corners at speed: 8 m/s on 100 m blocks, 8 m corner radius, <= 3 m/s^2 in the turn"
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
  motion: {kind: route, points_ne_m: [[0, 0], [100, 0], [100, 100], [200, 100], [200, -100], [0, -100]], closed: true, laps: 2, speed_m_s: 8.0, turn_radius_m: 8.0, max_lat_accel_m_s2: 3.0, accel_m_s2: 2.5}
  start: on_first_offboard

