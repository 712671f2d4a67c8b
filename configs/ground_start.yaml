# A real-mission start: 3 vehicles on the ground (disarmed), 10 m apart; the agent arms, takes off
# and climbs. The target drives north-east at 3 m/s from 120 m north, starting on the first OFFBOARD.
name: ground_start
description: Vehicles on the ground; arm, take off, then track a slow straight-line target
seed: 2
vehicles:
  start_state: ground
  altitude_m: 50.0
  gimbal_pitch_deg: -30.0
  items:
    - {system_id: 1, north_m: 0.0, east_m: 0.0, heading_deg: 0.0}
    - {system_id: 2, north_m: 0.0, east_m: 10.0, heading_deg: 0.0}
    - {system_id: 3, north_m: 0.0, east_m: -10.0, heading_deg: 0.0}
camera:
  pixel_noise_px: 1.0
  miss_probability: 0.05
target:
  motion: {kind: line, start_ned_m: [120.0, 0.0, 0.0], heading_deg: 45.0, speed_m_s: 3.0}
  start: on_first_offboard
  max_speed_m_s: 5.0
  max_accel_m_s2: 2.0
