# Three real PX4 SITL instances 0-2 (sim-bridge px4 -n 3): the agents talk to PX4's API ports 14580+i from
# the fixed local ports 14540+i (?bind=, PX4's own default remote): PX4 answers only the first sender of
# each UDP link, and a restarted agent (kill -9, a rebooted companion computer) is that same sender again.
# Run: swarm-ctl mission start --config configs/mission_px4_sitl3.yaml (with sim-bridge camera --px4-instance 0,1,2)
vehicles:
  - {url: "udpout://127.0.0.1:14580?bind=14540", system_id: 1}
  - {url: "udpout://127.0.0.1:14581?bind=14541", system_id: 2}
  - {url: "udpout://127.0.0.1:14582?bind=14542", system_id: 3}
altitude_m: 50.0
end_action: land          # land | rtl | hold
control:
  lambda_gain: 1.0
  desired_distance_m: 100.0
  dt_s: 0.1               # 10 Hz control loop
swarm:
  k_gain: 10.0
  spacing_m: 200.0
  range_m: 1000.0         # γ
  min_separation_m: 15.0
failsafe:
  link_lost_s: 1.5
  target_lost_s: 3.0
  target_lost_action: orbit   # hold | orbit
  neighbour_lost_s: 3.0
  low_battery_pct: 20.0
  low_battery_action: rtl
geofence:
  radius_m: 1500.0
  min_altitude_m: 5.0
  max_altitude_m: 150.0
bus:
  mode: multicast
  group: 239.255.145.1
  port: 14660
  interface: 127.0.0.1    # loopback; set the radio/LAN interface address on real vehicles
detection:
  source: tracking_status  # tracking_status | image | none
log_dir: runs/mission
