# Course "double_back" of the course suite (tools/bench_courses.py): a target that doubles back: 200 m legs at 8 m/s joined by 12 m hairpins (two 6 m corners)
# 3 vehicles on the ground 20 m south of the target; detections with 3 px noise and 15 % misses.
name: course_double_back
description: "a target that doubles back: 200 m legs at 8 m/s joined by 12 m hairpins (two 6 m corners)"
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
  motion: {kind: route, points_ne_m: [[0, 0], [200, 0], [200, 12], [0, 12], [0, 24], [200, 24], [200, 36], [0, 36]], speed_m_s: 8.0, turn_radius_m: 6.0, max_lat_accel_m_s2: 3.0, accel_m_s2: 3.0}
  start: on_first_offboard

