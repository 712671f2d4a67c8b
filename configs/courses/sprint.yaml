# Course "sprint" of the course suite (tools/bench_courses.py): a target faster than the vehicles: 6 m/s, sprints of 200 m at 14 m/s (> PX4's 12 m/s), 2.5 m/s^2
# 3 vehicles on the ground 20 m south of the target; detections with 3 px noise and 15 % misses.
name: course_sprint
description: "a target faster than the vehicles: 6 m/s, sprints of 200 m at 14 m/s (> PX4's 12 m/s), 2.5 m/s^2"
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
  motion: {kind: route, points_ne_m: [[0, 0], [150, 0], [350, 0], [500, 0], [700, 0], [850, 0], [1050, 0], [1200, 0], [1500, 0]], leg_speeds_m_s: [6.0, 14.0, 6.0, 14.0, 6.0, 14.0, 6.0, 6.0], accel_m_s2: 2.5}
  start: on_first_offboard

