"""Estimator names: imuK, m1/m2/m3/m2c, METHOD:1+2+4."""

import pytest

from redimu_gcs.estimation.names import (
    EstimatorNameError,
    all_subsets,
    parse_estimator,
)
from redimu_gcs.pipeline.batch import default_names


def test_names():
    assert parse_estimator("imu3", 4).imus == (2,)
    assert parse_estimator("m1", 4).imus == (0, 1, 2, 3)
    s = parse_estimator("m3:4+1+2", 4)
    assert s.name == "m3:1+2+4" and s.imus == (0, 1, 3) and s.kind == "m3"
    assert parse_estimator("m2:1+2+3", 3).name == "m2"  # the full set has the short name


@pytest.mark.parametrize("bad", ["imu0", "imu5", "m4", "m1:1", "m1:1+x", "imu", "x"])
def test_bad_names(bad):
    with pytest.raises(EstimatorNameError):
        parse_estimator(bad, 4)


def test_default_and_subsets():
    assert default_names([0, 1, 2], 3) == ["imu1", "imu2", "imu3", "m1", "m2", "m3", "m1f", "m3f"]
    # an IMU without samples leaves the default set, and the methods name the subset
    assert default_names([0, 2], 3) == ["imu1", "imu3", "m1:1+3", "m2:1+3", "m3:1+3",
                                        "m1f:1+3", "m3f:1+3"]
    subsets = all_subsets(4)
    assert len(subsets) == 11  # the paper's Table 5 rows
    assert subsets[0] == (0, 1) and subsets[-1] == (0, 1, 2, 3)
