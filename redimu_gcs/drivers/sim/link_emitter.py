"""The simulator on real links: a simulated flight sent in real time (or `speed` times
faster) over the transports the drivers read, for hardware-in-the-loop runs and tests.

Default plan, as a test bench with four IMUs would have it:
- IMU 1-2 as DroneCAN RawIMU from nodes 11 and 12, and a GNSS node 20 sending Fix2 (which
  binds the CAN clock to GPS time), on a python-can bus (`virtual` in one process);
- IMU 3 as compact frames with PPS edges on a pseudo-terminal whose path is printed;
- IMU 4, GPS_INPUT, PPS_EDGE and ATTITUDE as MAVLink over UDP to 127.0.0.1.
Each link stamps on a clock of its own: local = offset + (1 + drift) t.
"""

from __future__ import annotations

import heapq
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from redimu_gcs.drivers.can.dronecan_codec import (
    encode_fix2,
    encode_raw_imu,
    gnss_timestamp_us_from_gps,
)
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.drivers.serial.compact_frame_writer import CompactFrameWriter, open_pty
from redimu_gcs.drivers.sim.flight import SimulatedFlight

SERIAL_DROP_AFTER_S = 0.1
"""A serial frame that cannot go out within this time (nobody reads the pty) is dropped
and counted as "dropped:serial"; the other links keep their pace."""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing listens on now (for a link's receiver)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class LinkClock:
    """A sender clock: local_s = offset_s + (1 + drift) * t_sim."""

    offset_s: float = 0.0
    drift: float = 0.0

    def local_us(self, t: float) -> int:
        return int(round((self.offset_s + (1.0 + self.drift) * t) * 1e6))


@dataclass
class LinkPlan:
    """Which IMU goes on which link, and each link's clock. None: that link is not used."""

    can_channel: str | None = "redimu-sim"
    can_interface: str = "virtual"
    can_imus: tuple[int, ...] = (0, 1)
    can_node_of_imu: dict[int, int] = field(default_factory=lambda: {0: 11, 1: 12})
    gnss_node: int = 20
    can_clock: LinkClock = LinkClock(1234.5, 30e-6)
    serial: bool = True
    serial_imus: tuple[int, ...] = (2,)
    serial_clock: LinkClock = LinkClock(250.25, -40e-6)
    mavlink_target: str | None = "udpout:127.0.0.1:14550"
    mavlink_imus: tuple[int, ...] = (3,)
    mavlink_clock: LinkClock = LinkClock(987.125, 50e-6)
    mavlink_signing_key: bytes | None = field(default=None, repr=False)
    """32 bytes to sign the MAVLink packets with (MAVLink 2 signing); None: unsigned."""
    attitude_rate_hz: float = 25.0
    silences: tuple[tuple[str, float, float], ...] = ()
    """(link, start_s, duration_s): nothing is sent on "can", "serial" or "mavlink" then
    (a cable pulled, a radio out of range)."""

    def node_map(self) -> dict[int, int]:
        """{CAN node id: IMU index}, as a receiving CanSource wants it."""
        return {node: imu for imu, node in self.can_node_of_imu.items()}


class LinkEmitter:
    """Sends one flight over the links of a plan from a thread of its own.

    `start()` opens the links (the pty path is then in `serial_path`), `run()` or the
    thread sends everything, `close()` closes the links (idempotent). `sent` counts what
    went out per link and kind.
    """

    def __init__(self, flight: SimulatedFlight, plan: LinkPlan | None = None,
                 speed: float = 1.0):
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.flight = flight
        self.plan = plan or LinkPlan()
        self.speed = speed
        self.sent: Counter = Counter()
        self.error: Exception | None = None
        self.serial_path: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus = self._pty = self._writer = self._mav = None
        self._closed = False
        rec = flight.recording
        self._tow0 = float(rec.gps.tow_s[0] - rec.gps.time_s[0])
        self._week = int(rec.gps.week[0])

    # links --------------------------------------------------------------------------
    def open(self) -> LinkEmitter:
        p = self.plan
        if p.can_channel is not None and (p.can_imus or p.gnss_node is not None):
            import can  # lazy: python-can only when the plan has a CAN link

            self._bus = can.Bus(interface=p.can_interface, channel=p.can_channel,
                                ignore_config=True)
        if p.serial and p.serial_imus:

            self._pty = open_pty()
            self._writer = CompactFrameWriter(self._pty.master_fd,
                                              drop_after_s=SERIAL_DROP_AFTER_S)
            self.serial_path = self._pty.slave_path
        if p.mavlink_target is not None:

            self._mav = MavlinkSender(p.mavlink_target, system=1, component=1,
                                      signing_key=p.mavlink_signing_key)
        return self

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        if self._bus is not None:
            self._bus.shutdown()
        if self._mav is not None:
            self._mav.close()
        if self._pty is not None:
            self._pty.close()

    def __enter__(self) -> LinkEmitter:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> LinkEmitter:
        self._thread = threading.Thread(target=self.run, name="sim-emitter", daemon=True)
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> bool:
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    # events -------------------------------------------------------------------------
    def events(self):
        """(t_sim, order, kind, payload) for everything the plan sends, sorted by time."""
        rec = self.flight.recording
        p = self.plan
        out = []
        links = {i: "can" for i in p.can_imus if self._bus is not None}
        links.update({i: "serial" for i in p.serial_imus if self._writer is not None})
        links.update({i: "mavlink" for i in p.mavlink_imus if self._mav is not None})
        imu = rec.imu
        for n in range(len(imu)):
            link = links.get(int(imu.imu[n]))
            if link is not None:
                out.append((float(imu.time_s[n]), 1, f"imu:{link}", n))
        gps = rec.gps
        for n in range(len(gps)):
            out.append((float(gps.time_s[n]), 2, "gps", n))
        first_s = float(imu.time_s[0]) if len(imu) else 0.0
        last_s = float(imu.time_s[-1]) if len(imu) else 0.0
        # PPS edges at whole GPS seconds, from the last one before the first sample
        k0 = int(np.floor(self._tow0 + first_s)) - 1
        for k in range(k0, int(np.floor(self._tow0 + last_s)) + 1):
            out.append((k - self._tow0, 0, "pps", k))
        if self._mav is not None and rec.reference is not None:
            ref = rec.reference
            step = max(1, int(round(1.0 / (p.attitude_rate_hz * np.median(np.diff(ref.time_s))))))
            for n in range(0, len(ref), step):
                out.append((float(ref.time_s[n]), 3, "attitude", n))
        heapq.heapify(out)
        return [heapq.heappop(out) for _ in range(len(out))]

    def run(self) -> None:
        """Send every event, paced to wall time / speed; an error ends the run and is kept
        in `error` (the links are left for close())."""
        try:
            self._run()
        except Exception as exc:
            self.error = exc

    def _run(self) -> None:
        start = time.monotonic()
        t_first = None
        for t, _, kind, n in self.events():
            if self._stop.is_set():
                break
            if t_first is None:
                t_first = t
            due = start + (t - t_first) / self.speed
            delay = due - time.monotonic()
            if delay > 0.002:
                time.sleep(delay)
            self._send(kind, n, t)

    def _silent(self, link: str, t: float) -> bool:
        return any(name == link and start <= t < start + length
                   for name, start, length in self.plan.silences)

    def _send(self, kind: str, n: int, t: float) -> None:
        rec, p = self.flight.recording, self.plan
        if self.plan.silences:
            link = kind[4:] if kind.startswith("imu:") else {
                "attitude": "mavlink"}.get(kind)
            if link is not None and self._silent(link, t):
                self.sent[f"silenced:{link}"] += 1
                return
        if kind.startswith("imu:"):
            link = kind[4:]
            k = int(rec.imu.imu[n])
            accel, gyro = rec.imu.accel[n], rec.imu.gyro[n]
            if link == "can":
                self._send_can_imu(k, t, accel, gyro)
            elif link == "serial":
                if not self._writer.write_imu(k, p.serial_clock.local_us(t), accel, gyro):
                    self.sent["dropped:serial"] += 1
                    return
            else:
                self._send_mavlink_imu(k, t, accel, gyro)
            self.sent[kind] += 1
        elif kind == "gps":
            self._send_gps(n, t)
        elif kind == "pps":
            if self._writer is not None and not self._silent("serial", t):
                written = self._writer.write_pps(p.serial_clock.local_us(t), self._week, n)
                self.sent["pps:serial" if written else "dropped:serial"] += 1
            if self._mav is not None and not self._silent("mavlink", t):
                self._send_mavlink_pps(t, n)
                self._send_heartbeat()
        elif kind == "attitude":
            self._send_attitude(n, t)

    def _send_can_imu(self, k, t, accel, gyro) -> None:
        import can  # lazy: python-can only when the plan has a CAN link


        node = self.plan.can_node_of_imu[k]
        tid = self.sent[f"can_tid:{node}"] % 32
        self.sent[f"can_tid:{node}"] += 1
        period = 1.0 / self.flight.params.imus[k].rate_hz
        for arb, data in encode_raw_imu(node, tid, self.plan.can_clock.local_us(t),
                                        gyro, accel, integration_interval=period):
            self._bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))

    def _send_mavlink_imu(self, k, t, accel, gyro) -> None:

        msg = common.MAVLink_highres_imu_message(
            self.plan.mavlink_clock.local_us(t), *map(float, accel), *map(float, gyro),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0b111111, k)
        self._mav.send(msg)

    def _send_mavlink_pps(self, t, tow_s) -> None:

        self._mav.send(common.MAVLink_pps_edge_message(
            self.plan.mavlink_clock.local_us(t), self._week, tow_s, 0))
        self.sent["pps:mavlink"] += 1

    def _send_heartbeat(self) -> None:

        # a fixed-wing autopilot, once a second: ground stations wait for it
        self._mav.send(common.MAVLink_heartbeat_message(
            common.MAV_TYPE_FIXED_WING, common.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
            common.MAV_STATE_ACTIVE, 3))
        self.sent["heartbeat:mavlink"] += 1

    def _send_gps(self, n, t) -> None:
        gps = self.flight.recording.gps
        vel = gps.vel_ned[n]
        if self._mav is not None and not self._silent("mavlink", t):

            tow_ms = int(round(gps.tow_s[n] * 1e3))
            msg = common.MAVLink_gps_input_message(
                self.plan.mavlink_clock.local_us(t), 0, 0, tow_ms, int(gps.week[n]), 3,
                int(round(gps.lat_deg[n] * 1e7)), int(round(gps.lon_deg[n] * 1e7)), 0.0,
                1.0, 1.0, float(vel[0]), float(vel[1]), float(vel[2]),
                float(gps.speed_acc[n]), 1.0, 1.5, 10)
            self._mav.send(msg)
            self.sent["gps:mavlink"] += 1
        if self._bus is not None and self.plan.gnss_node is not None and not self._silent(
                "can", t):
            import can  # lazy: python-can only when the plan has a CAN link


            tid = self.sent["can_tid:gnss"] % 32
            self.sent["can_tid:gnss"] += 1
            gnss_us = gnss_timestamp_us_from_gps(int(gps.week[n]), float(gps.tow_s[n]))
            var = float(gps.speed_acc[n]) ** 2
            fields = dict(lat_deg=float(gps.lat_deg[n]), lon_deg=float(gps.lon_deg[n]),
                          covariance=(1.0, 1.0, 1.0, var, var, var))
            for arb, data in encode_fix2(self.plan.gnss_node, tid,
                                         self.plan.can_clock.local_us(t), gnss_us, vel,
                                         **fields):
                self._bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))
            self.sent["gps:can"] += 1

    def _send_attitude(self, n, t) -> None:

        ref = self.flight.recording.reference
        local_ms = int(self.plan.mavlink_clock.local_us(t) // 1000) % (1 << 32)
        self._mav.send(common.MAVLink_attitude_message(local_ms, *map(float, ref.euler_rad[n]),
                                                       0.0, 0.0, 0.0))
        self.sent["attitude:mavlink"] += 1
