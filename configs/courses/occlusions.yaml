# Course "occlusions" of the course suite (tools/bench_courses.py): the figure-eight with every camera blind for 3 s (twice) and one camera blind for 10 s
# 3 vehicles on the ground 20 m south of the target; detections with 3 px noise and 15 % misses.
name: course_occlusions
description: "the figure-eight with every camera blind for 3 s (twice) and one camera blind for 10 s"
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
  occlusions:
    - {start_s: 35.0, end_s: 38.0}
    - {start_s: 50.0, end_s: 60.0, system_ids: [2]}
    - {start_s: 75.0, end_s: 78.0}
    - {start_s: 90.0, end_s: 100.0, system_ids: [1]}
target:
  motion: {kind: figure_eight, center_ned_m: [0.0, 0.0, 0.0], half_length_m: 50.0, speed_m_s: 7.4048, heading_deg: 0.0}
  start: on_first_offboard
  max_speed_m_s: 8.0
