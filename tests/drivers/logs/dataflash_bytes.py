"""DataFlash (.bin) bytes for synthetic logs. `formats`: {name: (type id, format, columns)},
as ArduPilot's FMT messages define them."""

import struct

_STRUCT = str.maketrans({"L": "i", "Z": "64s", "N": "16s", "n": "4s"})  # DataFlash -> struct


def _layout(fmt: str) -> str:
    """A DataFlash format string as a struct one ("L": int32 lat/lon, "Z": char[64], ...)."""
    return "<" + fmt.translate(_STRUCT)


def df_formats(formats: dict) -> bytes:
    """The FMT messages that open a log, one per entry of `formats`."""
    return b"".join(
        b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", kind, 3 + struct.calcsize(_layout(fmt)),
                                      name.encode(), fmt.encode(), cols.encode())
        for name, (kind, fmt, cols) in formats.items())


def df_message(formats: dict, name: str, *values) -> bytes:
    kind, fmt, _ = formats[name]
    return b"\xa3\x95" + bytes([kind]) + struct.pack(_layout(fmt), *values)
