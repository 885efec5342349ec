"""The aligner on simulated clocks: accuracy, outliers, fallbacks, week rollover, replay identity.

Run as a script to print the measured alignment errors:
    .venv/bin/python tests/test_aligner.py
"""

from dataclasses import dataclass

import numpy as np
import pytest

from redimu_gcs.records.stream import ClockBinding
from redimu_gcs.timing.aligner import HOST, Aligner, align_batch

WEEK_S = 604800
WEEK0 = 2300
MID_WEEK = 200000.0
END_OF_WEEK = WEEK_S - 100.0
"""Start times (s into week WEEK0); from END_OF_WEEK the run crosses into the next week."""


@dataclass(frozen=True)
class TrueClock:
    """A sender clock: gps = gps0 + (1 + drift)(local - local0) + wander_s sin(2 pi (local -
    local0) / wander_period_s), gps in s since the start of week WEEK0."""

    domain: str
    gps0: float
    local0: float
    drift: float
    wander_s: float = 0.0
    wander_period_s: float = 600.0

    def gps(self, local):
        x = np.asarray(local, dtype=float) - self.local0
        return (self.gps0 + (1 + self.drift) * x
                + self.wander_s * np.sin(2 * np.pi * x / self.wander_period_s))

    def local(self, gps):
        gps = np.asarray(gps, dtype=float)
        x = self.local0 + (gps - self.gps0) / (1 + self.drift)
        for _ in range(4):
            w = 2 * np.pi / self.wander_period_s
            slope = 1 + self.drift + self.wander_s * w * np.cos(w * (x - self.local0))
            x = x - (self.gps(x) - gps) / slope
        return x


def clocks(start):
    """Offsets of hundreds of s (and one clock counting from boot), drifts of +-50 ppm,
    one drift wandering by +-20 ppm over ten minutes."""
    return [TrueClock("can:imu1", start, start - 300.0, 50e-6),
            TrueClock("mavlink:1", start, start + 450.0, -50e-6, wander_s=2e-3),
            TrueClock("serial:ttyUSB1", start, 37.0, 35e-6)]


def arrival(gps, rng):
    """Host monotonic time (its own offset and drift) of a message about an event at `gps`:
    3 ms of latency with 1 ms of jitter."""
    latency = 3e-3 + np.clip(rng.normal(0.0, 1e-3, np.shape(gps)), -2.5e-3, None)
    return 7000.0 + (1 + 20e-6) * (np.asarray(gps) - MID_WEEK) + latency


def binding(clock, local, gps, kind, arrival_s):
    week = WEEK0 + int(gps // WEEK_S)
    return ClockBinding(clock.domain, float(local), float(gps - (week - WEEK0) * WEEK_S), week,
                        kind, float(arrival_s))


def pps_bindings(clock, start, duration, rng, outliers=True):
    """One PPS edge a second, captured with 1 us of noise and reported 5 ms later; with
    outliers, 3% name the wrong second and 2% are spurious edges."""
    gps = np.arange(np.ceil(start + 0.3), start + duration)
    local = clock.local(gps) + rng.normal(0.0, 1e-6, len(gps))
    named = gps.copy()
    if outliers:
        wrong = rng.random(len(gps)) < 0.03
        named[wrong] += rng.choice([-1.0, 1.0], wrong.sum())
        spurious = rng.random(len(gps)) < 0.02
        local[spurious] += rng.uniform(-0.4, 0.4, spurious.sum())
    arr = arrival(gps + 0.005, rng)
    return [binding(clock, x, g, "pps", a) for x, g, a in zip(local, named, arr)], gps[0]


def gps_time_bindings(clock, start, duration, rng, on_fix_epochs=False):
    """GPS_INPUT-like: 5 Hz, stamped exactly on the local clock, GPS time truncated to ms.
    The events are at random phases, or on whole fix epochs of 200 ms."""
    gps = np.arange(np.ceil(start + 0.3), start + duration, 0.2)
    if not on_fix_epochs:
        gps = gps + rng.uniform(0.0, 0.05, len(gps))
    named = np.floor(np.round(gps * 1e6) / 1e3) / 1e3
    arr = arrival(gps, rng)
    return ([binding(clock, x, g, "gps_time", a)
             for x, g, a in zip(clock.local(gps), named, arr)], gps[0])


def by_arrival(bindings):
    return sorted(bindings, key=lambda b: b.arrival_s)


def mapped_errors(bindings, clock, start, duration, rng, rate_hz=100.0):
    """Errors (s) of the clock's sample times mapped as a live run does: each sample with the
    bindings that arrived before it. Returns (true gps, error, bound)."""
    local = np.arange(clock.local(start), clock.local(start + duration), 1.0 / rate_hz)
    gps = clock.gps(local)
    arr = arrival(gps, rng)
    before = np.searchsorted([b.arrival_s for b in bindings], arr, side="right")
    mapped, bound = align_batch(bindings, clock.domain, local, arr, before)
    return gps, mapped - gps, bound


def pps_run(seed, start=MID_WEEK, duration=300.0, outliers=True):
    rng = np.random.default_rng(seed)
    cl = clocks(start)
    bindings, first = [], {}
    for c in cl:
        b, first[c.domain] = pps_bindings(c, start, duration, rng, outliers)
        bindings += b
    return cl, by_arrival(bindings), first, rng


def worst_error_after(seconds, clock_list, bindings, first, start, duration, rng):
    worst = {}
    for c in clock_list:
        gps, err, bound = mapped_errors(bindings, c, start, duration, rng)
        after = gps >= first[c.domain] + seconds
        assert bound[after].all()
        worst[c.domain] = float(np.abs(err[after]).max())
    return worst


@pytest.mark.parametrize("seed", range(4))
def test_pps_aligns_every_domain_within_100_us_from_10_s_after_the_first_edge(seed):
    start = END_OF_WEEK if seed % 2 else MID_WEEK
    cl, bindings, first, rng = pps_run(seed, start)
    worst = worst_error_after(10.0, cl, bindings, first, start, 300.0, rng)
    assert max(worst.values()) < 100e-6, worst
    # Without the wandering drift, the error is the PPS capture noise.
    assert worst["can:imu1"] < 10e-6 and worst["serial:ttyUSB1"] < 10e-6, worst


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("on_fix_epochs", [False, True])
def test_gps_time_with_ms_resolution_aligns_within_1_ms(seed, on_fix_epochs):
    rng = np.random.default_rng(seed)
    start = END_OF_WEEK if seed % 2 else MID_WEEK
    cl = clocks(start)
    bindings, first = [], {}
    for c in cl:
        b, first[c.domain] = gps_time_bindings(c, start, 150.0, rng, on_fix_epochs)
        bindings += b
    worst = worst_error_after(10.0, cl, by_arrival(bindings), first, start, 150.0, rng)
    # Truncated to whole ms, the GPS time's fraction of a ms is lost: the aligner assumes
    # half a ms, so events on whole ms (fix epochs) come out 0.5 ms late.
    assert max(worst.values()) < (0.6e-3 if on_fix_epochs else 0.3e-3), worst


def test_status_gives_offset_drift_residual_and_counts():
    cl, bindings, _, _ = pps_run(seed=5)
    aligner = Aligner()
    accepted = [aligner.add(b) for b in bindings]
    status = aligner.status()
    assert status.reference_week == WEEK0
    assert list(status.domains) == sorted(c.domain for c in cl)
    for c in cl:
        s = status.domains[c.domain]
        assert s.bound and s.basis == "pps"
        assert s.received == 299 and 0 < s.rejected < 40 and s.resets == 0
        assert s.bindings <= 31  # the 30 s window
        assert s.residual_s < 20e-6
        assert s.offset_s == pytest.approx(float(c.gps(s.local_ref_s)) - s.local_ref_s,
                                           abs=50e-6)
        if c.wander_s == 0:
            assert s.drift == pytest.approx(c.drift, abs=0.2e-6)
    assert sum(not a for a in accepted) == sum(s.rejected for s in status.domains.values())
    assert status.host.bound and status.host.basis == HOST and status.host.residual_s < 2e-3


def test_pps_outweighs_gps_time_in_one_domain():
    rng = np.random.default_rng(11)
    c = clocks(MID_WEEK)[0]
    pps, first = pps_bindings(c, MID_WEEK, 120.0, rng, outliers=False)
    coarse, _ = gps_time_bindings(c, MID_WEEK, 120.0, rng)
    bindings = by_arrival(pps + coarse)
    gps, err, _ = mapped_errors(bindings, c, MID_WEEK, 120.0, rng)
    assert np.abs(err[gps >= first + 10]).max() < 20e-6
    aligner = Aligner()
    for b in bindings:
        aligner.add(b)
    assert aligner.status().domains[c.domain].basis == "pps"


def test_a_domain_without_bindings_is_unbound_and_falls_back_to_arrival_time():
    aligner = Aligner()
    assert aligner.to_gps("can:imu9", 12.5, 7100.25) == (7100.25, False)
    assert aligner.to_gps("can:imu9", 12.5) == (12.5, False)
    s = aligner.status().domains["can:imu9"]
    assert not s.bound and s.basis == "arrival" and s.bindings == 0 and np.isnan(s.offset_s)
    assert not aligner.status().host.bound

    cl, bindings, _, rng = pps_run(seed=2, duration=60.0, outliers=False)
    for b in bindings:
        aligner.add(b)
    # Once other domains relate host arrival time to GPS time, arrival time maps through it.
    gps = MID_WEEK + np.arange(20.0, 60.0, 0.01)
    arr = arrival(gps, rng)
    mapped, bound = aligner.to_gps("can:imu9", np.zeros(len(gps)), arr)
    assert not bound
    assert np.abs(mapped - gps).max() < 10e-3  # latencies and jitter: a few ms
    s = aligner.status().domains["can:imu9"]
    assert not s.bound and s.basis == HOST
    assert all(aligner.status().domains[c.domain].bound for c in cl)


def test_a_week_rollover_keeps_gps_time_continuous():
    cl, bindings, first, rng = pps_run(seed=4, start=END_OF_WEEK, outliers=False)
    assert {b.week for b in bindings} == {WEEK0, WEEK0 + 1}
    assert min(b.gps_s for b in bindings) < 200 and max(b.gps_s for b in bindings) > WEEK_S - 100
    c = cl[0]
    gps, err, _ = mapped_errors(bindings, c, END_OF_WEEK, 300.0, rng)
    after = gps >= first[c.domain] + 10
    assert gps[-1] > WEEK_S + 150  # past the end of the reference week, not wrapped
    assert np.abs(err[after]).max() < 10e-6


def test_a_sender_reboot_restarts_its_fit():
    rng = np.random.default_rng(8)
    before = TrueClock("can:imu1", MID_WEEK, 5000.0, 40e-6)
    after = TrueClock("can:imu1", MID_WEEK + 100.0, 2.0, -30e-6)  # clock restarts near 0
    b1, first = pps_bindings(before, MID_WEEK, 100.0, rng, outliers=False)
    b2, restart = pps_bindings(after, MID_WEEK + 100.0, 100.0, rng, outliers=False)
    bindings = by_arrival(b1 + b2)
    gps, err, _ = mapped_errors(bindings, after, MID_WEEK + 100.0, 100.0, rng)
    assert np.abs(err[gps >= restart + 10]).max() < 10e-6
    aligner = Aligner()
    for b in bindings:
        aligner.add(b)
    s = aligner.status().domains["can:imu1"]
    assert s.resets == 1 and s.rejected == 5


def test_live_interleaving_and_batch_mapping_are_bit_identical():
    cl, bindings, _, rng = pps_run(seed=3, duration=60.0)
    c = cl[1]
    local = np.arange(c.local(MID_WEEK), c.local(MID_WEEK + 60.0), 0.013)
    arr = arrival(c.gps(local), rng)
    # The live run: records and bindings through one Aligner in arrival order.
    aligner = Aligner()
    live = np.empty(len(local))
    j = 0
    for i, (x, a) in enumerate(zip(local, arr)):
        while j < len(bindings) and bindings[j].arrival_s <= a:
            aligner.add(bindings[j])
            j += 1
        live[i], _ = aligner.to_gps(c.domain, x, a)
    before = np.searchsorted([b.arrival_s for b in bindings], arr, side="right")
    replay, _ = align_batch(bindings, c.domain, local, arr, before)
    np.testing.assert_array_equal(replay, live)
    # Mapping after all bindings: scalars and arrays agree bit for bit too.
    for b in bindings[j:]:
        aligner.add(b)
    afterwards, bound = align_batch(bindings, c.domain, local)
    assert bound.all()
    np.testing.assert_array_equal(afterwards, aligner.to_gps(c.domain, local)[0])
    assert aligner.to_gps(c.domain, float(local[7]))[0] == afterwards[7]


def test_an_unknown_binding_kind_is_an_error():
    with pytest.raises(ValueError, match="kind"):
        Aligner().add(ClockBinding("x", 1.0, 2.0, WEEK0, "ntp", 3.0))


def test_non_finite_bindings_are_rejected():
    aligner = Aligner()
    assert not aligner.add(ClockBinding("x", 1.0, float("inf"), WEEK0, "pps", 3.0))
    assert aligner.to_gps("x", 5.0, 9.0) == (9.0, False)
    s = aligner.status().domains["x"]
    assert not s.bound and s.basis == "arrival" and s.received == 1 and s.rejected == 1


if __name__ == "__main__":
    for seed in range(4):
        start = END_OF_WEEK if seed % 2 else MID_WEEK
        cl, bindings, first, rng = pps_run(seed, start)
        worst = worst_error_after(10.0, cl, bindings, first, start, 300.0, rng)
        print(f"pps, seed {seed}, 300 s: worst error from 10 s after the first edge, us:",
              {k: round(v * 1e6, 1) for k, v in worst.items()})
    for seed in range(3):
        for on_fix_epochs in (False, True):
            rng = np.random.default_rng(seed)
            start = END_OF_WEEK if seed % 2 else MID_WEEK
            cl = clocks(start)
            bs, first = [], {}
            for c in cl:
                b, first[c.domain] = gps_time_bindings(c, start, 300.0, rng, on_fix_epochs)
                bs += b
            worst = worst_error_after(10.0, cl, by_arrival(bs), first, start, 300.0, rng)
            print(f"gps_time, seed {seed}, on fix epochs {on_fix_epochs}, 300 s: worst error "
                  "from 10 s on, us:", {k: round(v * 1e6, 1) for k, v in worst.items()})
