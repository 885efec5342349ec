"""DataFlash (.bin) bytes for synthetic logs: a format definition and a message."""

import struct

_STRUCT = str.maketrans({"L": "i", "Z": "64s", "N": "16s", "n": "4s"})  # DataFlash -> struct


def _layout(fmt: str) -> str:
    """A DataFlash format string as a struct one ("L": int32 lat/lon, "Z": char[64], ...)."""
    return "<" + fmt.translate(_STRUCT)


def df_format(kind: int, name: str, fmt: str, cols: str) -> bytes:
    """The FMT message defining message type `kind`."""
    length = 3 + struct.calcsize(_layout(fmt))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", kind, length, name.encode(),
                                         fmt.encode(), cols.encode())


def df_message(kind: int, fmt: str, *values) -> bytes:
    return b"\xa3\x95" + bytes([kind]) + struct.pack(_layout(fmt), *values)
