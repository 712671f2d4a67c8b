# Figure-eight target (peak 8 m/s), noisy and unreliable detections: 2 px noise, 20 % dropout,
# and a 5 s occlusion of every camera 40 s into the run.
name: figure_eight
description: Figure-eight target <= 8 m/s, 2 px noise, 20% dropout, one occlusion window
seed: 3
vehicles:
  start_state: airborne_hold
  altitude_m: 50.0
  items:
    - {system_id: 1, north_m: 100.0, east_m: 0.0, heading_deg: 180.0}
    - {system_id: 2, north_m: -50.0, east_m: 86.6, heading_deg: -60.0}
    - {system_id: 3, north_m: -50.0, east_m: -86.6, heading_deg: 60.0}
camera:
  pixel_noise_px: 2.0
  miss_probability: 0.2
  occlusions:
    - {start_s: 40.0, end_s: 45.0}
target:
  motion: {kind: figure_eight, center_ned_m: [0.0, 0.0, 0.0], half_length_m: 80.0, speed_m_s: 8.0, heading_deg: 0.0}
  start: on_first_offboard
  max_speed_m_s: 8.0
