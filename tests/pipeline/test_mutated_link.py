"""A MAVLink link that garbles 20% of its datagrams for a while and carries, among them,
every single bad packet the issue names (IMU index out of range, time jumps both ways, NaN,
Inf and huge values, duplicates): estimation goes on through it, and within 1 s of the bad
traffic ending the estimates are as good as a clean run's of the same flight.

The flight goes over real UDP on 127.0.0.1, through a relay that mutates what passes."""

import socket
import threading
import time

import numpy as np
import pytest

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.estimation.metrics import attitude_errors
from redimu_gcs.pipeline.assembly import assemble
from redimu_gcs.pipeline.configuration import load_config

SPEED = 4.0
FLIGHT_S = 48.0  # the shortest the simulator flies
BAD_FROM_S, BAD_TO_S = 12.0, 20.0  # flight time since the first datagram
MUTATED_SHARE = 0.2


class MutatingRelay:
    """Forwards datagrams from its `port` to `port_out` on 127.0.0.1. Between BAD_FROM_S
    and BAD_TO_S of flight it garbles 20% of them (bit flips, cuts, inserted or random
    bytes) and, at a few moments, sends crafted bad HIGHRES_IMU packets after the real
    one. `mutated` and `injected` count what it did."""

    def __init__(self, port_out: int, mutate: bool, seed: int = 7):
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # as the link's
        self.rx.bind(("127.0.0.1", 0))
        self.port = self.rx.getsockname()[1]
        self.rx.settimeout(0.2)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.out = ("127.0.0.1", port_out)
        self.mutate, self.rng = mutate, np.random.default_rng(seed)
        self.mutated = self.injected = 0
        self.error = None
        self.crafts = list(self._crafts())
        self.mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = common.MAVLink(None)
        self.parser.robust_parsing = True
        self._stop = threading.Event()
        self._t0 = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @staticmethod
    def _crafts():
        """(flight time s, how to bend a HIGHRES_IMU's fields)."""
        def field(name, value):
            return lambda m: setattr(m, name, value)

        def shift(dt_us):
            return lambda m: setattr(m, "time_usec", max(0, m.time_usec + dt_us))

        yield 13.0, field("id", 4)  # four IMUs: 0..3
        yield 13.5, field("id", 255)
        yield 14.0, shift(1000 * 10**6)
        yield 14.5, shift(-30 * 10**6)
        yield 15.0, field("time_usec", 2**63)
        yield 15.5, field("xgyro", float("nan"))
        yield 16.0, field("ygyro", float("inf"))
        yield 16.5, field("zgyro", 3e38)
        yield 17.0, field("xacc", -1e6)
        yield 17.5, None  # a duplicate of the real packet

    def _run(self):
        try:
            self._forward()
        except Exception as exc:  # the test asserts there was none
            self.error = exc

    def _forward(self):
        while not self._stop.is_set():
            try:
                data = self.rx.recv(65536)
            except TimeoutError:
                continue
            now = time.monotonic()
            self._t0 = self._t0 or now
            t = (now - self._t0) * SPEED
            bad = self.mutate and BAD_FROM_S <= t < BAD_TO_S
            if bad and self.rng.random() < MUTATED_SHARE:
                self.tx.sendto(self._garble(data), self.out)
                self.mutated += 1
                continue
            self.tx.sendto(data, self.out)
            if bad and self.crafts and t >= self.crafts[0][0]:
                self._inject(data)

    def _inject(self, data: bytes):
        msgs = [m for m in self.parser.parse_buffer(data) or []
                if m.get_type() == "HIGHRES_IMU"]
        if not msgs:
            return
        _, bend = self.crafts.pop(0)
        if bend is None:
            self.tx.sendto(data, self.out)
        else:
            bend(msgs[0])
            self.tx.sendto(msgs[0].pack(self.mav), self.out)
        self.injected += 1

    def _garble(self, data: bytes) -> bytes:
        b = bytearray(data)
        kind = self.rng.integers(4)
        if kind == 0:
            for _ in range(self.rng.integers(1, 4)):
                b[self.rng.integers(len(b))] ^= 1 << int(self.rng.integers(8))
        elif kind == 1:
            del b[self.rng.integers(1, len(b)):]
        elif kind == 2:
            at = int(self.rng.integers(len(b)))
            b[at:at] = self.rng.bytes(int(self.rng.integers(1, 20)))
        else:
            b = bytearray(self.rng.bytes(len(b)))
        return bytes(b)

    def close(self):
        self._stop.set()
        self.thread.join(2.0)
        self.rx.close()
        self.tx.close()


FLIGHT = simulate_flight(seed=3, duration_s=FLIGHT_S)
TOW0_S = float(FLIGHT.recording.gps.tow_s[0] - FLIGHT.recording.gps.time_s[0])
NAMES = ("m1", "m3", "imu1", "imu2", "imu3", "imu4")


def _fly(mutate: bool):
    """The flight over a relay into a live run: (epoch times s on the flight's clock,
    {name: attitude rad (E, 3)}, the run, the relay, the link's counts)."""
    link_port = free_udp_port()
    relay = MutatingRelay(link_port, mutate)
    plan = LinkPlan(can_channel=None, serial=False, mavlink_imus=(0, 1, 2, 3),
                    mavlink_target=f"udpout:127.0.0.1:{relay.port}")
    run = assemble(load_config(), 4, rrd_path=None, record_raw=False, names=list(NAMES),
                   say=lambda *a: None)
    try:
        with LinkEmitter(FLIGHT, plan, speed=SPEED) as emitter:
            source = run.add_source(f"mavlink:udpin:127.0.0.1:{link_port}")
            run.start()
            time.sleep(0.3)
            emitter.start()
            assert emitter.join(120)
            time.sleep(0.5)
            run.stop(60.0)
    finally:
        relay.close()
    est = run.pipe.estimates
    t = np.array([e.time_s for e in est]) - TOW0_S  # GPS time of week to flight time
    att = {n: np.array([e.estimates[n][0][3:6] for e in est]) for n in NAMES}
    return t, att, run, relay, source.counts


def _roll_pitch_rms_deg(t, att, window):
    _, err = attitude_errors(t, att, FLIGHT.recording.reference, window)
    return np.rad2deg(np.sqrt((err[:, :2] ** 2).mean()))


@pytest.mark.realtime
def test_estimation_goes_on_through_mutated_traffic_and_comes_back_within_a_second():
    """Real time matters only as the relay's clock for when the bad stretch is: the
    flight is sent at 4x, so its 8 s of bad traffic are 2 s of wall time."""
    t_clean, clean, *_ = _fly(False)
    t_bad, bad, run, relay, link = _fly(True)
    assert relay.error is None
    assert relay.mutated > 200 and relay.injected == len(list(MutatingRelay._crafts()))
    assert link["bad_crc"] + link["truncated"] > 100, link
    guard = run.pipe.estimator.guard
    # every crafted bad sample was refused: NaN and Inf by the link, the rest by the
    # guard (the duplicate is a good sample, seen twice)
    assert link["non_finite"] >= 2, link
    for reason, count in {"imu_index": 2, "time_jump": 3, "imu_implausible": 2}.items():
        assert guard.counts[reason] >= count, guard.counts
    assert run.pipe.estimator.failures == 0
    # epochs kept coming through the bad stretch, every one finite
    during = (t_bad > BAD_FROM_S) & (t_bad < BAD_TO_S)
    assert during.sum() > 0.6 * (BAD_TO_S - BAD_FROM_S) * 50
    assert np.diff(t_bad).max() < 0.5
    assert all(np.isfinite(a).all() for a in bad.values())
    # From 1 s after the bad traffic ends, every estimator's roll and pitch are within
    # 0.25 deg RMS of the clean run's against the truth (measured: 0.00-0.09 deg worse).
    # A filter that lost a fifth of its samples for 8 s does not have the clean run's
    # state bit for bit: the paper's filter observes yaw weakly and carries what it lost
    # for tens of seconds. The batch estimate of the flight with those samples cut does
    # the same.
    after = (BAD_TO_S + 1.0, FLIGHT_S)
    for name in NAMES:
        rms_clean = _roll_pitch_rms_deg(t_clean, clean[name], after)
        rms_bad = _roll_pitch_rms_deg(t_bad, bad[name], after)
        assert rms_bad <= rms_clean + 0.25, (name, rms_clean, rms_bad)
    # the fused estimate the view shows (the primary, m1) is the clean run's
    shared, i_clean, i_bad = np.intersect1d(np.round(t_clean, 4), np.round(t_bad, 4),
                                            return_indices=True)
    late = shared > after[0]
    assert late.sum() > 0.8 * (after[1] - after[0]) * 50
    diff = np.rad2deg(np.abs(clean["m1"][i_clean] - bad["m1"][i_bad]))[late, :2]
    assert diff.max() < 0.15, diff.max(0)
