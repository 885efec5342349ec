# Hardware-in-the-loop on one machine: `redimu-gcs sim` sends a simulated flight on real
# links and `redimu-gcs live --config config/hil-bench.yaml` reads them.
#
#   terminal 1:  redimu-gcs sim --duration 120 --serial pty --mavlink udpout:127.0.0.1:14550
#   terminal 2:  redimu-gcs live --config config/hil-bench.yaml --link serial:/dev/pts/N
#                (N as terminal 1 prints it)
#
# python-can's virtual bus only works inside one process, so this bench carries CAN only in
# the demo; with a SocketCAN adapter pair, add `--can socketcan:can0` to the sim and the
# CAN link below.
extends: default

links:
  - url: mavlink:udpin:127.0.0.1:14550
    # everything received, with receive times, goes to OUT/live-YYYYmmdd-HHMMSS-raw.tlog
    # (OUT: live's --out, default recordings/); `tlog: NAME.tlog` names it (under OUT when
    # relative), and an existing file is never written to (NAME-2.tlog instead)
    timeout_s: 1.0
    # signing_key_file: ~/.config/redimu-gcs/signing.key  # MAVLink 2 signing (docs/signing.md)
  # - url: can:socketcan:can0
  #   node_map: {11: 0, 12: 1}          # DroneCAN node id -> IMU index (from 0)
  #   gnss_node: 20                     # Fix2 from this node binds the CAN clock to GPS

gps_source: mavlink:1                   # the clock domain whose GPS fixes the filters use
