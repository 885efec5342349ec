"""Resident memory of a live run over time: four IMUs as MAVLink over UDP on 127.0.0.1,
the default estimators and the fault detection, in three runs side by side:

- `none`: no Rerun stream (the peer: links, pipeline, estimators only);
- `view`: the view sink saving to an .rrd;
- `rrd`: the view and the raw records (what `live` does).

    .venv/bin/python bench/live_memory.py [--seconds 60] [--speed 4] [--runs none,view,rrd]

Prints RSS (MB) every 10 s per run, its slope after the first 10 s (MB per minute of
wall time and per minute of flight), and the records sent and estimated.
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.pipeline.assembly import assemble
from redimu_gcs.pipeline.configuration import load_config


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return int(f.read().split("VmRSS:")[1].split()[0]) / 1024


def one_run(kind: str, seconds: float, speed: float, folder: Path) -> None:
    config = load_config()
    flight = simulate_flight(seed=1, duration_s=max(60.0, seconds * speed + 10.0))
    port = free_udp_port()
    plan = LinkPlan(can_channel=None, serial=False, mavlink_imus=(0, 1, 2, 3),
                    mavlink_target=f"udpout:127.0.0.1:{port}")
    run = assemble(config, 4, rrd_path=None if kind == "none" else folder / f"{kind}.rrd",
                   record_raw=kind == "rrd", keep_estimates=False)
    samples = []
    with LinkEmitter(flight, plan, speed=speed) as emitter:
        run.add_source(f"mavlink:udpin:127.0.0.1:{port}")
        run.start()
        time.sleep(0.3)
        emitter.start()
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            time.sleep(10.0)
            samples.append((time.monotonic() - start, rss_mb()))
        run.stop(30.0)
    t, mb = np.array(samples).T
    slope = np.polyfit(t[1:], mb[1:], 1)[0] * 60 if len(t) > 2 else float("nan")
    print(f"{kind:5s} RSS MB {' '.join(f'{m:.0f}' for m in mb)}; slope {slope:+.1f} MB/min "
          f"wall, {slope / speed:+.1f} MB per flight minute; records in "
          f"{run.pipe.records_in}, epochs {run.pipe.health.epochs}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--speed", type=float, default=4.0)
    ap.add_argument("--runs", default="none,view,rrd")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for kind in args.runs.split(","):
            one_run(kind, args.seconds, args.speed, Path(tmp))


if __name__ == "__main__":
    main()
