"""Whole simulated flights over one real MAVLink/UDP link on 127.0.0.1 into the live
pipeline, sent several times faster than real time: a signed link estimates exactly what an
unsigned one does, and an autopilot that reboots mid-flight (a new sender, its sequence
and clock from zero) is bound afresh and estimated to the end of the flight."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.link_emitter import LinkClock, LinkEmitter, LinkPlan, free_udp_port
from redimu_gcs.drivers.source import open_source
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.pipeline.threads import Pipeline
from tests.drivers.mavlink.test_mavlink_signing import KEY, _key_file

SPEED = 20.0
DURATION_S = 48.0
REBOOT_S, SILENT_S = 30.0, 3.0  # flight time of the reboot, and how long it is silent


@pytest.fixture(scope="module")
def flight():
    return simulate_flight(seed=3, duration_s=DURATION_S)


class RebootingEmitter(LinkEmitter):
    """The flight's MAVLink sender reboots at REBOOT_S: silent for SILENT_S, then a new
    sender (sequence from 0) whose clock starts again from 0.5 s."""

    def _send(self, kind, n, t):
        if t >= REBOOT_S + SILENT_S and not getattr(self, "rebooted", False):
            self.rebooted = True
            self._mav.close()
            self._mav = MavlinkSender(self.plan.mavlink_target, system=1, component=1)
            self.plan = dataclasses.replace(self.plan, mavlink_clock=LinkClock(
                0.5 - (REBOOT_S + SILENT_S)))
        super()._send(kind, n, t)


def fly(flight, tmp_path, emitter=LinkEmitter, key=None, **plan):
    """The live pipeline's estimates of `flight` sent on one MAVLink link, and the run."""
    port = free_udp_port()
    options = {} if key is None else {"signing_key_file": str(_key_file(tmp_path))}
    plan = LinkPlan(can_channel=None, serial=False, mavlink_imus=(0, 1, 2, 3),
                    mavlink_target=f"udpout:127.0.0.1:{port}", mavlink_signing_key=key, **plan)
    pipe = Pipeline(LiveEstimator(load_config(), 4))
    with emitter(flight, plan, speed=SPEED) as sender:
        source = open_source(f"mavlink:udpin:127.0.0.1:{port}", pipe.ingest, options)
        pipe.add_source(source)
        pipe.start()
        sender.start()
        assert sender.join(60) and sender.error is None
        time.sleep(0.3)
        pipe.stop(60.0)
    return pipe, source, sender


@pytest.fixture(scope="module")
def unsigned(flight, tmp_path_factory):
    return fly(flight, tmp_path_factory.mktemp("unsigned"))


def test_a_signed_link_estimates_what_an_unsigned_one_does(flight, unsigned, tmp_path):
    pipe, source, sender = fly(flight, tmp_path, key=KEY)
    clean, clean_source, clean_sender = unsigned
    assert source.counts["received"] == sender._mav.counts["packets"] > 10_000
    assert not {k: v for k, v in source.counts.items() if k in (
        "unsigned", "bad_signature", "stale_signature", "duplicate")}
    assert len(pipe.estimates) == len(clean.estimates) > 2000
    for a, b in zip(pipe.estimates, clean.estimates):
        assert a.time_s == b.time_s
        for name, (state, sigma) in a.estimates.items():
            assert np.array_equal(state, b.estimates[name][0]), name
            assert np.array_equal(sigma, b.estimates[name][1]), name


def test_an_autopilot_reboot_mid_flight_is_bound_afresh_and_estimated_to_the_end(
        flight, unsigned, tmp_path):
    pipe, source, sender = fly(flight, tmp_path, emitter=RebootingEmitter,
                               silences=(("mavlink", REBOOT_S, SILENT_S),))
    clean = unsigned[0].estimates
    guard = pipe.estimator.guard
    assert sender.rebooted and guard.events == {("mavlink:1", "restarted"): 1}
    assert source.counts["duplicate"] == 0
    t = np.array([e.time_s for e in pipe.estimates])
    t_clean = np.array([e.time_s for e in clean])
    # the epochs go on after the reboot, to the end of the flight
    assert t[-1] >= t_clean[-1] - 0.1
    after = t > t_clean[0] + REBOOT_S + SILENT_S + 2.0
    assert after.sum() > 0.8 * 50 * (DURATION_S - REBOOT_S - SILENT_S - 2.0)
    # and agree with the flight without a reboot
    idx = np.searchsorted(t_clean, t[after])
    for e, j in zip(np.array(pipe.estimates, dtype=object)[after], idx):
        roll = e.estimates["m1"][0][3]
        ref = clean[min(j, len(clean) - 1)].estimates["m1"][0][3]
        assert abs(roll - ref) < np.deg2rad(1.0)
