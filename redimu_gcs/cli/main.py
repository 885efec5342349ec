"""The `redimu-gcs` command line (also `python -m redimu_gcs`). Contract: DESIGN.md section 3.

Exit codes: 0 on success, 2 on bad input or usage (one line on stderr naming the file
and what was wrong), 130 when interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib import metadata

from redimu_gcs.cli import calibrate, demo, live, replay, report, sim
from redimu_gcs.cli.arguments import add_common, add_events
from redimu_gcs.records.batch import InputError
from redimu_gcs.sinks.disk_space import MIN_FREE_MB
from redimu_gcs.sinks.saved_rrd import writer_failed
from redimu_gcs.sinks.viewer_flags import add_viewer_arguments

COMMANDS = {"demo": demo.cmd_demo, "replay": replay.cmd_replay, "report": report.cmd_report,
            "calibrate": calibrate.cmd_calibrate, "live": live.cmd_live, "sim": sim.cmd_sim}


EXAMPLES = """examples:
  redimu-gcs demo                                   a simulated flight, live, no hardware
  redimu-gcs replay FLIGHT.bin                      a log with the profile it holds
  redimu-gcs replay FLIGHT.tlog --estimators m1,m3f,m3bf --export out.csv
  redimu-gcs report FLIGHT.bin --window 70:220      the paper's tables against ATT
  redimu-gcs sim --tlog f.tlog --fault bias:imu=2,start=100,axis=3,size=0.035
  redimu-gcs live --config config/hil-bench.yaml --duration 60

estimators: imuK (one IMU), m1 m2 m3 (the paper's methods), m2c (Method 2, consistent);
suffixes b (on bias-state filters) then f (only the IMUs the fault detection admits), as in
imu2b, m3f, m3bf; :1+2 picks the IMUs (from 1), as in m3:1+2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="redimu-gcs",
        description="Redundant-IMU GPS/INS attitude estimation for the ground station "
                    "(Rhudy et al. 2012).",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("demo", help="a simulated flight over real loopback links through the "
                                    "live pipeline, then the paper's tables")
    p.add_argument("--out", default="recordings",
                   help="folder for the demo's recordings (default: recordings/)")
    p.add_argument("--duration", type=float, default=60.0,
                   help="flight length in s (default 60, at least 48)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="1 = real time (default: the pipeline keeps up with four IMUs at "
                        "real time on a small machine; faster may fall behind and say so)")
    add_viewer_arguments(p)
    p.add_argument("--seed", type=int, default=0)
    add_common(p)

    p = sub.add_parser("replay", help="run a .tlog or ArduPilot .bin through the estimators")
    p.add_argument("path")
    p.add_argument("--estimators", help="comma-separated names (default: imu1..N,m1,m2,m3,m1f,m3f)")
    p.add_argument("--no-gps", action="store_true", help="dead reckoning: no GPS updates")
    p.add_argument("--export", metavar="FILE.csv", help="write the export CSV")
    add_events(p)
    p.add_argument("--window", metavar="START:END",
                   help="score against the reference only inside this span (s from the start)")
    p.add_argument("--save", metavar="FILE.rrd",
                   help="log the run to a Rerun recording (estimates, reference, IMU, GPS)")
    p.add_argument("--speed", metavar="X",
                   help="replay paced on the recording's clock: 1 = real time "
                        "(default: as fast as possible)")
    add_viewer_arguments(p, save=False)
    p.add_argument("--auto-noise", action="store_true",
                   help="IMU sigmas from the recording instead of the configuration: per "
                        "axis the larger of the stationary stretch's noise floor (Allan) "
                        "and the in-flight noise")
    add_common(p)

    p = sub.add_parser("report", help="the paper's Tables 4-6 for a recording with a reference")
    p.add_argument("path")
    p.add_argument("--window", metavar="START:END",
                   help="score only inside this span (s from the start), e.g. 70:220")
    p.add_argument("--auto-noise", action="store_true",
                   help="IMU sigmas from the recording instead of the configuration: per "
                        "axis the larger of the stationary stretch's noise floor (Allan) "
                        "and the in-flight noise")
    add_common(p)

    p = sub.add_parser("calibrate", help="IMU noise from a static recording (Allan deviation): "
                                         "a noise YAML for --config, a table, the curves")
    p.add_argument("path")
    p.add_argument("--out", metavar="FILE.yaml",
                   help="the noise YAML to write (default: PATH's name + -noise.yaml, here)")
    p.add_argument("--window", metavar="START:END",
                   help="use only this static span (s from the start)")
    add_viewer_arguments(p)
    add_common(p)

    p = sub.add_parser("live", help="read the configured links and estimate live, "
                                    "recording everything")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many s (default: at Ctrl-C or SIGTERM)")
    p.add_argument("--estimators", help="comma-separated names (default: imu1..N,m1,m2,m3,m1f,m3f)")
    p.add_argument("--export", metavar="FILE.csv",
                   help="write the live estimates as the export CSV at the end")
    add_events(p)
    p.add_argument("--link", action="append", default=[], metavar="URL",
                   help="read this link too, e.g. serial:/dev/pts/5 (repeatable)")
    p.add_argument("--out", default="recordings",
                   help="folder for the run's .rrd and raw tlogs (default: recordings/)")
    p.add_argument("--min-free-mb", type=float, default=MIN_FREE_MB, metavar="MB",
                   help="stop recording (and go on estimating) when less than this is "
                        f"free; refuse to start below twice it (default {MIN_FREE_MB:g})")
    add_viewer_arguments(p)
    add_common(p)

    p = sub.add_parser("sim", help="simulate a flight: write it as a tlog, or send it in "
                                   "real time on links (hardware-in-the-loop)")
    p.add_argument("--tlog", metavar="FILE", help="write the flight to this tlog")
    p.add_argument("--can", metavar="INTERFACE:CHANNEL",
                   help="send IMU 1-2 (DroneCAN RawIMU, nodes 11-12) and Fix2 (node 20) on "
                        "this python-can bus, e.g. socketcan:can0")
    p.add_argument("--serial", metavar="pty", choices=["pty"],
                   help="send IMU 3 and PPS as compact frames on a new pseudo-terminal")
    p.add_argument("--mavlink", metavar="udpout:HOST:PORT",
                   help="send IMU 4, GPS_INPUT, PPS_EDGE and ATTITUDE as MAVLink over UDP")
    p.add_argument("--speed", type=float, default=1.0, help="1 = real time (links only)")
    p.add_argument("--duration", type=float, default=300.0, help="flight length in s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--imus", type=int, default=None,
                   help="number of IMUs (default: as many as the config defines)")
    p.add_argument("--gps-rate", type=float, default=10.0, help="GPS fixes per s (5-10)")
    p.add_argument("--gps-outage", action="append", default=[], metavar="START:DURATION",
                   help="no GPS from START for DURATION s (repeatable)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, KIND:key=value,...: e.g. "
                        "bias:imu=2,start=100,axis=3,size=0.035 (a 2 deg/s roll-rate bias "
                        "from 100 s). Kinds: stuck, bias, noise, dropout, saturation; imu "
                        "from 1; start and duration in s of flight; axis 0-2 accel x y z, "
                        "3-5 gyro p q r; size in m/s^2 or rad/s; noise factor; saturation "
                        "accel in m/s^2, gyro in rad/s. Repeatable")
    p.add_argument("--static", action="store_true",
                   help="no flight: the vehicle rests level (a static test for calibrate)")
    add_common(p)
    return parser


def _version() -> str:
    try:
        return metadata.version("redimu-gcs")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        return "(not installed)"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = COMMANDS[args.command](args)
    except InputError as exc:
        print(f"redimu-gcs: error: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("redimu-gcs: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    if writer_failed():  # Rerun may hang the interpreter's exit (sinks/saved_rrd.py)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code

