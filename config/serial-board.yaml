# A small IMU board on a USB serial port sending the compact frame of
# redimu_gcs/drivers/serial/compact_frame.md (IMU samples and PPS edges from the GPS receiver's pulse), and
# an autopilot's telemetry over UDP (e.g. forwarded by MAVProxy --out udp:127.0.0.1:14550).
#
#   redimu-gcs live --config config/serial-board.yaml
extends: default

links:
  - url: serial:/dev/ttyUSB1:921600
    domain: serial:imuboard
    timeout_s: 1.0
  - url: mavlink:udpin:127.0.0.1:14550

gps_source: mavlink:1
