# Three real drones, one agent per companion computer (docs/GROUND.md "Deploying on real drones").
# The same file and the same key on every drone and on the ground station's laptop:
#   drone N:   swarm-ctl agent run --config /etc/swarm-ctl/mission.yaml --vehicle N
#              (or: systemctl enable --now swarm-ctl-agent@N, configs/systemd/swarm-ctl-agent@.service)
#   ground:    swarm-ctl ground status | start | stop | land | rtl | hold --config mission.yaml
# Every flight controller on its companion computer's UART (the same URL on each drone: one vehicle per
# machine), its own MAVLink system id (PX4 MAV_SYS_ID = N).
vehicles:
  - {url: "serial:///dev/ttyAMA0:921600", system_id: 1}
  - {url: "serial:///dev/ttyAMA0:921600", system_id: 2}
  - {url: "serial:///dev/ttyAMA0:921600", system_id: 3}
start: ground                  # connect, report on the bus, wait for `swarm-ctl ground start`
altitude_m: 30.0
end_action: land               # `ground stop`, SIGTERM (systemctl stop): land | rtl | hold
control: {desired_distance_m: 35.0}
swarm: {spacing_m: 40.0, min_separation_m: 10.0}
geofence: {radius_m: 300.0, min_altitude_m: 5.0, max_altitude_m: 60.0}
failsafe:
  ground_lost_s: 30.0          # no ground heartbeat (`swarm-ctl ground watch`) for 30 s ...
  ground_lost_action: rtl      # ... return to launch (null: the end_action; no ground_lost_s: fly on)
bus:
  # one broadcast domain for the radio / Wi-Fi network of the drones and the ground (any address on it
  # may send; only frames signed with the mission key are accepted)
  mode: broadcast
  broadcast_address: 192.168.144.255
  port: 14660
  signing:
    key_file: /etc/swarm-ctl/mission.key   # `swarm-ctl keygen`, copied to every machine, mode 0600
    replay_window_s: 5.0
log_dir: /var/lib/swarm-ctl/runs
