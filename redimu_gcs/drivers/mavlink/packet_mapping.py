"""Records of a few packets, one packet at a time: MessageMapper's per-packet twin.

MessageMapper (drivers/mavlink/mapping.py) decodes a batch with numpy, one pass per
message type, at a fixed cost whatever the batch's size. A live link mostly hands it a
packet or two, so a small batch is decoded here instead, with the message's own struct
and plain float arithmetic (which runs when, and the bench: mapping.py's docstring). The
two give the same records, bit for bit: the same operations in the same order on the
same IEEE doubles (float32 fields widen exactly; a scale is one multiply or divide, as in
numpy), the same drop reasons and the same record order
(tests/drivers/mavlink/test_mavlink_packets.py runs both over whole flights and damaged
input). GPS_RAW_INT needs a cosine and sine, which numpy and the C library may round
differently, so a batch holding one goes through numpy.
"""

from __future__ import annotations

import math
from collections import Counter

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.framing import MAGIC_V2, MSGID
from redimu_gcs.drivers.mavlink.messages import (
    G0,
    GPS_2D_FIX,
    GPS_3D_FIX,
    GPS_MESSAGES,
    IGNORE_SPEED_ACC,
    IGNORE_VEL_HORIZ,
    IGNORE_VEL_VERT,
    IMU_MESSAGES,
    WEEK_S,
    status_text,
)
from redimu_gcs.records.stream import (
    AttitudeSample,
    AutopilotEvent,
    ClockBinding,
    GpsVelocity,
    ImuSample,
)

_MILLI_G = G0 / 1000.0  # the constant numpy multiplies by (mavlink.messages.imu_si)
_NAN = float("nan")


def _fields(name: str):
    cls = common.mavlink_map[MSGID[name]]
    return cls.unpacker.unpack, cls.unpacker.size, cls.ordered_fieldnames


def _own_time(f: dict) -> float:
    """messages.own_time for one message."""
    if "time_usec" in f:
        return f["time_usec"] / 1e6
    if "time_boot_ms" in f:
        return f["time_boot_ms"] / 1e3
    return 0.0


class _Packet:
    """One packet's decoded fields and where it came from."""

    __slots__ = ("f", "name", "domain", "arrival")

    def __init__(self, f, name, domain, arrival):
        self.f, self.name, self.domain, self.arrival = f, name, domain, arrival

    def time(self, mapper, note: bool = True) -> tuple[float, str]:
        """(local_s, domain): own time, or its arrival on "<domain>:arrival" when 0."""
        own = _own_time(self.f)
        if own == 0:
            if note:
                mapper.notes[f"fallback_time:{self.name}"] += 1
            return self.arrival, f"{self.domain}:arrival"
        return own, self.domain


def _imu(mapper, p: _Packet, dropped: Counter, out: list) -> None:
    f = p.f
    acc = (float(f["xacc"]), float(f["yacc"]), float(f["zacc"]))
    gyr = (float(f["xgyro"]), float(f["ygyro"]), float(f["zgyro"]))
    if p.name != "HIGHRES_IMU":
        acc = (acc[0] * _MILLI_G, acc[1] * _MILLI_G, acc[2] * _MILLI_G)
        gyr = (gyr[0] / 1000.0, gyr[1] / 1000.0, gyr[2] / 1000.0)
    if not all(map(math.isfinite, acc + gyr)):
        dropped["non_finite"] += 1
        return
    ident = int(p.name[10:] or 1) - 1 if p.name.startswith("SCALED_IMU") else f["id"]
    imu = mapper.imu_index(p.name, ident)
    if imu < 0:
        dropped["unmapped_imu"] += 1
        return
    t, domain = p.time(mapper)
    out.append(ImuSample(imu, t, acc, gyr, domain, p.arrival))


def _gps_fields(p: _Packet):
    """messages.GPS_FIELDS for one GPS_INPUT or HIL_GPS:
    (vel, has_down, usable, speed_acc, tow_s, week, gps_id)."""
    f = p.f
    if p.name == "GPS_INPUT":
        flags = f["ignore_flags"]
        known = f["time_week"] != 0 or f["time_week_ms"] != 0
        return ((float(f["vn"]), float(f["ve"]), float(f["vd"])),
                (flags & IGNORE_VEL_VERT) == 0, (flags & IGNORE_VEL_HORIZ) == 0,
                _NAN if flags & IGNORE_SPEED_ACC else float(f["speed_accuracy"]),
                f["time_week_ms"] / 1e3 if known else _NAN,
                f["time_week"] if known else -1, f["gps_id"])
    return ((f["vn"] / 100.0, f["ve"] / 100.0, f["vd"] / 100.0), True, True, _NAN, _NAN,
            -1, f["id"])


def _gps(mapper, p: _Packet, dropped: Counter, out: list) -> None:
    f = p.f
    vel, has_down, usable, speed_acc, tow, week, gps_id = _gps_fields(p)
    reason = None
    if f["fix_type"] < GPS_3D_FIX:
        reason = "no_3d_fix"
    elif not usable:
        reason = "no_velocity"
    elif not (math.isfinite(vel[0]) and math.isfinite(vel[1])
              and (math.isfinite(vel[2]) or not has_down)):
        reason = "non_finite"
    if mapper.gps_id is not None:
        primary = mapper.gps_id
    else:
        primary = mapper.primary_gps(p.domain, gps_id, reason is None)
    if reason is None and gps_id != primary:
        reason = "secondary_gps"
    if reason is not None:
        dropped[reason] += 1
    else:
        if not has_down:
            vel = (vel[0], vel[1], _NAN)
        if not (math.isfinite(speed_acc) and speed_acc > 0):  # 0 = not reported
            speed_acc = _NAN
        t, domain = p.time(mapper)
        out.append(GpsVelocity(t, vel, speed_acc, tow, week, f["lat"] / 1e7, f["lon"] / 1e7,
                          domain, p.arrival))
    if (p.name == "GPS_INPUT" and f["fix_type"] >= GPS_2D_FIX and week >= 0
            and math.isfinite(tow) and tow < WEEK_S):
        t, domain = p.time(mapper, note=False)
        out.append(ClockBinding(domain, t, tow, week, "gps_time", p.arrival))


def _euler_record(source: str, note_fallback: bool):
    """The mapper of an attitude message (roll, pitch, yaw rad) from `source`; a message
    without its own time goes on its arrival, noted as a fallback where it should have one
    (ATTITUDE; AHRS2 carries none)."""

    def mapped(mapper, p: _Packet, dropped: Counter, out: list) -> None:
        f = p.f
        euler = (float(f["roll"]), float(f["pitch"]), float(f["yaw"]))
        if not all(map(math.isfinite, euler)):
            dropped["non_finite"] += 1
            return
        t, domain = p.time(mapper, note=note_fallback)
        out.append(AttitudeSample(t, euler, source, domain, p.arrival))

    return mapped


_attitude, _ahrs2 = _euler_record("ATTITUDE", True), _euler_record("AHRS2", False)


def _event(mapper, p: _Packet, text: str | None, out: list) -> None:
    if text is not None:
        t, domain = p.time(mapper, note=False)
        out.append(AutopilotEvent(t, text, domain, p.arrival))


def _ekf_status(mapper, p: _Packet, dropped: Counter, out: list) -> None:
    _event(mapper, p, mapper.ekf_status(p.domain, p.f["flags"]), out)


def _statustext(mapper, p: _Packet, dropped: Counter, out: list) -> None:
    _event(mapper, p, status_text(p.f["text"]), out)


def _pps(mapper, p: _Packet, dropped: Counter, out: list) -> None:
    f = p.f
    if f["time_usec"] == 0:
        dropped["pps_without_time"] += 1
    elif f["gps_tow_s"] >= WEEK_S:
        dropped["bad_gps_time"] += 1
    else:
        source = f["source"]
        domain = p.domain if source == 0 else f"{p.domain}:clock{source}"
        out.append(ClockBinding(domain, f["time_usec"] / 1e6, float(f["gps_tow_s"]),
                                f["gps_week"], "pps", p.arrival))


_KINDS = {**dict.fromkeys(IMU_MESSAGES, _imu),
          **dict.fromkeys((n for n in GPS_MESSAGES if n != "GPS_RAW_INT"), _gps),
          "ATTITUDE": _attitude, "PPS_EDGE": _pps, "AHRS2": _ahrs2,
          "EKF_STATUS_REPORT": _ekf_status, "STATUSTEXT": _statustext}
_DECODE = {MSGID[name]: (name, kind, *_fields(name)) for name, kind in _KINDS.items()}


def packet_records(mapper, batch, dropped: Counter) -> list | None:
    """The records MessageMapper.records gives for `batch` (live, no stamps), packet by
    packet; None when a packet needs the numpy path (a GPS_RAW_INT)."""
    found, buf = batch.found, batch.buf
    used = mapper.names
    todo = []
    for i, msgid in enumerate(found.msgid.tolist()):
        if msgid in used:
            if msgid not in _DECODE:
                return None
            todo.append((i, msgid))
    if not todo:
        return []
    start = found.start.tolist()
    arrival = batch.arrival_s.tolist()
    out: list = []
    for i, msgid in todo:
        s = start[i]
        name, kind, unpack, width, names = _DECODE[msgid]
        if buf[s] == MAGIC_V2:
            head, sysid, compid = 10, buf[s + 5], buf[s + 6]
        else:
            head, sysid, compid = 6, buf[s + 3], buf[s + 4]
        length = min(buf[s + 1], width)
        # MAVLink 2 drops a payload's trailing zero bytes: restored before unpacking
        payload = buf[s + head:s + head + length] + bytes(width - length)
        f = dict(zip(names, unpack(payload), strict=True))
        kind(mapper, _Packet(f, name, mapper.domain(sysid, compid), arrival[i]), dropped, out)
    return out
