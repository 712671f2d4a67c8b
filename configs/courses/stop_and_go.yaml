# Course "stop_and_go" of the course suite (tools/bench_courses.py): stop-and-go along a street: 8 m/s, hard braking at 3 m/s^2, 8 s cruise, 4 s stops
# 3 vehicles on the ground 20 m south of the target; detections with 3 px noise and 15 % misses.
name: course_stop_and_go
description: "stop-and-go along a street: 8 m/s, hard braking at 3 m/s^2, 8 s cruise, 4 s stops"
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
  motion: {kind: stop_and_go, heading_deg: 30.0, speed_m_s: 8.0, accel_m_s2: 3.0, go_s: 8.0, stop_s: 4.0}
  start: on_first_offboard

