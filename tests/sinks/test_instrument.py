"""The attitude instrument's horizon moves as a cockpit's does."""

import numpy as np

from redimu_gcs.sinks.instrument import horizon_geometry, readout_labels


def _horizon(roll, pitch):
    return horizon_geometry([roll], [pitch])["horizon"][0, 0]  # (2 ends, xy), y down


def test_level_horizon_crosses_the_centre():
    left, right = _horizon(0.0, 0.0)
    assert left[1] == right[1] == 0.0 and left[0] < 0 < right[0]


def test_nose_up_moves_the_horizon_down_and_the_plus_ladder_to_the_centre():
    left, right = _horizon(0.0, 10.0)
    assert np.allclose([left[1], right[1]], 10.0)  # 10 deg below the aircraft symbol
    ladder = horizon_geometry([0.0], [10.0])["ladder"][0]  # LADDER_DEG: -20, -10, 10, 20
    assert np.allclose(ladder[2, :, 1], 0.0)  # the +10 line is on the aircraft symbol


def test_right_bank_raises_the_horizon_on_the_right():
    left, right = _horizon(30.0, 0.0)
    assert right[1] < 0 < left[1]  # y down: the right end is up
    slope = np.degrees(np.arctan2(left[1] - right[1], right[0] - left[0]))
    assert np.isclose(slope, 30.0)


def test_sky_above_ground_below_at_any_attitude():
    for roll, pitch in [(0, 0), (60, -15), (-120, 25), (179, 5)]:
        g = horizon_geometry([roll], [pitch])
        centre = np.mean(g["horizon"][0, 0], axis=0)
        up = np.mean(g["sky"][0, 0], axis=0) - centre
        down = np.mean(g["ground"][0, 0], axis=0) - centre
        assert np.allclose(up, -down) and up @ np.array([np.sin(np.radians(roll)),
                                                         np.cos(np.radians(roll))]) < 0


def test_readout():
    assert readout_labels([1.25], [-2.0], [-179.5]) == [
        "roll   +1.2°", "pitch   -2.0°", "yaw -179.5°"]
