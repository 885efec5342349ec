# IMU boards on a SocketCAN adapter (DroneCAN uavcan.equipment.ahrs.RawIMU, one node per
# IMU) and a GNSS node sending uavcan.equipment.gnss.Fix2; the autopilot's telemetry
# radio on a USB serial port gives GPS_INPUT/ATTITUDE.
#
#   sudo ip link set can0 up type can bitrate 1000000
#   redimu-gcs live --config config/socketcan-imus.yaml
extends: default

links:
  - url: can:socketcan:can0
    node_map: {11: 0, 12: 1, 13: 2, 14: 3}
    gnss_node: 20
    timeout: 1.0
  - url: mavlink:/dev/ttyUSB0:57600

gps_source: can:can0
