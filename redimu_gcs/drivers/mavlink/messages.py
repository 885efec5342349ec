"""What the MAVLink messages this tool reads mean, in SI units.

Shared by the tlog reader (drivers/logs/tlog.py) and the live links (drivers/mavlink/mapping.py)
so that a live run and the replay of its raw tlog see the same numbers. Every function
takes a numpy structured array of decoded payloads (framing.decode_payloads).
Frames: body FRD for IMU axes, NED for velocities.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from redimu_gcs.drivers.mavlink.dialect import common

G0 = 9.80665  # standard gravity: defines the milli-g unit of RAW_IMU / SCALED_IMU

IMU_MESSAGES = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
GPS_MESSAGES = ("GPS_INPUT", "HIL_GPS", "GPS_RAW_INT")
GPS_3D_FIX = 3  # GPS_FIX_TYPE_3D_FIX: fix_type at or above it has a velocity
GPS_2D_FIX = 2  # GPS time is valid from a 2D fix on
WEEK_S = 604_800

IGNORE_VEL_HORIZ = common.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
IGNORE_VEL_VERT = common.GPS_INPUT_IGNORE_FLAG_VEL_VERT
IGNORE_SPEED_ACC = common.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY


def imu_si(name: str, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(accel (n, 3) m/s^2, gyro (n, 3) rad/s) of IMU message `name`.

    HIGHRES_IMU is in SI units already; RAW_IMU and SCALED_IMU/2/3 in milli-g and
    milli-rad/s.
    """
    acc = np.stack([m["xacc"], m["yacc"], m["zacc"]], 1).astype(np.float64)
    gyr = np.stack([m["xgyro"], m["ygyro"], m["zgyro"]], 1).astype(np.float64)
    if name != "HIGHRES_IMU":
        acc *= G0 / 1000.0
        gyr /= 1000.0
    return acc, gyr


def imu_instance(name: str, m: np.ndarray) -> np.ndarray:
    """The sender's IMU number: the `id` field, or 0/1/2 for SCALED_IMU/2/3."""
    if name.startswith("SCALED_IMU"):
        return np.full(len(m), int(name[10:] or 1) - 1)
    return m["id"].astype(np.int64)


def own_time(name: str, m: np.ndarray) -> np.ndarray:
    """The message's own time stamp in s on the sender's clock (0 where it sent none, and
    for the messages that have no time field: AHRS2, EKF_STATUS_REPORT, STATUSTEXT)."""
    if "time_usec" in m.dtype.names:
        return m["time_usec"].astype(np.float64) / 1e6
    if "time_boot_ms" in m.dtype.names:
        return m["time_boot_ms"].astype(np.float64) / 1e3
    return np.zeros(len(m))


# --- the autopilot's own estimators (shown beside ATTITUDE, never scored) -------------

AUTOPILOT_MESSAGES = ("AHRS2", "EKF_STATUS_REPORT", "STATUSTEXT")
"""Messages with no time field of their own: their records go on "<domain>:arrival"."""

LANE_TEXT = re.compile(r"EKF|AHRS|lane|primary", re.IGNORECASE)
"""A status text (STATUSTEXT, DataFlash MSG) matching this is about the estimators."""

EKF_FLAGS = ("attitude", "velocity_horiz", "velocity_vert", "pos_horiz_rel", "pos_horiz_abs",
             "pos_vert_abs", "pos_vert_agl", "const_pos_mode", "pred_pos_horiz_rel",
             "pred_pos_horiz_abs", "uninitialized")
"""EKF_STATUS_REPORT.flags bit k (EKF_STATUS_FLAGS of ardupilotmega.xml), and bit 15:"""
EKF_GPS_GLITCHING = 1 << 15


def ekf_flag_names(flags: int) -> list[str]:
    names = [n for k, n in enumerate(EKF_FLAGS) if flags >> k & 1]
    return names + (["gps_glitching"] if flags & EKF_GPS_GLITCHING else [])


def ekf_status_text(flags: int, before: int | None) -> str | None:
    """The words of an EKF_STATUS_REPORT whose flags changed from `before` (None: the
    first one), else None."""
    if flags == before:
        return None
    text = "EKF_STATUS_REPORT: " + (", ".join(ekf_flag_names(flags)) or "no flags")
    lost = [] if before is None else ekf_flag_names(before & ~flags)
    return text + (f" (lost {', '.join(lost)})" if lost else "")


def status_text(raw: bytes) -> str | None:
    """A STATUSTEXT's text (char[50], NUL padded) when it is about the estimators."""
    text = raw.split(b"\0", 1)[0].decode("utf-8", "replace").strip()
    return f"STATUSTEXT: {text}" if LANE_TEXT.search(text) else None


@dataclass
class GpsFields:
    """What one GPS message type says, per row, before filtering (SI units)."""

    vel: np.ndarray  # (n, 3) NED m/s
    has_down: np.ndarray  # whether vel[:, 2] is measured
    usable: np.ndarray  # whether the horizontal velocity is valid
    speed_acc: np.ndarray  # 1-sigma m/s, NaN or 0 when not reported
    tow_s: np.ndarray  # GPS time of week of the fix, NaN when unknown
    week: np.ndarray  # GPS week, -1 when unknown
    gps_id: np.ndarray  # receiver number


def _gps_input(m: np.ndarray) -> GpsFields:
    flags = m["ignore_flags"].astype(np.int64)
    vel = np.stack([m["vn"], m["ve"], m["vd"]], 1).astype(np.float64)
    speed_acc = np.where(flags & IGNORE_SPEED_ACC, np.nan, m["speed_accuracy"])
    known = (m["time_week"] != 0) | (m["time_week_ms"] != 0)
    return GpsFields(vel, (flags & IGNORE_VEL_VERT) == 0, (flags & IGNORE_VEL_HORIZ) == 0,
                     speed_acc, np.where(known, m["time_week_ms"] / 1e3, np.nan),
                     np.where(known, m["time_week"], -1).astype(np.int32), m["gps_id"])


def _hil_gps(m: np.ndarray) -> GpsFields:
    n = len(m)
    vel = np.stack([m["vn"], m["ve"], m["vd"]], 1) / 100.0  # cm/s
    return GpsFields(vel, np.ones(n, bool), np.ones(n, bool), np.full(n, np.nan),
                     np.full(n, np.nan), np.full(n, -1, np.int32), m["id"])


def _gps_raw_int(m: np.ndarray) -> GpsFields:
    n = len(m)
    speed, course = m["vel"] / 100.0, np.deg2rad(m["cog"] / 100.0)  # cm/s, cdeg
    vel = np.stack([speed * np.cos(course), speed * np.sin(course), np.full(n, np.nan)], 1)
    usable = (m["vel"] != 0xFFFF) & (m["cog"] != 0xFFFF)  # UINT16_MAX: unknown
    return GpsFields(vel, np.zeros(n, bool), usable, m["vel_acc"] / 1000.0,  # mm/s
                     np.full(n, np.nan), np.full(n, -1, np.int32), np.zeros(n, np.int64))


GPS_FIELDS = {"GPS_INPUT": _gps_input, "HIL_GPS": _hil_gps, "GPS_RAW_INT": _gps_raw_int}


def gps_velocity(fix: GpsFields) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vel (n, 3) with NaN down where not measured, speed_acc with NaN where not
    reported, finite: whether the measured components are finite)."""
    vel = fix.vel.copy()
    finite = np.isfinite(vel[:, :2]).all(1) & (np.isfinite(vel[:, 2]) | ~fix.has_down)
    vel[~fix.has_down, 2] = np.nan
    speed_acc = np.where(np.isfinite(fix.speed_acc) & (fix.speed_acc > 0),
                         fix.speed_acc, np.nan)  # 0 = not reported
    return vel, speed_acc, finite
