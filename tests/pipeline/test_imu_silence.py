"""One IMU's own logging gap: it stops logging for a while as the others go on (a sensor or
its bus dropping out). After `logging_gap_s` of silence its epochs are not an estimate from
it: its export rows are flagged `held`, Method 3 leaves its filter out, and when it logs
again its filters restart from the fusion of the IMUs that stayed live (bank.py). It was:
imu3 walked 20 s on its last input (13.6 deg off) and came back from there, 1.8 deg off for
the next 10 s against 0.2 for the others, with nothing in the export to say so."""

import csv

import numpy as np
import pytest

from redimu_gcs.drivers.sim.faults import Dropout
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.estimation.metrics import attitude_errors
from redimu_gcs.pipeline.aligned_recording import align_records
from redimu_gcs.pipeline.batch import estimate
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.stream_estimator import LiveEstimator
from redimu_gcs.sinks.export import write_export
from redimu_gcs.sinks.pipeline_sinks import estimates_to_columns
from tests.replayed import replayed_records

SILENT = (40.0, 60.0)
NAMES = ["imu1", "imu3", "m1", "m3", "m3:1+2", "m1f", "m3f", "imu3b", "m3b"]


@pytest.fixture(scope="module", params=[7, 8])
def silent_run(request):
    flight = simulate_flight(seed=request.param, duration_s=100.0, imu_count=3,
                             faults=[Dropout(2, SILENT[0], SILENT[1] - SILENT[0])])
    return flight.recording, estimate(flight.recording, load_config(), NAMES, fdi=True)


def _rms_deg(run, truth, name, span):
    _, err = attitude_errors(run.epochs.time_s, run.result.x[name][:, 3:], truth, span)
    return float(np.sqrt(np.mean(np.rad2deg(err[:, :2]) ** 2)))


def test_the_silent_imu_restarts_from_the_others_when_it_logs_again(silent_run):
    rec, run = silent_run
    after = (SILENT[1], SILENT[1] + 10.0)
    back = _rms_deg(run, rec.reference, "imu3", after)
    others = _rms_deg(run, rec.reference, "m3:1+2", after)
    assert back < 0.6 and back < 3.0 * others, (back, others)
    # Method 3 fuses only the live IMUs while IMU 3 is silent: it is the fusion of 1 and 2
    during = (SILENT[0] + 1.5, SILENT[1])
    t = run.epochs.time_s
    inside = (t > during[0]) & (t < during[1])
    np.testing.assert_allclose(run.result.x["m3"][inside], run.result.x["m3:1+2"][inside],
                               rtol=0, atol=1e-6)


def test_the_silent_imus_bias_state_filter_restarts_too(silent_run):
    """Its bias-state filter walked the silence on held inputs with its biases; it
    restarts from the live IMUs' filters with its turn-on biases. Measured over the 10 s
    after: imu3b 0.53 and 0.27 deg (1.8 before the restart); m3b 0.09 and 0.05."""
    rec, run = silent_run
    after = (SILENT[1], SILENT[1] + 10.0)
    back = _rms_deg(run, rec.reference, "imu3b", after)
    others = _rms_deg(run, rec.reference, "m3:1+2", after)
    assert back < 0.6 and back < 3.0 * others, (back, others)
    assert _rms_deg(run, rec.reference, "m3b", after) < 0.6


def test_the_export_flags_the_silent_imus_own_rows(silent_run, tmp_path):
    _, run = silent_run
    path = tmp_path / "x.csv"
    write_export(str(path), run.time_s, run.result.names, run.result.x, run.result.sigma,
                 run.result.held)
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:5] == ["time_s", "estimator", "roll_deg", "pitch_deg", "yaw_deg"]
    src = np.repeat(run.epochs.time_s, len(NAMES))
    held = np.array([r["held"] == "1" for r in rows])
    imu3 = np.array([r["estimator"] in ("imu3", "imu3b") for r in rows])
    assert not held[~imu3].any()
    # flagged from one logging_gap_s (1 s) into the silence to its end, and nowhere else
    assert held[imu3 & (src > SILENT[0] + 1.1) & (src < SILENT[1] - 0.1)].all()
    assert not held[imu3 & ((src < SILENT[0] + 0.9) | (src > SILENT[1] + 0.1))].any()


def test_live_gives_the_replay_estimates_and_flags_through_a_silence(tmp_path):
    """The live path steps the same bank with the same silence rule, bit for bit."""
    flight = simulate_flight(seed=7, duration_s=60.0, imu_count=3,
                             faults=[Dropout(2, 20.0, 15.0)])
    records = replayed_records(flight, tmp_path / "f.tlog", 60)
    config = load_config()
    names = ["imu3", "m1", "m3", "m3f", "imu3b", "m3bf", "m1bf"]
    live = LiveEstimator(config, 3, names)
    out = live.process(records) + live.finish()
    _, _, x, _, held = estimates_to_columns(out)
    run = estimate(align_records(records, imu_count=3).recording, config, names)
    assert held["imu3"].sum() > 13 * 50 and not held["m3"].any()
    for name in names:
        np.testing.assert_array_equal(held[name], run.result.held[name])
        np.testing.assert_array_equal(x[name], run.result.x[name])
