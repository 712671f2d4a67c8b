# The paper's first simulation (Wang & Farooq, Sec. V): the default scenario.
# 3 vehicles at (north, east) = (300, 0), (0, 50), (0, -100) m, 50 m above home, headings
# -120, -120, 150 deg (paper theta_z = NED yaw), airborne in HOLD; Table 1 camera; the target
# v_q(t) = [|t sin t|, |t cos t|, 0] from the origin, starting when the first vehicle enters OFFBOARD.
name: paper
description: Paper Sec. V, 3 UAVs, target v_q(t) = [|t sin t|, |t cos t|, 0]
seed: 1
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
vehicles:
  start_state: airborne_hold
  altitude_m: 50.0
  gimbal_pitch_deg: -30.0
  items:
    - {system_id: 1, north_m: 300.0, east_m: 0.0, heading_deg: -120.0}
    - {system_id: 2, north_m: 0.0, east_m: 50.0, heading_deg: -120.0}
    - {system_id: 3, north_m: 0.0, east_m: -100.0, heading_deg: 150.0}
camera:
  intrinsics: {width_px: 640, height_px: 480, cu_px: 320.5, cv_px: 240.5, fx_px: 381.36, fy_px: 381.36}
  rate_hz: 20.0
  pixel_noise_px: 0.0
  miss_probability: 0.0
  box: {length_m: 4.5, width_m: 1.8, height_m: 1.5}
  render: false
target:
  system_id: 200
  motion: {kind: paper, start_ned_m: [0.0, 0.0, 0.0]}
  start: on_first_offboard
physics:
  rate_hz: 50.0
