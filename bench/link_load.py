"""Load on real links: four IMUs at 500 Hz and GPS at 10 Hz, two IMUs as MAVLink over UDP
on 127.0.0.1 and two as DroneCAN on python-can's virtual bus, with a pipeline thread
aligning every record on GPS time and building 50 Hz epochs as it arrives.

    .venv/bin/python bench/link_load.py [--seconds 60] [--rate 500] [--speed 1]

Prints, per link, what was sent and received, and the samples lost (the target is zero),
plus the pipeline's epochs, late samples and its CPU share.
"""

import argparse
import queue
import threading
import time

import numpy as np

from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.records.stream import ClockBinding, ImuSample
from redimu_gcs.timing.aligner import Aligner
from redimu_gcs.timing.stream_epochs import EpochBuilder


class Pipeline(threading.Thread):
    """Consumes record batches: bindings update the aligner, IMU samples go to epochs."""

    def __init__(self, imu_count):
        super().__init__(name="pipeline", daemon=True)
        self.queue: queue.Queue = queue.Queue(maxsize=10000)
        self.aligner = Aligner()
        self.epochs = EpochBuilder(imu_count, 50.0, tolerance_s=0.0008, reorder_window_s=0.2)
        self.received = np.zeros(imu_count, int)
        self.emitted = 0
        self.unbound = 0
        self.cpu_s = 0.0
        self.stop_flag = threading.Event()

    def emit(self, batch) -> None:
        self.queue.put(batch)  # blocks the reader rather than drop: nothing may be lost

    def run(self) -> None:
        while not (self.stop_flag.is_set() and self.queue.empty()):
            try:
                batch = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            t0 = time.thread_time()
            for r in batch:
                if isinstance(r, ClockBinding):
                    self.aligner.add(r)
                elif isinstance(r, ImuSample):
                    self.received[r.imu] += 1
                    t, bound = self.aligner.to_gps(r.domain, r.local_s)
                    if bound:
                        self.emitted += len(self.epochs.add(r.imu, t, r.accel, r.gyro))
                    else:
                        self.unbound += 1
            self.cpu_s += time.thread_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="flight length, s (>= 48)")
    ap.add_argument("--rate", type=float, default=500.0, help="IMU rate, Hz")
    ap.add_argument("--speed", type=float, default=1.0, help="1 = real time")
    args = ap.parse_args()
    duration = max(48.0, args.seconds)
    flight = simulate_flight(seed=0, duration_s=duration, imu_rate_hz=args.rate)
    port = free_udp_port()
    plan = LinkPlan(can_channel="load", can_imus=(0, 1), serial=False,
                    mavlink_target=f"udpout:127.0.0.1:{port}", mavlink_imus=(2, 3))
    pipe = Pipeline(4)
    pipe.start()
    sources = [open_source("can:virtual:load", pipe.emit,
                           {"node_map": plan.node_map(), "gnss_node": plan.gnss_node}),
               open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.emit)]
    for s in sources:
        s.start()
    time.sleep(0.3)
    speed = args.speed
    emitter = LinkEmitter(flight, plan, speed=speed).open()
    wall0, cpu0 = time.monotonic(), time.process_time()
    emitter.start()
    emitter.join()
    time.sleep(1.0)
    for s in sources:
        s.close()
    pipe.stop_flag.set()
    pipe.join()
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    emitter.close()
    expected = np.bincount(flight.recording.imu.imu, minlength=4)
    print(f"{duration:g} s of flight at {speed:g}x real time ({wall:.1f} s), "
          f"IMUs at {args.rate:g} Hz, GPS at 10 Hz")
    for name, imus in (("CAN virtual", plan.can_imus), ("MAVLink UDP", plan.mavlink_imus)):
        sent = int(expected[list(imus)].sum())
        got = int(pipe.received[list(imus)].sum())
        print(f"  {name}: IMU samples sent {sent}, received {got}, lost {sent - got}")
    print(f"  GPS fixes sent: {emitter.sent['gps:mavlink']} MAVLink, {emitter.sent['gps:can']} "
          f"Fix2; emitter error: {emitter.error}")
    for s in sources:
        drops = {k: v for k, v in s.counts.items() if k not in ("received", "records")}
        print(f"  {s.spec}: counts {drops}")
    c = pipe.epochs.counts
    print(f"  pipeline: {pipe.emitted} epochs, late {int(np.sum(c.late))}, "
          f"unbound samples {pipe.unbound}, CPU {pipe.cpu_s:.2f} s "
          f"({100 * pipe.cpu_s / wall:.0f}% of a core)")
    print(f"  whole process: {100 * cpu / wall:.0f}% of a core (sender included)")


if __name__ == "__main__":
    main()
