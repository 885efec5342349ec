"""The raw .rrd schema: each live record type's entity and its columns (no rerun here).

Written by sinks/rrd_recorder.py, read by drivers/logs/rrd_reader.py. Every row carries two
indexes: RECORD_INDEX, a sequence numbering the records in the order they were given, and
ARRIVAL_TIME, arrival_s as a duration (for looking at the raw inputs in the viewer).
Field kinds: "f" float64, "i" int64, "s" string, a tuple of suffixes: a tuple of float64
(one column per suffix), with "?" appended to the tuple: the tuple or None (plus a
"<field>_present" bool column, the values NaN when absent).
"""

from __future__ import annotations

from redimu_gcs.records.stream import (
    AttitudeSample,
    AutopilotEvent,
    ClockBinding,
    Dropped,
    GpsVelocity,
    ImuSample,
    LinkNotice,
    LinkStatus,
)

RECORD_INDEX = "arrival"


SAVED_FROM = "/__properties/saved_from"
"""The recording property (columns kind, path) a file saved by `replay --save` or
`calibrate --save` carries: which of SAVED_KINDS it is, and the recording it came from."""
SAVED_KINDS = {"replay": "a view saved by `replay --save`",
               "calibrate": "a file of Allan curves saved by `calibrate --save`"}
SAVED_ROOTS = {"attitude": "replay", "allan": "calibrate"}
"""The kind of a saved file without SAVED_FROM (saved before it), by its first entity."""


ARRIVAL_TIME = "arrival_time"


# Field kinds: "f" float64, "i" int64, "s" string, a tuple of suffixes: a tuple of float64
# (one column per suffix), with "?" appended to the tuple: the tuple or None (plus a
# "<field>_present" bool column, the values NaN when absent).
_XYZ = ("x", "y", "z")


_NED = ("n", "e", "d")


_RPY = ("roll", "pitch", "yaw")


RAW_SCHEMA: dict[type, tuple[str, tuple[tuple[str, object], ...]]] = {
    ImuSample: ("/raw/imu", (("imu", "i"), ("local_s", "f"), ("accel", _XYZ), ("gyro", _XYZ),
                             ("domain", "s"), ("arrival_s", "f"))),
    GpsVelocity: ("/raw/gps", (("local_s", "f"), ("vel_ned", _NED), ("speed_acc", "f"),
                          ("tow_s", "f"), ("week", "i"), ("lat_deg", "f"), ("lon_deg", "f"),
                          ("domain", "s"), ("arrival_s", "f"), ("ecef_sigma", (*_XYZ, "?")))),
    ClockBinding: ("/raw/binding", (("domain", "s"), ("local_s", "f"), ("gps_s", "f"),
                                    ("week", "i"), ("kind", "s"), ("arrival_s", "f"))),
    AttitudeSample: ("/raw/attitude", (("local_s", "f"), ("euler", _RPY), ("name", "s"),
                                       ("domain", "s"), ("arrival_s", "f"))),
    AutopilotEvent: ("/raw/autopilot_event", (("local_s", "f"), ("text", "s"),
                                              ("domain", "s"), ("arrival_s", "f"))),
    LinkStatus: ("/raw/link", (("link", "s"), ("state", "s"), ("rate_hz", "f"),
                               ("last_age_s", "f"), ("arrival_s", "f"))),
    Dropped: ("/raw/dropped", (("link", "s"), ("reason", "s"), ("count", "i"),
                               ("arrival_s", "f"))),
    LinkNotice: ("/raw/link_notice", (("link", "s"), ("kind", "s"), ("text", "s"),
                                      ("arrival_s", "f"))),
}


def column_names(field: str, kind) -> list[str]:
    """The columns one field is stored in."""
    if isinstance(kind, tuple):
        optional = kind[-1] == "?"
        names = [f"{field}_{s}" for s in (kind[:-1] if optional else kind)]
        return names + ([f"{field}_present"] if optional else [])
    return [field]
