"""The estimates of one batch run and what went into them."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from redimu_gcs.estimation.bank import BankResult
from redimu_gcs.estimation.calibration.gps_delay import DelayEstimate
from redimu_gcs.estimation.fdi.monitor import HealthHistory
from redimu_gcs.estimation.initialization import InitialReport
from redimu_gcs.estimation.names import EstimatorSpec
from redimu_gcs.records.batch import Recording
from redimu_gcs.timing.clock import ClockModel
from redimu_gcs.timing.epochs import Epochs


@dataclass(frozen=True)
class EstimateRun:
    """The estimates of one run and what went into them.

    time_s: (E,) epoch times, GPS time of week when `clock.bound`, else the source clock.
    """

    recording: Recording
    epochs: Epochs
    clock: ClockModel
    time_s: np.ndarray
    specs: list[EstimatorSpec]
    result: BankResult
    init: InitialReport
    gps_used: int
    use_gps: bool
    health: HealthHistory | None = None
    refused: Counter = field(default_factory=Counter)
    """Samples refused before the epochs, by reason (pipeline/record_guard.py)."""
    warnings: list = field(default_factory=list)
    """(epoch, line) per configuration warning: a reading past an IMU's configured range
    (estimation/fdi/saturation.py), with the fault detection run or not."""
    gaps: list = field(default_factory=list)
    """(last sample before, first sample after) in s on the source clock, per logging gap
    (pipeline/logging_gaps.py): no epochs there, the filters started afresh after it."""
    gps_delay: DelayEstimate | None = None
    """The GPS delay measured from the flight (estimation/calibration/gps_delay.py), or
    None when it does not resolve one."""
    configured_delay_s: float = 0.0
    """The GPS delay the filters used (gps.delay_s), s."""
    imu_offsets: dict = field(default_factory=dict)
    """{IMU k: OffsetEstimate} each IMU's clock against IMU 1's, measured from the rates
    (estimation/calibration/imu_offsets.py)."""
    offsets_applied: tuple = ()
    """The IMUs (from 0) whose measured offsets were taken out of their time stamps."""
