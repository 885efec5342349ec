"""Latency of the live pipeline: from a sample's receipt to its epoch's estimate leaving
the pipeline thread for the sinks, at four IMUs x 200 Hz over real links (IMU 1-2 DroneCAN
on the virtual bus, IMU 3-4 MAVLink over UDP) with every default estimator running.

    .venv/bin/python bench/pipeline_latency.py [--seconds 60] [--rate 200] [--viewer]

Prints p50 and p99 latency (ms; the epochs held for initialization are not counted), the
pipeline thread's CPU share and the process's (sender included). --viewer adds the Rerun
live sink, saving to a temporary .rrd. Targets: p99 under 5 ms, under half a core.
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from redimu_gcs.configuration import load_config
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.live_estimator import LiveEstimator
from redimu_gcs.pipeline import Pipeline, ThreadedSink


def viewer_sink(folder: Path):
    import rerun as rr

    from redimu_gcs.sinks.rerun_sink import RerunLiveSink

    rec = rr.RecordingStream("redimu-gcs-bench")
    rec.save(str(folder / "bench.rrd"))
    return ThreadedSink(RerunLiveSink(rec, "m1"), decimate=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="flight length, s (>= 48)")
    ap.add_argument("--rate", type=float, default=200.0, help="IMU rate, Hz")
    ap.add_argument("--viewer", action="store_true", help="add the Rerun live sink")
    args = ap.parse_args()
    config = load_config()
    flight = simulate_flight(seed=0, duration_s=max(48.0, args.seconds), imu_rate_hz=args.rate)
    port = free_udp_port()
    plan = LinkPlan(can_channel="latency", can_imus=(0, 1), serial=False,
                    mavlink_target=f"udpout:127.0.0.1:{port}", mavlink_imus=(2, 3))
    with tempfile.TemporaryDirectory() as tmp:
        sinks = [viewer_sink(Path(tmp))] if args.viewer else []
        pipe = Pipeline(LiveEstimator(config, 4, gps_domain="mavlink:1"), sinks=sinks)
        pipe.add_source(open_source("can:virtual:latency", pipe.ingest,
                                    {"node_map": plan.node_map(), "gnss_node": 20}))
        pipe.add_source(open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.ingest))
        pipe.start()
        time.sleep(0.3)
        with LinkEmitter(flight, plan, speed=1.0) as emitter:
            wall0, cpu0 = time.monotonic(), time.process_time()
            emitter.start()
            emitter.join()
            time.sleep(0.5)
            wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
        pipe.stop(5.0)
    lat = np.array(pipe.health.latency_ms)
    print(f"{args.seconds:g} s flight, 4 IMUs at {args.rate:g} Hz, estimators "
          f"{', '.join(s.name for s in pipe.estimator.specs)}, viewer {args.viewer}")
    print(f"  epochs {pipe.health.epochs}, dropped records {pipe.health.dropped_records}, "
          f"max queue depth {pipe.health.queue_depth_max}")
    print(f"  latency p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms,"
          f" max {lat.max():.1f} ms")
    print(f"  process CPU {100 * cpu / wall:.0f}% of a core (sender and receivers included)")


if __name__ == "__main__":
    main()
