"""DroneCAN (UAVCAN v0) on classic CAN 2.0B: RawIMU and Fix2, decoded and encoded (pure).

Framing, per the UAVCAN v0 specification:
- 29-bit extended id of a message frame: priority (bits 28-24), data type id (23-8),
  service flag (bit 7, 0 for messages), source node id (6-0, 0 = anonymous).
- Last data byte (tail): start of transfer (0x80), end of transfer (0x40), toggle (0x20),
  transfer id (0x1F). A transfer of at most 7 payload bytes is one frame; a longer one
  spans frames of 8 bytes (the last may be shorter) whose toggle alternates from 0, and
  its payload is preceded by the transfer CRC (CRC-16/CCITT-FALSE, little-endian) seeded
  with the CRC of the data type signature's 8 little-endian bytes.
- Fields are packed into a bit stream, each byte filled from its most significant bit; a
  field wider than 8 bits is written in 8-bit chunks, least significant chunk first.
  Byte-aligned fields are therefore plain little-endian. The last dynamic array of a
  transfer carries no length prefix (tail array optimisation).

DSDL, from the `dronecan` 1.0.27 package's dsdl_specs:
- uavcan.equipment.ahrs.RawIMU (1003): uint56 timestamp µs, float32 integration_interval
  s, float16[3] rate_gyro_latest rad/s, float32[3] rate_gyro_integral rad, float16[3]
  accelerometer_latest m/s^2, float32[3] accelerometer_integral m/s, float16[<=36]
  covariance (tail array). Body frame: x forward, y right, z down.
- uavcan.equipment.gnss.Fix2 (1063): uint56 timestamp µs, uint56 gnss_timestamp µs, uint3
  gnss_time_standard, void13, uint8 num_leap_seconds, int37 longitude_deg_1e8, int37
  latitude_deg_1e8, int27 height_ellipsoid_mm, int27 height_msl_mm, float32[3]
  ned_velocity m/s, uint6 sats_used, uint2 status, uint4 mode, uint6 sub_mode,
  float16[<=36] covariance, float16 pdop, ECEFPositionVelocity[<=1] (tail array:
  float32[3] velocity_xyz m/s, int36[3] position_xyz_mm, void6, float16[<=36] covariance).

`DroneCanDecoder.push` never raises on bad input: it drops and counts by reason (see
DROP_REASONS).
"""

from __future__ import annotations

import math
import struct
from binascii import crc_hqx
from collections import Counter
from collections.abc import Callable, Collection
from dataclasses import dataclass

RAW_IMU_ID = 1003
FIX2_ID = 1063
RAW_IMU_SIGNATURE = 0x8280632C40E574B5
FIX2_SIGNATURE = 0xCA41E7000F37435F

TIME_STANDARD_NONE, TIME_STANDARD_TAI, TIME_STANDARD_UTC, TIME_STANDARD_GPS = 0, 1, 2, 3
STATUS_NO_FIX, STATUS_TIME_ONLY, STATUS_2D_FIX, STATUS_3D_FIX = 0, 1, 2, 3
GPS_UTC_LEAP_S = 18  # GPS - UTC since 2017-01-01
GPS_EPOCH_UNIX_S = 315964800  # 1980-01-06T00:00:00 UTC
WEEK_US = 604800 * 1_000_000
DEFAULT_PRIORITY = 16

DROP_REASONS = (
    "not_dronecan",  # standard id, remote or error frame, no data, more than 8 bytes
    "unknown_type",  # a service, or a message other than RawIMU / Fix2 (once per transfer)
    "unknown_node",  # anonymous or not among the expected nodes (once per transfer)
    "unexpected_tail",  # a continuation frame with no transfer in progress
    "bad_toggle",
    "short_frame",  # a frame that is not the last of its transfer but is not full
    "bad_crc",
    "too_short",  # payload shorter than the fixed part of the type
    "too_long",  # payload longer than the type's maximum
    "bad_length",  # a tail array that ends inside an element
    "incomplete",  # a transfer restarted, timed out or evicted before its last frame
    "non_finite",  # NaN or infinity in a value that would be used
)


def crc_seed(signature: int) -> int:
    """The transfer CRC's initial value for a data type signature."""
    return crc_hqx(signature.to_bytes(8, "little"), 0xFFFF)


def transfer_crc(signature: int, payload: bytes) -> int:
    """CRC-16/CCITT-FALSE of a multi-frame payload, seeded with the data type signature."""
    return crc_hqx(payload, crc_seed(signature))


# decoded transfers ---------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RawImu:
    """One uavcan.equipment.ahrs.RawIMU transfer.

    gyro (p, q, r) rad/s and accel (a_x, a_y, a_z) m/s^2, body FRD: the integrals divided
    by integration_interval_s (the float32 mean over the interval) when `integrated`,
    else the float16 latest samples. timestamp_us: acquisition time on the bus time base.
    """

    node_id: int
    transfer_id: int
    timestamp_us: int
    gyro: tuple[float, float, float]
    accel: tuple[float, float, float]
    integrated: bool
    integration_interval_s: float
    gyro_latest: tuple[float, float, float]
    gyro_integral: tuple[float, float, float]
    accel_latest: tuple[float, float, float]
    accel_integral: tuple[float, float, float]
    covariance: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class EcefPositionVelocity:
    """Fix2's optional ECEF solution: velocity_xyz m/s, position_xyz_mm mm."""

    velocity_xyz: tuple[float, float, float]
    position_xyz_mm: tuple[int, int, int]
    covariance: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Fix2:
    """One uavcan.equipment.gnss.Fix2 transfer.

    timestamp_us: on the bus time base (0 = unknown); gnss_timestamp_us: µs since
    1970-01-01 on the scale named by gnss_time_standard (see `fix2_gps_time_us`);
    vel_ned m/s; covariance: 6x6 position (m^2) and velocity ((m/s)^2), as 0 (unknown),
    1 (scalar), 6 (diagonal) or 36 (full) entries.
    """

    node_id: int
    transfer_id: int
    timestamp_us: int
    gnss_timestamp_us: int
    gnss_time_standard: int
    num_leap_seconds: int
    longitude_deg_1e8: int
    latitude_deg_1e8: int
    height_ellipsoid_mm: int
    height_msl_mm: int
    vel_ned: tuple[float, float, float]
    sats_used: int
    status: int
    mode: int
    sub_mode: int
    covariance: tuple[float, ...]
    pdop: float
    ecef: EcefPositionVelocity | None

    @property
    def lat_deg(self) -> float:
        return self.latitude_deg_1e8 * 1e-8

    @property
    def lon_deg(self) -> float:
        return self.longitude_deg_1e8 * 1e-8


def fix2_gps_time_us(fix: Fix2, gps_utc_leap_s: int = GPS_UTC_LEAP_S) -> int | None:
    """GPS time of a Fix2 in µs since the GPS epoch, or None when unknown.

    A GPS or UTC gnss_timestamp counts µs since 1970-01-01 as Unix time does; UTC lacks
    the GPS-UTC leap seconds, TAI has 19 s more than GPS. num_leap_seconds is not used:
    senders disagree on what it means (the DSDL says TAI-UTC-10, some send GPS-UTC).
    """
    if fix.gnss_timestamp_us == 0:
        return None
    shift_s = {TIME_STANDARD_GPS: 0, TIME_STANDARD_UTC: gps_utc_leap_s,
               TIME_STANDARD_TAI: -19}.get(fix.gnss_time_standard)
    if shift_s is None:
        return None
    gps_us = fix.gnss_timestamp_us + (shift_s - GPS_EPOCH_UNIX_S) * 1_000_000
    return gps_us if gps_us >= 0 else None


def gnss_timestamp_us_from_gps(week: int, tow_s: float) -> int:
    """Fix2.gnss_timestamp (standard GPS) for GPS week and time of week in s."""
    return (GPS_EPOCH_UNIX_S + week * 604800) * 1_000_000 + round(tow_s * 1e6)


# bit stream ----------------------------------------------------------------------------
def _read_bits(stream: int, n_bits: int, offset: int, width: int) -> int:
    """Unsigned field of `width` bits at bit `offset` of a stream held as a big integer."""
    value = shift = 0
    while width > 0:
        chunk = min(8, width)
        value |= ((stream >> (n_bits - offset - chunk)) & ((1 << chunk) - 1)) << shift
        offset += chunk
        width -= chunk
        shift += 8
    return value


def _signed(value: int, width: int) -> int:
    return value - (1 << width) if value >> (width - 1) else value


class _BitWriter:
    def __init__(self) -> None:
        self._stream = 0
        self._n_bits = 0

    def uint(self, value: int, width: int) -> None:
        value = min(max(int(value), 0), (1 << width) - 1)  # DSDL's saturated cast
        while width > 0:
            chunk = min(8, width)
            self._stream = (self._stream << chunk) | (value & ((1 << chunk) - 1))
            self._n_bits += chunk
            value >>= 8
            width -= chunk

    def int(self, value: int, width: int) -> None:
        limit = 1 << (width - 1)
        self.uint(min(max(int(value), -limit), limit - 1) & ((1 << width) - 1), width)

    def raw(self, data: bytes) -> None:
        for byte in data:
            self.uint(byte, 8)

    def to_bytes(self) -> bytes:
        pad = -self._n_bits % 8
        return (self._stream << pad).to_bytes((self._n_bits + pad) // 8, "big")


F16_MAX = 65504.0


def _f16(value: float) -> bytes:
    """float16 with DSDL's default saturated cast (NaN and infinities pass through)."""
    if math.isfinite(value):
        value = min(max(value, -F16_MAX), F16_MAX)
    return struct.pack("<e", value)


F32_MAX = 3.4028234663852886e38


def _f32_array(values) -> bytes:
    """float32s with DSDL's saturated cast."""
    return struct.pack(f"<{len(values)}f", *(min(max(float(v), -F32_MAX), F32_MAX)
                                             if math.isfinite(v) else float(v) for v in values))


def _f16_array(values) -> bytes:
    return b"".join(_f16(float(v)) for v in values)


def _unpack_f16(data: bytes) -> tuple[float, ...]:
    return struct.unpack(f"<{len(data) // 2}e", data)


# payloads ------------------------------------------------------------------------------
_RAW_IMU_FIXED = struct.Struct("<f3e3f3e3f")
RAW_IMU_MIN_BYTES = 7 + _RAW_IMU_FIXED.size  # 47
RAW_IMU_MAX_BYTES = RAW_IMU_MIN_BYTES + 2 * 36
_FIX2_FIXED_BYTES = 48  # through covariance's 6-bit length prefix
FIX2_MAX_BYTES = _FIX2_FIXED_BYTES + 2 * 36 + 2 + 27 + 2 * 36
_ECEF_FIXED_BYTES = 27  # velocity, position, void6, covariance length prefix


def decode_raw_imu(payload: bytes, node_id: int, transfer_id: int = 0) -> RawImu | str:
    """A RawIMU payload (no CRC) as a RawImu, or the reason it cannot be used."""
    size = len(payload)
    if size < RAW_IMU_MIN_BYTES:
        return "too_short"
    if size > RAW_IMU_MAX_BYTES:
        return "too_long"
    if (size - RAW_IMU_MIN_BYTES) % 2:
        return "bad_length"
    v = _RAW_IMU_FIXED.unpack_from(payload, 7)
    interval = v[0]
    gyro_latest, gyro_integral = v[1:4], v[4:7]
    accel_latest, accel_integral = v[7:10], v[10:13]
    if not math.isfinite(interval):
        return "non_finite"
    integrated = interval > 0.0
    if integrated:
        gyro = (gyro_integral[0] / interval, gyro_integral[1] / interval,
                gyro_integral[2] / interval)
        accel = (accel_integral[0] / interval, accel_integral[1] / interval,
                 accel_integral[2] / interval)
    else:
        gyro, accel = gyro_latest, accel_latest
    if not all(map(math.isfinite, gyro + accel)):
        return "non_finite"
    return RawImu(node_id, transfer_id, int.from_bytes(payload[:7], "little"), gyro, accel,
                  integrated, interval, gyro_latest, gyro_integral, accel_latest,
                  accel_integral, _unpack_f16(payload[RAW_IMU_MIN_BYTES:]))


def encode_raw_imu_payload(timestamp_us: int, gyro, accel, integration_interval: float = 0.002,
                           use_integrals: bool = True, covariance=()) -> bytes:
    """RawIMU payload: gyro rad/s and accel m/s^2 body FRD, integration_interval s.

    With use_integrals the integrals are value * interval (so the decoder's mean is the
    value to float32 precision); without, the interval is sent as 0 and the integrals as 0.
    """
    if use_integrals and integration_interval > 0:
        interval = float(integration_interval)
        gyro_integral = [float(g) * interval for g in gyro]
        accel_integral = [float(a) * interval for a in accel]
    else:
        interval, gyro_integral, accel_integral = 0.0, [0.0] * 3, [0.0] * 3
    return ((int(timestamp_us) & (2**56 - 1)).to_bytes(7, "little")
            + _f32_array([interval]) + _f16_array(gyro) + _f32_array(gyro_integral)
            + _f16_array(accel) + _f32_array(accel_integral)
            + _f16_array(list(covariance)[:36]))


def _decode_ecef(data: bytes) -> EcefPositionVelocity | str:
    if len(data) < _ECEF_FIXED_BYTES:
        return "bad_length"
    velocity = struct.unpack_from("<3f", data, 0)
    rest = data[12:_ECEF_FIXED_BYTES]
    stream = int.from_bytes(rest, "big")
    n_bits = 8 * len(rest)
    position = tuple(_signed(_read_bits(stream, n_bits, 36 * i, 36), 36) for i in range(3))
    n_cov = _read_bits(stream, n_bits, 114, 6)
    if n_cov > 36:
        return "too_long"
    if len(data) != _ECEF_FIXED_BYTES + 2 * n_cov:
        return "bad_length"
    return EcefPositionVelocity(velocity, position, _unpack_f16(data[_ECEF_FIXED_BYTES:]))


def decode_fix2(payload: bytes, node_id: int, transfer_id: int = 0) -> Fix2 | str:
    """A Fix2 payload (no CRC) as a Fix2, or the reason it cannot be used."""
    if len(payload) > FIX2_MAX_BYTES:
        return "too_long"
    if len(payload) < _FIX2_FIXED_BYTES + 2:
        return "too_short"
    head = payload[:_FIX2_FIXED_BYTES]
    stream = int.from_bytes(head, "big")
    n_bits = 8 * _FIX2_FIXED_BYTES

    def bits(offset: int, width: int) -> int:
        return _read_bits(stream, n_bits, offset, width)

    n_cov = bits(378, 6)
    if n_cov > 36:
        return "too_long"
    pdop_at = _FIX2_FIXED_BYTES + 2 * n_cov
    if len(payload) < pdop_at + 2:
        return "too_short"
    ecef = None
    if len(payload) > pdop_at + 2:
        ecef = _decode_ecef(payload[pdop_at + 2:])
        if isinstance(ecef, str):
            return ecef
    vel_ned = struct.unpack_from("<3f", payload, 33)
    if not all(map(math.isfinite, vel_ned)):
        return "non_finite"
    return Fix2(
        node_id=node_id, transfer_id=transfer_id,
        timestamp_us=int.from_bytes(payload[0:7], "little"),
        gnss_timestamp_us=int.from_bytes(payload[7:14], "little"),
        gnss_time_standard=bits(112, 3), num_leap_seconds=payload[16],
        longitude_deg_1e8=_signed(bits(136, 37), 37),
        latitude_deg_1e8=_signed(bits(173, 37), 37),
        height_ellipsoid_mm=_signed(bits(210, 27), 27),
        height_msl_mm=_signed(bits(237, 27), 27),
        vel_ned=vel_ned, sats_used=bits(360, 6), status=bits(366, 2), mode=bits(368, 4),
        sub_mode=bits(372, 6),
        covariance=_unpack_f16(payload[_FIX2_FIXED_BYTES:pdop_at]),
        pdop=struct.unpack_from("<e", payload, pdop_at)[0], ecef=ecef)


def encode_fix2_payload(timestamp_us: int, gnss_timestamp_us: int, vel_ned, *,
                        gnss_time_standard: int = TIME_STANDARD_GPS, num_leap_seconds: int = 0,
                        lat_deg: float = 0.0, lon_deg: float = 0.0,
                        height_ellipsoid_m: float = 0.0, height_msl_m: float = 0.0,
                        sats_used: int = 10, status: int = STATUS_3D_FIX, mode: int = 0,
                        sub_mode: int = 0, covariance=(), pdop: float = 1.0,
                        ecef: EcefPositionVelocity | None = None) -> bytes:
    """Fix2 payload: vel_ned m/s, lat/lon deg, heights m (see Fix2 for the rest)."""
    w = _BitWriter()
    w.uint(int(timestamp_us) & (2**56 - 1), 56)  # truncated uint56
    w.uint(int(gnss_timestamp_us) & (2**56 - 1), 56)
    w.uint(gnss_time_standard, 3)
    w.uint(0, 13)
    w.uint(num_leap_seconds, 8)
    w.int(round(lon_deg * 1e8), 37)
    w.int(round(lat_deg * 1e8), 37)
    w.int(round(height_ellipsoid_m * 1000), 27)
    w.int(round(height_msl_m * 1000), 27)
    w.raw(_f32_array(list(vel_ned)))
    w.uint(sats_used, 6)
    w.uint(status, 2)
    w.uint(mode, 4)
    w.uint(sub_mode, 6)
    covariance = list(covariance)[:36]
    w.uint(len(covariance), 6)
    w.raw(_f16_array(covariance) + _f16(pdop))
    if ecef is not None:
        w.raw(_f32_array(list(ecef.velocity_xyz)))
        for p in ecef.position_xyz_mm:
            w.int(p, 36)
        w.uint(0, 6)
        ecef_covariance = list(ecef.covariance)[:36]
        w.uint(len(ecef_covariance), 6)
        w.raw(_f16_array(ecef_covariance))
    return w.to_bytes()


# framing -------------------------------------------------------------------------------
def message_can_id(data_type_id: int, node_id: int, priority: int = DEFAULT_PRIORITY) -> int:
    """29-bit id of a message frame from a (non-anonymous) node."""
    return ((priority & 0x1F) << 24) | ((data_type_id & 0xFFFF) << 8) | (node_id & 0x7F)


def frames_of_transfer(can_id: int, signature: int, transfer_id: int,
                       payload: bytes) -> list[tuple[int, bytes]]:
    """Classic CAN frames (arbitration id, data) carrying one message transfer."""
    tid = transfer_id & 0x1F
    if len(payload) <= 7:
        return [(can_id, bytes(payload) + bytes([0xC0 | tid]))]
    crc = transfer_crc(signature, payload)
    stream = crc.to_bytes(2, "little") + bytes(payload)
    frames = []
    for i, start in enumerate(range(0, len(stream), 7)):
        tail = ((0x80 if start == 0 else 0) | (0x40 if start + 7 >= len(stream) else 0)
                | (0x20 if i % 2 else 0) | tid)
        frames.append((can_id, stream[start:start + 7] + bytes([tail])))
    return frames


def encode_raw_imu(node_id: int, transfer_id: int, timestamp_us: int, gyro, accel,
                   integration_interval: float = 0.002, use_integrals: bool = True,
                   covariance=(), priority: int = DEFAULT_PRIORITY) -> list[tuple[int, bytes]]:
    """Frames of one RawIMU transfer (gyro rad/s, accel m/s^2, body FRD; interval s)."""
    payload = encode_raw_imu_payload(timestamp_us, gyro, accel, integration_interval,
                                     use_integrals, covariance)
    return frames_of_transfer(message_can_id(RAW_IMU_ID, node_id, priority),
                              RAW_IMU_SIGNATURE, transfer_id, payload)


def encode_fix2(node_id: int, transfer_id: int, timestamp_us: int, gnss_timestamp_us: int,
                vel_ned, priority: int = DEFAULT_PRIORITY, **fields) -> list[tuple[int, bytes]]:
    """Frames of one Fix2 transfer; `fields` as for encode_fix2_payload."""
    payload = encode_fix2_payload(timestamp_us, gnss_timestamp_us, vel_ned, **fields)
    return frames_of_transfer(message_can_id(FIX2_ID, node_id, priority), FIX2_SIGNATURE,
                              transfer_id, payload)


# reassembly ----------------------------------------------------------------------------
@dataclass(frozen=True)
class _TypeSpec:
    seed: int
    max_payload: int
    decode: Callable[[bytes, int, int], RawImu | Fix2 | str]


_TYPES = {
    RAW_IMU_ID: _TypeSpec(crc_seed(RAW_IMU_SIGNATURE), RAW_IMU_MAX_BYTES, decode_raw_imu),
    FIX2_ID: _TypeSpec(crc_seed(FIX2_SIGNATURE), FIX2_MAX_BYTES, decode_fix2),
}


class _Partial:
    __slots__ = ("buffer", "next_toggle", "started_s")

    def __init__(self, first: bytes, started_s: float):
        self.buffer = bytearray(first)
        self.next_toggle = 0x20
        self.started_s = started_s


class DroneCanDecoder:
    """Turns CAN frames into RawImu and Fix2 transfers, counting every frame it drops.

    imu_nodes / gnss_nodes: node ids whose RawIMU / Fix2 are wanted (None: any).
    Transfers are reassembled per (source node, data type, transfer id); a partial
    transfer older than transfer_timeout_s (on the caller's clock) is dropped, and at most
    max_partial are kept (the oldest is evicted), so memory stays bounded.
    counts: a Counter of "transfers" and of drops by DROP_REASONS (may be shared).
    """

    def __init__(self, imu_nodes: Collection[int] | None = None,
                 gnss_nodes: Collection[int] | None = None, transfer_timeout_s: float = 1.0,
                 max_partial: int = 64, counts: Counter | None = None):
        self._wanted = {RAW_IMU_ID: None if imu_nodes is None else frozenset(imu_nodes),
                        FIX2_ID: None if gnss_nodes is None else frozenset(gnss_nodes)}
        self.transfer_timeout_s = transfer_timeout_s
        self.max_partial = max_partial
        self.counts = Counter() if counts is None else counts
        self._partial: dict[tuple[int, int, int], _Partial] = {}
        self._last_sweep_s = -math.inf

    def push(self, can_id: int, data: bytes, now_s: float,
             extended: bool = True) -> RawImu | Fix2 | None:
        """Feed one frame received at now_s (s); returns a transfer when one completes."""
        size = len(data)
        if not extended or size == 0 or size > 8:
            self.counts["not_dronecan"] += 1
            return None
        tail = data[-1]
        start = tail & 0x80
        node = can_id & 0x7F
        type_id = (can_id >> 8) & 0xFFFF
        spec = None if can_id & 0x80 else _TYPES.get(type_id)
        if spec is None or node == 0:
            if start:
                self.counts["unknown_type" if spec is None else "unknown_node"] += 1
            return None
        wanted = self._wanted[type_id]
        if wanted is not None and node not in wanted:
            if start:
                self.counts["unknown_node"] += 1
            return None
        transfer_id = tail & 0x1F
        if start and tail & 0x40:
            if tail & 0x20:
                self.counts["bad_toggle"] += 1
                return None
            return self._finish(spec, bytes(data[:-1]), node, transfer_id)
        key = (node, type_id, transfer_id)
        if start:
            return self._begin(key, data, tail, now_s)
        partial = self._partial.get(key)
        if partial is None:
            self.counts["unexpected_tail"] += 1
            return None
        if now_s - partial.started_s > self.transfer_timeout_s:
            del self._partial[key]
            self.counts["incomplete"] += 1
            return None
        if tail & 0x20 != partial.next_toggle:
            del self._partial[key]
            self.counts["bad_toggle"] += 1
            return None
        end = tail & 0x40
        if not end and size != 8:
            del self._partial[key]
            self.counts["short_frame"] += 1
            return None
        partial.buffer += data[:-1]
        if len(partial.buffer) > spec.max_payload + 2:
            del self._partial[key]
            self.counts["too_long"] += 1
            return None
        if not end:
            partial.next_toggle ^= 0x20
            return None
        del self._partial[key]
        buffer = bytes(partial.buffer)
        payload = buffer[2:]
        if crc_hqx(payload, spec.seed) != buffer[0] | (buffer[1] << 8):
            self.counts["bad_crc"] += 1
            return None
        return self._finish(spec, payload, node, transfer_id)

    def expire(self, now_s: float) -> None:
        """Drop partial transfers older than the timeout (call when the bus is idle)."""
        self._last_sweep_s = now_s
        stale = [k for k, p in self._partial.items()
                 if now_s - p.started_s > self.transfer_timeout_s]
        for key in stale:
            del self._partial[key]
            self.counts["incomplete"] += 1

    @property
    def partial_count(self) -> int:
        return len(self._partial)

    def _begin(self, key, data: bytes, tail: int, now_s: float) -> None:
        if now_s - self._last_sweep_s > self.transfer_timeout_s:
            self.expire(now_s)
        if self._partial.pop(key, None) is not None:
            self.counts["incomplete"] += 1
        if tail & 0x20:
            self.counts["bad_toggle"] += 1
            return None
        if len(data) != 8:
            self.counts["short_frame"] += 1
            return None
        if len(self._partial) >= self.max_partial:
            del self._partial[next(iter(self._partial))]
            self.counts["incomplete"] += 1
        self._partial[key] = _Partial(data[:-1], now_s)
        return None

    def _finish(self, spec: _TypeSpec, payload: bytes, node: int, transfer_id: int):
        result = spec.decode(payload, node, transfer_id)
        if isinstance(result, str):
            self.counts[result] += 1
            return None
        self.counts["transfers"] += 1
        return result
