"""`redimu-gcs sim`: a simulated flight written as a tlog, or sent in real time on real
links (hardware-in-the-loop)."""

from __future__ import annotations

import sys

import numpy as np

from redimu_gcs.cli.arguments import check_duration, parse_window_pair
from redimu_gcs.cli.progress import phase
from redimu_gcs.drivers.sim.fault_spec import parse_fault
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.records.batch import InputError, check_writable
from redimu_gcs.sinks.part_file import why


def _simulate(args, config):
    n = len(config.imus) if args.imus is None else args.imus
    if not 1 <= n <= 16:
        raise InputError(f"--imus: expected 1 to 16 IMUs, got {n}")
    sigma = np.array([config.imu(k).sigma for k in range(n)])
    outages = []
    for text in args.gps_outage:
        a, b = parse_window_pair(text, "--gps-outage")
        outages.append((a, b))
    faults = [parse_fault(text) for text in args.fault]
    for text, fault in zip(args.fault, faults):
        if not 0 <= fault.imu < n:
            raise InputError(f"--fault '{text}': IMU {fault.imu + 1} does not exist "
                             f"(the flight has IMUs 1..{n})")
    try:
        return simulate_flight(seed=args.seed, imu_count=n, duration_s=args.duration,
                               imu_sigma=sigma, gps_rate_hz=args.gps_rate,
                               gps_outages=tuple(outages), faults=tuple(faults),
                               static=getattr(args, "static", False))
    except (ValueError, TypeError) as exc:
        raise InputError(f"sim: {exc}") from None


def cmd_sim(args) -> int:
    config = load_config(args.config)
    check_duration(args.duration)
    links = args.can or args.serial or args.mavlink
    if not (args.tlog or links):
        raise InputError("sim: give --tlog FILE and/or links to send on "
                         "(--can INTERFACE:CHANNEL, --serial pty, --mavlink udpout:HOST:PORT)")
    if not (np.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"--speed: expected a positive number, got {args.speed}")
    with phase("sim: simulating the flight"):
        flight = _simulate(args, config)
    rec = flight.recording
    if args.tlog:
        check_writable(args.tlog)
        try:
            with phase(f"sim: writing {args.tlog}", unit="messages") as shown:
                write_flight_tlog(flight, args.tlog, progress=shown.update)
        except OSError as exc:
            raise InputError(f"{args.tlog}: writing stopped: {why(exc)}; {args.tlog}.part "
                             "keeps what was written before (replay reads it to its last "
                             "whole record)") from None
        print(f"simulated {args.duration:g} s, seed {args.seed}, {rec.imu_count} IMUs, "
              f"{len(rec.gps)} GPS fixes -> {args.tlog}")
    if links:
        _send_on_links(flight, args)
    return 0


def link_plan(imu_count: int, can: str | None, serial: bool, mavlink: str | None):
    """IMU 1-2 on CAN, IMU 3 on the serial board, IMU 4 on MAVLink; an IMU whose link is not
    given goes to MAVLink, else CAN, else serial."""

    home = {0: "can", 1: "can", 2: "serial", 3: "mavlink"}
    given = {"can": can is not None, "serial": serial, "mavlink": mavlink is not None}
    fallback = next(k for k in ("mavlink", "can", "serial") if given[k])
    where = {k: home.get(k, "mavlink") if given[home.get(k, "mavlink")] else fallback
             for k in range(imu_count)}
    interface, _, channel = (can or "virtual:redimu-sim").partition(":")
    return LinkPlan(
        can_channel=channel if can else None, can_interface=interface,
        can_imus=tuple(k for k, w in where.items() if w == "can"),
        can_node_of_imu={k: 11 + k for k in range(imu_count)},
        serial=serial, serial_imus=tuple(k for k, w in where.items() if w == "serial"),
        mavlink_target=mavlink, mavlink_imus=tuple(k for k, w in where.items() if w == "mavlink"))


def _send_on_links(flight, args) -> None:
    plan = link_plan(flight.recording.imu_count, args.can, args.serial == "pty", args.mavlink)
    try:
        emitter = LinkEmitter(flight, plan, speed=args.speed).open()
    except Exception as exc:  # a bus or socket that cannot be opened
        raise InputError(f"sim: cannot open the links: {exc}") from None
    with emitter:
        if plan.can_channel:
            print(f"CAN {plan.can_interface}:{plan.can_channel}: IMUs "
                  f"{[k + 1 for k in plan.can_imus]} as nodes "
                  f"{[plan.can_node_of_imu[k] for k in plan.can_imus]}, Fix2 from node "
                  f"{plan.gnss_node}")
        if emitter.serial_path:
            print(f"serial: IMUs {[k + 1 for k in plan.serial_imus]} and PPS on "
                  f"{emitter.serial_path}")
        if plan.mavlink_target:
            print(f"MAVLink {plan.mavlink_target}: IMUs {[k + 1 for k in plan.mavlink_imus]}, "
                  "GPS_INPUT, PPS_EDGE, ATTITUDE")
        print(f"sending {args.duration:g} s of flight at {args.speed:g}x real time "
              "(Ctrl-C stops)", flush=True)
        emitter.start()
        while not emitter.join(0.5):
            pass
        sent = {k: v for k, v in sorted(emitter.sent.items()) if not k.startswith("can_tid")}
        print("sent: " + ", ".join(f"{k} {v}" for k, v in sent.items()))
        if sent.get("dropped:serial"):
            print(f"sim: serial {emitter.serial_path}: {sent['dropped:serial']} frames "
                  "dropped, nothing read the pseudo-terminal fast enough (its buffer was "
                  "full)", file=sys.stderr)
        if emitter.error is not None:
            raise InputError(f"sim: sending stopped: {emitter.error}")


