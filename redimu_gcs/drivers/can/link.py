"""CAN link: DroneCAN RawIMU and Fix2 from any python-can interface, as live records.

Connection string (after "can:"): INTERFACE:CHANNEL[@BITRATE][,key=value...], passed to
`can.Bus(interface=INTERFACE, channel=CHANNEL, bitrate=BITRATE, **{key: value})` with
python-can's configuration files and environment ignored. Examples: "virtual:sim",
"socketcan:can0", "slcan:/dev/ttyACM0@1000000", "pcan:PCAN_USBBUS1@500000,fd=false".
Values are read as int, float, true/false, else kept as strings.

Options (all optional):
    node_map: {node id: IMU index from 0}; RawIMU from any other node is dropped as
        "unknown_node".
    gnss_node: the node id whose Fix2 is used (default: any node).
    domain: the clock domain of the bus time base (default f"can:{CHANNEL}").
    domain_per_node: true when nodes keep their own clocks: the domain is then
        f"{domain}:node{N}", and a Fix2 binds only its own node's domain.
    timeout: s of silence after which the link is reported "lost" (default 1.0).
    gps_utc_leap_s: GPS - UTC in s for a Fix2 stamped in UTC (default 18).

Records: an ImuSample per RawIMU from a mapped node (local_s = timestamp, s); per Fix2 a
ClockBinding kind "fix2" (local_s = timestamp, gps_s = GPS time of week of
gnss_timestamp) when its GNSS time is known, and a GpsVelocity when it has a 2D or 3D fix
(vel_ned[2] NaN for 2D; speed_acc from the velocity variances of its covariance);
Dropped records carry how many were dropped by reason since the previous batch; a
LinkStatus on every change (lost until the first frame, up, lost, back; see link_health)
and once a second, rate_hz counting CAN frames.
"""

from __future__ import annotations

import math
import time

import can

from redimu_gcs.drivers.can import dronecan_codec as codec
from redimu_gcs.drivers.link_health import LinkHealth
from redimu_gcs.drivers.source import Emit, Source, monotonic_s
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import ClockBinding, Dropped, GpsVelocity, ImuSample

RECV_TIMEOUT_S = 0.05
MAX_BURST = 2000  # frames per batch, so a flooded bus still emits regularly
STATUS_PERIOD_S = 1.0
OPTIONS = ("node_map", "gnss_node", "domain", "domain_per_node", "timeout", "gps_utc_leap_s")
LINK_DROP_REASONS = ("no_timestamp", "no_fix", "error_frame")


def parse_can_spec(spec: str) -> tuple[str, str, dict]:
    """(interface, channel, keyword arguments for can.Bus) of "INTERFACE:CHANNEL[@BITRATE]..."."""
    interface, sep, rest = spec.partition(":")
    head, *pairs = rest.split(",")
    channel, at, bitrate = head.rpartition("@")
    if not at or not bitrate.isdigit():
        channel = head
    if not sep or not interface or not channel:
        raise InputError(f"link 'can:{spec}': expected can:INTERFACE:CHANNEL[@BITRATE]"
                         "[,key=value...]")
    kwargs: dict = {"bitrate": int(bitrate)} if at and bitrate.isdigit() else {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key.strip():
            raise InputError(f"link 'can:{spec}': option '{pair}' is not key=value")
        kwargs[key.strip()] = _option_value(value.strip())
    return interface, channel, kwargs


def _option_value(text: str):
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _node_id(value, what: str, spec: str) -> int:
    try:
        node = int(value)
    except (TypeError, ValueError):
        node = -1
    if not 1 <= node <= 127:
        raise InputError(f"link 'can:{spec}': {what} {value!r} is not a node id 1..127")
    return node


def velocity_variances(covariance: tuple[float, ...]) -> tuple[float, float, float] | None:
    """(m/s)^2 of the 3 velocity axes from a DroneCAN 6x6 position-velocity covariance given
    as 1 (scalar), 6 (diagonal) or 36 (full) entries; None when absent or not valid."""
    n = len(covariance)
    if n == 1:
        variances = (covariance[0],) * 3
    elif n == 6:
        variances = tuple(covariance[3:6])
    elif n == 36:
        variances = (covariance[21], covariance[28], covariance[35])
    else:
        return None
    return variances if all(math.isfinite(v) and v >= 0 for v in variances) else None


def speed_accuracy(covariance: tuple[float, ...]) -> float:
    """1-sigma speed accuracy m/s: the root of the mean velocity variance (NaN if none)."""
    variances = velocity_variances(covariance)
    return math.nan if variances is None else math.sqrt(sum(variances) / 3)


def ecef_velocity_sigma(fix: codec.Fix2) -> tuple[float, float, float] | None:
    """1-sigma of ECEF V_x, V_y, V_z in m/s from Fix2's ECEF covariance, if it has one."""
    variances = velocity_variances(fix.ecef.covariance) if fix.ecef is not None else None
    return None if variances is None else tuple(math.sqrt(v) for v in variances)


class CanSource(Source):
    """DroneCAN over python-can, one reader thread (see the module docstring)."""

    kind = "can"

    def __init__(self, spec: str, emit: Emit, options: dict | None = None):
        super().__init__(spec, emit, options)
        self.link = f"can:{spec}"
        self.interface, self.channel, self.bus_kwargs = parse_can_spec(spec)
        unknown = sorted(set(self.options) - set(OPTIONS))
        if unknown:
            raise InputError(f"link '{self.link}': unknown option(s) {', '.join(unknown)}; "
                             f"expected {', '.join(OPTIONS)}")
        node_map = self.options.get("node_map") or {}
        if not isinstance(node_map, dict):
            raise InputError(f"link '{self.link}': node_map must map node ids to IMU indices")
        self.node_map = {_node_id(k, "node_map key", spec): self._number(v, int, "IMU index")
                         for k, v in node_map.items()}
        gnss = self.options.get("gnss_node")
        self.gnss_node = None if gnss is None else _node_id(gnss, "gnss_node", spec)
        self.domain = str(self.options.get("domain") or f"can:{self.channel}")
        self.domain_per_node = bool(self.options.get("domain_per_node", False))
        self.timeout_s = self._number(self.options.get("timeout", 1.0), float, "timeout")
        if self.timeout_s <= 0:
            raise InputError(f"link '{self.link}': timeout must be > 0 s")
        self.gps_utc_leap_s = self._number(self.options.get("gps_utc_leap_s",
                                                            codec.GPS_UTC_LEAP_S), int,
                                           "gps_utc_leap_s")
        self.decoder = codec.DroneCanDecoder(
            imu_nodes=self.node_map.keys(),
            gnss_nodes=None if self.gnss_node is None else (self.gnss_node,),
            counts=self.counts)
        self._bus = None
        self._reported = {r: 0 for r in codec.DROP_REASONS + LINK_DROP_REASONS}
        self._health: LinkHealth | None = None

    def _number(self, value, kind, what: str):
        try:
            number = kind(value)
        except (TypeError, ValueError):
            number = -1
        if number < 0 or isinstance(value, bool):
            raise InputError(f"link '{self.link}': {what} {value!r} is not a number >= 0")
        return number

    # Source --------------------------------------------------------------------------
    def _open(self) -> None:
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel,
                                ignore_config=True, **self.bus_kwargs)
        except Exception as exc:  # python-can raises many kinds, all mean "no bus"
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise InputError(f"link '{self.link}': cannot open CAN interface "
                             f"'{self.interface}' channel '{self.channel}': {reason}") from None
        self._health = LinkHealth(self.link, monotonic_s(), self.timeout_s, STATUS_PERIOD_S)

    def _read_once(self) -> bool:
        bus = self._bus
        records: list = []
        frames = 0
        bus_error = False
        try:
            message = bus.recv(timeout=RECV_TIMEOUT_S)
            while message is not None:
                frames += 1
                self._on_frame(message, monotonic_s(), records)
                if frames >= MAX_BURST:
                    break
                message = bus.recv(timeout=0)
        except can.CanError:  # e.g. an adapter unplugged: keep reading, report "lost"
            self.counts["bus_error"] += 1
            bus_error = True
            time.sleep(RECV_TIMEOUT_S)
        now = monotonic_s()
        if not frames:
            self.decoder.expire(now)
        self.counts["frames"] += frames
        records += self._health.traffic(frames, now)
        if bus_error:
            records += self._health.disconnected(now)
        records += self._health.poll(now)
        self._report_drops(now, records)
        if records:
            self.emit(records)
        return True

    def _close_link(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    # frames to records ---------------------------------------------------------------
    def _on_frame(self, message, arrival_s: float, records: list) -> None:
        if message.is_error_frame:
            self.counts["error_frame"] += 1
            return
        extended = message.is_extended_id and not message.is_remote_frame
        transfer = self.decoder.push(message.arbitration_id, message.data, arrival_s, extended)
        if transfer is None:
            return
        if transfer.timestamp_us == 0:  # the DSDL's "unknown" time stamp
            self.counts["no_timestamp"] += 1
            return
        domain = (f"{self.domain}:node{transfer.node_id}" if self.domain_per_node
                  else self.domain)
        local_s = transfer.timestamp_us * 1e-6
        if isinstance(transfer, codec.RawImu):
            self.counts["raw_imu"] += 1
            records.append(ImuSample(self.node_map[transfer.node_id], local_s, transfer.accel,
                                     transfer.gyro, domain, arrival_s))
        else:
            self.counts["fix2"] += 1
            self._on_fix2(transfer, local_s, domain, arrival_s, records)

    def _on_fix2(self, fix: codec.Fix2, local_s: float, domain: str, arrival_s: float,
                 records: list) -> None:
        gps_us = codec.fix2_gps_time_us(fix, self.gps_utc_leap_s)
        week, tow_s = -1, math.nan
        if gps_us is not None:
            week, tow_us = divmod(gps_us, codec.WEEK_US)
            tow_s = tow_us * 1e-6
            records.append(ClockBinding(domain, local_s, tow_s, week, "fix2", arrival_s))
        if fix.status < codec.STATUS_2D_FIX:
            self.counts["no_fix"] += 1
            return
        vn, ve, vd = fix.vel_ned
        if fix.status == codec.STATUS_2D_FIX:
            vd = math.nan
        records.append(GpsVelocity(local_s, (vn, ve, vd), speed_accuracy(fix.covariance), tow_s,
                              week, fix.lat_deg, fix.lon_deg, domain, arrival_s,
                              ecef_velocity_sigma(fix)))

    # drops ------------------------------------------------------------------------
    def _report_drops(self, now: float, records: list) -> None:
        for reason, reported in self._reported.items():
            count = self.counts[reason]
            if count != reported:
                records.append(Dropped(self.link, reason, count - reported, now))
                self._reported[reason] = count

