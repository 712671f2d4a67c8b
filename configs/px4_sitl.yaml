# What `sim-bridge run` starts by default: a stand-in for PX4 SITL (SIH) as a client sees it —
# vehicles on the ground, disarmed, in HOLD; no camera component and no gimbal on the vehicle
# links (PX4 SITL's default has neither); each vehicle's LOCAL_POSITION_NED about its own EKF
# origin (its spawn point), like separate PX4 instances. 10 m apart along east.
name: px4_sitl
description: PX4 SITL stand-in - on the ground, disarmed, no camera, no gimbal
seed: 1
vehicles:
  count: 3
  items: []
  layout: line
  layout_spacing_m: 10.0
  start_state: ground
  gimbal: false
camera:
  enabled: false
