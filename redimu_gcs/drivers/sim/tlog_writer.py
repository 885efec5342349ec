"""Write a simulated flight as a MAVLink2 telemetry log (.tlog).

Each record is an 8-byte big-endian wall time in µs (start_unix_s + sim time) followed by one
MAVLink2 packet from system 1, component 1, in time order:
  HIGHRES_IMU  one per IMU sample; time_usec = sim time in µs (sender clock), `id` = IMU index
               from 0, fields_updated = the accel and gyro bits, other fields 0;
  GPS_INPUT    one per GPS fix; time_usec = sim time, GPS week and ms of week, NED velocity,
               speed accuracy, position from the truth;
  ATTITUDE     the truth at 50 Hz (the recording's reference); rates are the true body rates.
At equal times the order is HIGHRES_IMU (by IMU index), GPS_INPUT, ATTITUDE. The output depends
on the flight only (no wall clock), so the same flight always gives the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.raw_tlog import tlog_bytes

from .flight import SimulatedFlight

IMU_FIELDS_UPDATED = (common.HIGHRES_IMU_UPDATED_XACC | common.HIGHRES_IMU_UPDATED_YACC
                      | common.HIGHRES_IMU_UPDATED_ZACC | common.HIGHRES_IMU_UPDATED_XGYRO
                      | common.HIGHRES_IMU_UPDATED_YGYRO | common.HIGHRES_IMU_UPDATED_ZGYRO)
GPS_FIX_3D = 3
GPS_HDOP = GPS_VDOP = 1.0
GPS_HORIZ_ACCURACY_M = 1.5
GPS_VERT_ACCURACY_M = 3.0
GPS_SATELLITES = 10

_KIND_IMU, _KIND_GPS, _KIND_ATTITUDE = 0, 1, 2


SENDER_BOOT_S = 10.0
"""The sender's clock at the start of the flight. A real autopilot has been up a while, and
MAVLink reads a time stamp of 0 as 'unknown', so the sim's clock does not start at 0."""


PROGRESS_EVERY = 10_000
"""write_flight_tlog's progress callback is called once per this many messages."""


def write_flight_tlog(flight: SimulatedFlight, path, start_unix_s: float = 1.7e9,
                      sender_boot_s: float = SENDER_BOOT_S, progress=None) -> int:
    """Write `flight` to `path` as a tlog; returns the number of messages written.

    Message time stamps are sim time + sender_boot_s on the sender's clock; the tlog's
    receive stamps are start_unix_s + sim time. Written to PATH.part, renamed to PATH when
    whole: an OSError (a full disk) leaves PATH.part. progress: called with (messages
    packed, messages) at the start, every PROGRESS_EVERY messages and at the end.
    """
    rec = flight.recording
    imu, gps, ref = rec.imu, rec.gps, rec.reference
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)

    imu_us = _micros(imu.time_s)
    gps_us = _micros(gps.time_s)
    ref_t = ref.time_s if ref is not None else np.zeros(0)
    ref_us = _micros(ref_t)
    times = np.concatenate([imu_us, gps_us, ref_us])
    kinds = np.concatenate([np.full(len(imu_us), _KIND_IMU), np.full(len(gps_us), _KIND_GPS),
                            np.full(len(ref_us), _KIND_ATTITUDE)])
    rows = np.concatenate([np.arange(len(imu_us)), np.arange(len(gps_us)), np.arange(len(ref_us))])
    sub = np.concatenate([imu.imu, np.zeros(len(gps_us) + len(ref_us), dtype=imu.imu.dtype)])
    order = np.lexsort((rows, sub, kinds, times))
    if progress is not None:
        progress(0, len(order))

    imu_rows = np.column_stack([imu.accel, imu.gyro]).tolist()
    imu_ids = imu.imu.tolist()
    gps_alt = flight.truth.sample(gps.time_s).alt_m if len(gps) else np.zeros(0)
    gps_rows = _gps_rows(gps, gps_alt)
    if ref is not None:
        rates = flight.truth.sample(ref_t).gyro
        att_rows = np.column_stack([ref.euler_rad, rates]).tolist()
        att_ms = np.round((ref_t + sender_boot_s) * 1e3).astype(np.int64).tolist()
    start_us = int(round(start_unix_s * 1e6))
    boot_us = int(round(sender_boot_s * 1e6))
    all_us = times.tolist()

    stamps, packets = [], []
    for done, i in enumerate(order.tolist(), 1):
        if progress is not None and done % PROGRESS_EVERY == 0:
            progress(done, len(order))
        kind, row = kinds[i], rows[i]
        t_us = all_us[i]
        if kind == _KIND_IMU:
            ax, ay, az, gx, gy, gz = imu_rows[row]
            msg = common.MAVLink_highres_imu_message(
                t_us + boot_us, ax, ay, az, gx, gy, gz, 0, 0, 0, 0, 0, 0, 0, IMU_FIELDS_UPDATED,
                imu_ids[row])
        elif kind == _KIND_GPS:
            msg = common.MAVLink_gps_input_message(t_us + boot_us, *gps_rows[row])
        else:
            msg = common.MAVLink_attitude_message(att_ms[row], *att_rows[row])
        stamps.append(start_us + t_us)
        packets.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    if progress is not None:
        progress(len(order), len(order))
    part = Path(f"{path}.part")  # renamed into place when whole; an OSError leaves it
    part.write_bytes(tlog_bytes(stamps, packets))
    part.replace(path)
    return len(order)


def _micros(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e6).astype(np.int64)


def _gps_rows(gps, alt_m: np.ndarray) -> list[tuple]:
    """GPS_INPUT fields after time_usec, one tuple per fix."""
    rows = []
    for k in range(len(gps)):
        vn, ve, vd = gps.vel_ned[k].tolist()
        ignore = 0
        if np.isnan(vd):
            ignore |= common.GPS_INPUT_IGNORE_FLAG_VEL_VERT
            vd = 0.0
        speed_acc = float(gps.speed_acc[k])
        if np.isnan(speed_acc):
            ignore |= common.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY
            speed_acc = 0.0
        rows.append((
            0, ignore, int(round(float(gps.tow_s[k]) * 1e3)), int(gps.week[k]), GPS_FIX_3D,
            int(round(float(gps.lat_deg[k]) * 1e7)), int(round(float(gps.lon_deg[k]) * 1e7)),
            float(alt_m[k]), GPS_HDOP, GPS_VDOP, vn, ve, vd, speed_acc,
            GPS_HORIZ_ACCURACY_M, GPS_VERT_ACCURACY_M, GPS_SATELLITES,
        ))
    return rows
