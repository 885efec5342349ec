"""The autopilot's own estimators in an ArduPilot .bin: the attitudes it logs beside ATT,
and its messages about them (read by drivers/logs/dataflash.py, on its boot clock).

Attitude sources (Roll, Pitch, Yaw in deg; yaw 0..360 is put in (-180, 180]):
    AHR2                                  "AHR2" (the backup AHRS, DCM)
    EKF1 (ArduPilot 3.3 and before)       "EKF1" (the legacy single-core EKF)
    NKF1, NKF6 (EKF2, ArduPilot 3.5-3.6)  "EKF2 core 0", "EKF2 core 1"
    NKF1 with a core field C (4.0 on)     "EKF2 core C"
    XKF1, XKF6, XKF1 with C               "EKF3 core ...", as EKF2
Events (AutopilotEvents text):
    MSG  its text, when it names an EKF, the AHRS, a lane or a primary
         (drivers/mavlink/messages.py LANE_TEXT)
    ERR  the EKF check, the EKF failsafe and a change of EKF primary, in words
    EV   arming, disarming and an EKF yaw reset
Messages without a time field (MSG, EV, ERR before ArduPilot 3.4) take DFReader's time
stamp, the time of the last timed message read before them (within one IMU sample).
"""

from __future__ import annotations

import numpy as np

from redimu_gcs.drivers.mavlink.messages import LANE_TEXT
from redimu_gcs.records.batch import AttitudeSamples, AutopilotEvents, autopilot_events

ATTITUDE_TYPES = ("AHR2", "EKF1", "NKF1", "NKF6", "XKF1", "XKF6")
EVENT_TYPES = ("MSG", "EV", "ERR")
TYPES = (*ATTITUDE_TYPES, *EVENT_TYPES)

_ERR_TEXT = {  # ArduCopter defines.h: ERROR_SUBSYSTEM_* -> {ERROR_CODE_*: words}
    16: {2: "EKF check: bad variance", 0: "EKF check: variance cleared"},
    17: {1: "EKF failsafe", 0: "EKF failsafe resolved"},
}
_EKF_PRIMARY = 24  # its error code is the new primary core
_EV_TEXT = {10: "armed", 11: "disarmed", 62: "EKF yaw reset"}  # AP_Logger LogEvent


def attitude_source(m) -> str:
    """The source name of an attitude message (see the module doc)."""
    kind = m.get_type()
    if kind in ("AHR2", "EKF1"):
        return kind
    ekf = "EKF2" if kind.startswith("N") else "EKF3"
    if "C" in m.fmt.colhash:
        return f"{ekf} core {int(m.C)}"
    return f"{ekf} core {0 if kind.endswith('1') else 1}"


def event_text(m) -> str | None:
    """An event's words, or None when the message is not about the estimators."""
    kind = m.get_type()
    if kind == "MSG":
        text = str(m.Message).strip()
        return f"MSG: {text}" if LANE_TEXT.search(text) else None
    if kind == "ERR":
        if m.Subsys == _EKF_PRIMARY:
            return f"ERR: EKF primary changed to core {m.ECode}"
        words = _ERR_TEXT.get(m.Subsys, {}).get(m.ECode)
        return f"ERR: {words}" if words else None
    words = _EV_TEXT.get(m.Id)
    return f"EV: {words}" if words else None


class LaneCollect:
    """Rows of the attitude sources and the events of a log, as read.

    timebase: DFReader's clock timebase (s), taken from a message's `_timestamp` to give
    the boot time of a message with no time field of its own.
    """

    def __init__(self, timebase: float = 0.0):
        self.timebase = timebase
        self.attitude: dict[str, list[tuple]] = {}
        self.events: list[tuple[float, str]] = []

    def add(self, m, time_s) -> None:
        """m: a message of TYPES; time_s: its boot time (s) by its own field, or None."""
        if m.get_type() in ATTITUDE_TYPES:
            self.attitude.setdefault(attitude_source(m), []).append(
                (time_s, m.Roll, m.Pitch, m.Yaw))
            return
        text = event_text(m)
        if text is not None:
            t = time_s if time_s is not None else m._timestamp - self.timebase
            self.events.append((t, text))

    def sources(self, domain: str) -> tuple[AttitudeSamples, ...]:
        """Every source with a finite row, in the order of first appearance."""
        out = []
        for name, rows in self.attitude.items():
            samples = attitude_samples(np.array(rows, dtype=np.float64), name, domain)
            if len(samples):
                out.append(samples)
        return tuple(out)

    def event_log(self, domain: str) -> AutopilotEvents | None:
        return autopilot_events(self.events, domain)


def attitude_samples(rows: np.ndarray, name: str, domain: str) -> AttitudeSamples:
    """rows (n, 4): time s, roll, pitch, yaw deg (yaw 0..360 or +-180) -> AttitudeSamples in
    rad, yaw in (-pi, pi], sorted by time; rows with a non-finite value are left out."""
    rows = rows.reshape(-1, 4)
    rows = rows[np.isfinite(rows).all(1)]
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    euler = np.deg2rad(rows[:, 1:4])
    euler[:, 2] = np.pi - np.mod(np.pi - euler[:, 2], 2.0 * np.pi)
    return AttitudeSamples(rows[:, 0], euler, name, domain)
