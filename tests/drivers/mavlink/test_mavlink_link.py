"""The live MAVLink link over real sockets on 127.0.0.1 (and a pseudo-terminal), no mocks."""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np
import pytest

from redimu_gcs.drivers.link_health import LinkHealth
from redimu_gcs.drivers.logs.tlog import read_tlog, scan_tlog
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.link import MavlinkSource
from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.drivers.source import open_source
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import (
    AttitudeSample,
    ClockBinding,
    Dropped,
    GpsVelocity,
    ImuSample,
    LinkStatus,
)

F32 = np.float32


class Collector:
    """The emit callback: keeps every record and lets a test wait for some."""

    def __init__(self):
        self.records = []
        self._cond = threading.Condition()

    def __call__(self, records):
        with self._cond:
            self.records.extend(records)
            self._cond.notify_all()

    def of(self, kind):
        with self._cond:
            return [r for r in self.records if isinstance(r, kind)]

    def wait(self, predicate, timeout=5.0):
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def states(self):
        return [r.state for r in self.of(LinkStatus)]

    def dropped(self):
        out = {}
        for d in self.of(Dropped):
            out[d.reason] = out.get(d.reason, 0) + d.count
        return out


def _imu(t_us, k, ident):
    v = [0.1 * k, -0.2, -9.8, 0.01 * k, 0.02, -0.03]
    return common.MAVLink_highres_imu_message(t_us, *v, 0, 0, 0, 0, 0, 0, 0, 0x3F, ident)


def _gps_input(t_us, week=2300, week_ms=345_600_000, fix=3, vel=(12.5, -3.25, 0.5), flags=0):
    return common.MAVLink_gps_input_message(t_us, 0, flags, week_ms, week, fix, 473_977_420,
                                            85_455_940, 500.0, 1.0, 1.0, *vel, 0.3, 1.5, 3.0,
                                            10, 0)


def _udp_source(tmp_path, **options):
    got = Collector()
    src = MavlinkSource("udpin:127.0.0.1:0", got, {"tlog": str(tmp_path / "raw.tlog"), **options})
    src.start()
    return src, got, MavlinkSender(f"udpout:127.0.0.1:{src.address[1]}", system=7, component=1)


def _packer(system):
    """A sender used only to pack: its socket is never used, so it is closed at once."""
    tx = MavlinkSender(socket.socket(socket.AF_INET, socket.SOCK_DGRAM), system=system)
    tx.sock.close()
    return tx


def _unknown_packet(msgid=60000):
    return bytes([0xFD, 4, 0, 0, 9, 7, 1]) + msgid.to_bytes(3, "little") + b"abcd\x12\x34"


# ---------------------------------------------------------------------------
# Records and values


def test_imus_gps_attitude_and_pps_become_records_with_their_values(tmp_path):
    src, got, tx = _udp_source(tmp_path)
    with src, tx:
        sent = []
        for k in range(50):
            t = 1_000_000 + 20_000 * k
            msgs = [_imu(t, k, 0), _imu(t + 100, k, 1)]
            if k % 10 == 0:
                msgs += [_gps_input(t), common.MAVLink_attitude_message(t // 1000, 0.1, -0.2, 3.0,
                                                                        0, 0, 0),
                         common.MAVLink_pps_edge_message(t + 7, 2300, 345_601 + k // 10, 0)]
            packets = [tx.pack(m) for m in msgs]
            tx.send_packets(packets)
            sent += packets
        assert got.wait(lambda c: len(c.of(ImuSample)) == 100 and len(c.of(ClockBinding)) == 10)

    imu = got.of(ImuSample)
    assert [s.imu for s in imu[:4]] == [0, 1, 0, 1]
    s = imu[2 * 7 + 1]  # k = 7, IMU 1
    assert s.local_s == pytest.approx(1.140100, abs=1e-9) and s.domain == "mavlink:7"
    assert s.accel == (F32(0.7).item(), F32(-0.2).item(), F32(-9.8).item())
    assert s.gyro == (F32(0.07).item(), F32(0.02).item(), F32(-0.03).item())
    assert all(0 < s.arrival_s <= time.monotonic() for s in imu)

    fix = got.of(GpsVelocity)[1]
    assert fix.local_s == pytest.approx(1.2) and fix.vel_ned == (12.5, -3.25, 0.5)
    assert (fix.tow_s, fix.week) == (345_600.0, 2300) and fix.speed_acc == pytest.approx(0.3)
    assert fix.lat_deg == pytest.approx(47.397742) and fix.lon_deg == pytest.approx(8.545594)
    bindings = got.of(ClockBinding)
    gps_time = [b for b in bindings if b.kind == "gps_time"]
    pps = [b for b in bindings if b.kind == "pps"]
    assert (gps_time[0].local_s, gps_time[0].gps_s, gps_time[0].week) == (1.0, 345_600.0, 2300)
    assert [(b.local_s, b.gps_s, b.week, b.domain) for b in pps[:2]] == [
        (1.000007, 345_601.0, 2300, "mavlink:7"), (1.200007, 345_602.0, 2300, "mavlink:7")]
    att = got.of(AttitudeSample)[0]
    assert att.name == "ATTITUDE" and att.local_s == 1.0
    assert att.euler == (F32(0.1).item(), F32(-0.2).item(), F32(3.0).item())
    assert got.states()[0] == "up" and src.counts["received"] == len(sent)

    # the raw tlog holds every packet, in order, and reads back with the tlog reader
    frames = scan_tlog((tmp_path / "raw.tlog").read_bytes())
    assert [p for _, p in frames.packets()] == sent
    assert np.all(np.diff(frames.t_us.astype(np.int64)) >= 0)
    assert abs(int(frames.t_us[0]) / 1e6 - time.time()) < 60
    rec = read_tlog(tmp_path / "raw.tlog")
    assert len(rec.imu) == 100 and len(rec.gps) == 5 and len(rec.reference) == 5


def test_imu_map_renumbers_and_drops_unmapped_ids(tmp_path):
    src, got, tx = _udp_source(tmp_path, imu_map={"HIGHRES_IMU:0": 2, 1: 3})
    with src, tx:
        tx.send(_imu(10, 0, 0), _imu(11, 0, 1), _imu(12, 0, 5),
                common.MAVLink_raw_imu_message(13, 1000, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0))
        assert got.wait(lambda c: len(c.of(ImuSample)) == 3 and c.dropped())
    assert [s.imu for s in got.of(ImuSample)] == [2, 3, 3]
    raw = got.of(ImuSample)[2]
    assert raw.accel[0] == pytest.approx(9.80665)  # RAW_IMU: milli-g
    assert got.dropped() == {"unmapped_imu": 1} and src.counts["unmapped_imu"] == 1


def test_mavlink1_signed_and_component_domains(tmp_path):
    got = Collector()
    src = MavlinkSource("udpin:127.0.0.1:0", got, {"clock_domain": "component"})
    signer = MavlinkSender(f"udpout:127.0.0.1:{src.start().address[1]}", system=4, component=9,
                           signing_key=bytes(range(32)))
    with src, signer:
        signer.send(_imu(5, 0, 0))
        signer.send(_imu(6, 0, 0), force_mavlink1=True)  # MAVLink 1 has no `id`: IMU 0
        assert got.wait(lambda c: len(c.of(ImuSample)) == 2)
    assert [s.domain for s in got.of(ImuSample)] == ["mavlink:4.9", "mavlink:4.9"]
    assert [s.local_s for s in got.of(ImuSample)] == [5e-6, 6e-6]


def test_secondary_gps_no_fix_horizontal_only_and_time_fallback(tmp_path):
    src, got, tx = _udp_source(tmp_path)
    with src, tx:
        second = _gps_input(2_000_000)
        second.gps_id = 1
        tx.send(_gps_input(1_000_000), second, _gps_input(3_000_000, fix=1),
                common.MAVLink_gps_raw_int_message(4_000_000, 3, 0, 0, 0, 0, 0, 500, 9000, 9),
                common.MAVLink_hil_gps_message(5_000_000, 3, 1, 2, 3, 0, 0, 0, 150, -250, 35, 0, 9),
                common.MAVLink_attitude_message(0, 0.1, 0.2, 0.3, 0, 0, 0))
        assert got.wait(lambda c: len(c.of(GpsVelocity)) == 3 and c.of(AttitudeSample))
    fixes = got.of(GpsVelocity)
    assert fixes[1].vel_ned[:2] == pytest.approx((0.0, 5.0)) and math.isnan(fixes[1].vel_ned[2])
    assert fixes[2].vel_ned == pytest.approx((1.5, -2.5, 0.35))  # HIL_GPS: cm/s
    assert got.dropped() == {"secondary_gps": 1, "no_3d_fix": 1}
    # the second receiver's GPS time still binds the clock; a 1D fix does not
    assert len([b for b in got.of(ClockBinding) if b.kind == "gps_time"]) == 2
    att = got.of(AttitudeSample)[0]  # time_boot_ms 0: stamped on arrival instead
    assert att.domain == "mavlink:7:arrival" and att.local_s == att.arrival_s


def test_non_finite_values_are_dropped_and_counted(tmp_path):
    src, got, tx = _udp_source(tmp_path)
    nan, inf = float("nan"), float("inf")
    with src, tx:
        bad_imu = _imu(1, 0, 0)
        bad_imu.xgyro = nan
        bad_att = common.MAVLink_attitude_message(5, inf, 0, 0, 0, 0, 0)
        tx.send(bad_imu, _imu(2, 0, 0), _gps_input(3, vel=(1.0, nan, 0.0)), bad_att)
        assert got.wait(lambda c: c.dropped().get("non_finite") == 3)
    assert len(got.of(ImuSample)) == 1 and not got.of(GpsVelocity) and not got.of(AttitudeSample)
    assert src.counts["non_finite"] == 3


# ---------------------------------------------------------------------------
# Damage and unknown messages


def test_corrupt_datagrams_and_unknown_ids_are_counted_and_kept_in_the_tlog(tmp_path):
    src, got, tx = _udp_source(tmp_path)
    with src, tx:
        good = [tx.pack(_imu(100 + k, k, 0)) for k in range(4)]
        flipped = bytearray(tx.pack(_imu(200, 0, 0)))
        flipped[20] ^= 0x10
        heartbeat = tx.pack(common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3))
        unknown = _unknown_packet()
        garbage = b"\x00garbage\xff" * 3
        for datagram in [good[0], bytes(flipped), garbage, good[1],
                         good[2][:15], unknown + good[3], heartbeat]:
            tx.send_packets([datagram])
            time.sleep(0.002)  # one datagram per read: each damage on its own
        assert got.wait(lambda c: len(c.of(ImuSample)) == 3 and c.dropped().get(
            "unknown_msgid") and src.messages["HEARTBEAT"] == 1)
    assert [s.local_s for s in got.of(ImuSample)] == [100e-6, 101e-6, 103e-6]
    dropped = got.dropped()
    assert dropped["bad_crc"] == 1 and dropped["unknown_msgid"] == 1
    # the cut datagram was held for its end, then dropped when the next one started afresh
    assert dropped["truncated"] == 1
    assert dropped["unparsed_bytes"] == len(flipped) + len(garbage) + 15
    assert {k: src.counts[k] for k in dropped} == dropped
    packets = [p for _, p in scan_tlog((tmp_path / "raw.tlog").read_bytes()).packets()]
    assert packets == [good[0], good[1], unknown, good[3], heartbeat]


# ---------------------------------------------------------------------------
# Link status


def test_link_goes_up_lost_and_back(tmp_path):
    src, got, tx = _udp_source(tmp_path, timeout_s=0.2)
    with src, tx:
        tx.send(_imu(1, 0, 0))
        assert got.wait(lambda c: "up" in c.states())
        assert got.wait(lambda c: "lost" in c.states(), timeout=2)
        tx.send(_imu(2, 0, 0))
        assert got.wait(lambda c: "back" in c.states())
    changes = [s for i, s in enumerate(got.states()) if i == 0 or s != got.states()[i - 1]]
    assert changes[:3] == ["up", "lost", "back"]
    lost = next(r for r in got.of(LinkStatus) if r.state == "lost")
    assert lost.last_age_s > 0.2 and lost.link == "mavlink:udpin:127.0.0.1:0"


def test_link_health_reports_changes_and_once_a_second():
    h = LinkHealth("x", now_s=0.0, timeout_s=0.5, period_s=1.0)
    assert h.poll(0.4) == []
    assert [s.state for s in h.poll(0.6)] == ["lost"]  # nothing heard since opening
    assert [s.state for s in h.traffic(10, 0.7)] == ["up"]
    assert h.traffic(10, 0.8) == []
    report = h.poll(1.05)
    assert [s.state for s in report] == ["up"] and report[0].rate_hz == 20.0
    assert report[0].last_age_s == pytest.approx(0.25)
    assert [s.state for s in h.poll(1.4)] == ["lost"]
    assert h.poll(1.5) == []
    assert [s.state for s in h.poll(2.1)] == ["lost"]  # the periodic report
    assert [s.state for s in h.traffic(1, 2.2)] == ["back"]
    assert [s.state for s in h.disconnected(2.3)] == ["lost"]
    assert h.disconnected(2.4) == []


# ---------------------------------------------------------------------------
# TCP, serial, udpout


def _tcp_server(sessions, ready):
    """Serves `sessions` (lists of byte strings) one connection each, then closes it."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    ready.append(server.getsockname()[1])

    def serve():
        with server:
            for i, session in enumerate(sessions):
                if i:
                    time.sleep(0.3)  # down for a while: the client retries
                conn, _ = server.accept()
                with conn:
                    for piece in session:
                        conn.sendall(piece)
                        time.sleep(0.01)
                    time.sleep(0.05)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return thread


def test_tcp_reconnects_after_the_server_drops_the_connection():
    tx = _packer(system=2)
    first = b"".join(tx.pack(_imu(k + 1, 0, 0)) for k in range(5))
    split = tx.pack(_imu(99, 0, 1))
    second = [split[:7], split[7:], b"".join(tx.pack(_imu(100 + k, 0, 1)) for k in range(5))]
    port = []
    server = _tcp_server([[first], second], port)
    got = Collector()
    with open_source(f"mavlink:tcp:127.0.0.1:{port[0]}", got, {"timeout_s": 5}) as src:
        assert got.wait(lambda c: len(c.of(ImuSample)) == 11, timeout=5)
        assert got.wait(lambda c: "back" in c.states())
    server.join(2)
    assert [s.local_s for s in got.of(ImuSample)] == [t / 1e6 for t in [1, 2, 3, 4, 5, 99, 100,
                                                                         101, 102, 103, 104]]
    changes = [s for i, s in enumerate(got.states()) if i == 0 or s != got.states()[i - 1]]
    assert changes[:3] == ["up", "lost", "back"]
    assert not src.running and src.counts["received"] == 11


def test_serial_port_through_a_pseudo_terminal():
    master, slave = os.openpty()
    tx = _packer(system=3)
    got = Collector()
    try:
        with open_source(f"mavlink:{os.ttyname(slave)}:921600", got) as src:
            data = b"".join(tx.pack(_imu(k + 1, 0, 2)) for k in range(20))
            for i in range(0, len(data), 37):  # a serial line delivers bytes, not packets
                os.write(master, data[i:i + 37])
            assert got.wait(lambda c: len(c.of(ImuSample)) == 20)
        assert {s.domain for s in got.of(ImuSample)} == {"mavlink:3"}
        assert src.counts["received"] == 20 and not src.running
    finally:
        os.close(master)
        os.close(slave)


def test_udpout_sends_heartbeats_and_reads_the_replies():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(3)
    got = Collector()
    port = vehicle.getsockname()[1]
    with vehicle, open_source(f"mavlink:udpout:127.0.0.1:{port}", got, {"heartbeat_s": 0.1}):
        beat, gcs = vehicle.recvfrom(1000)
        assert beat[0] == 0xFD and int.from_bytes(beat[7:10], "little") == 0  # HEARTBEAT
        MavlinkSender(vehicle, system=1, address=gcs).send(_imu(42, 0, 0))
        assert got.wait(lambda c: len(c.of(ImuSample)) == 1)


# ---------------------------------------------------------------------------
# Configuration, lifecycle


def test_listening_outside_loopback_needs_explicit_configuration():
    with pytest.raises(InputError, match="bind: 0.0.0.0"):
        MavlinkSource("udpin:0.0.0.0:0", Collector()).start()
    src = MavlinkSource("udpin:10.1.2.3:0", Collector(), {"bind": "127.0.0.1"}).start()
    assert src.address[0] == "127.0.0.1"
    src.close()
    for spec, match in [("udpin:127.0.0.1:x", "HOST:PORT"), ("/dev/does-not-exist:57600",
                                                             "cannot open"),
                        ("/dev/ttyUSB0", "PATH:BAUD")]:
        with pytest.raises(InputError, match=match):
            MavlinkSource(spec, Collector()).start()
    with pytest.raises(InputError, match="imu_map"):
        MavlinkSource("udpin:127.0.0.1:0", Collector(), {"imu_map": {"x": 1}})


def test_decode_batch_option_holds_datagrams_that_long_and_is_checked(tmp_path):
    src, got, tx = _udp_source(tmp_path, decode_batch_s=0.5)
    with src, tx:
        time.sleep(0.2)
        sent = time.monotonic()
        tx.send(_imu(1_000_000, 1, 0))
        time.sleep(0.15)
        assert not got.of(ImuSample)  # still waiting for the rest of its batch
        assert got.wait(lambda c: len(c.of(ImuSample)) == 1)
        assert time.monotonic() - sent >= 0.5
    for bad in (-0.001, 2.0, "0.001", True):
        with pytest.raises(InputError, match="option decode_batch_s: expected a number"):
            MavlinkSource("udpin:127.0.0.1:0", Collector(), {"decode_batch_s": bad})


def test_close_is_idempotent_and_releases_everything(tmp_path):
    src, got, tx = _udp_source(tmp_path)
    tx.send(_imu(1, 0, 0))
    assert got.wait(lambda c: c.of(ImuSample))
    thread = src._thread
    src.close()
    src.close()
    tx.close()
    assert not thread.is_alive() and not src.running
    assert src.tlog.closed and src.transport.sock.fileno() == -1
    assert not [t for t in threading.enumerate() if t.name.startswith("source:mavlink")
                or t.name.startswith("source:udpin")]
    assert len(scan_tlog((tmp_path / "raw.tlog").read_bytes())) == 1


# ---------------------------------------------------------------------------
# Throughput


def _flood(tmp_path, n, rate_hz):
    src, got, tx = _udp_source(tmp_path)
    packets = [tx.pack(_imu(k + 1, 0, k % 2)) for k in range(n)]

    def send():
        t0 = time.perf_counter()
        for k, p in enumerate(packets):
            if rate_hz:
                while time.perf_counter() < t0 + k / rate_hz:
                    time.sleep(0.0002)
            tx.sock.send(p)

    t = time.perf_counter()
    sender = threading.Thread(target=send)
    sender.start()
    sender.join()
    sent_s = time.perf_counter() - t
    before = -1
    while before != src.counts["received"] and src.counts["received"] < n:
        before = src.counts["received"]  # wait until all came, or nothing more does
        time.sleep(0.2)
    src.close()
    tx.close()
    return src.counts["received"], sent_s


def test_no_loss_at_2000_datagrams_per_second(tmp_path):
    received, sent_s = _flood(tmp_path, 4000, 2000.0)
    print(f"\npaced: sent 4000 HIGHRES_IMU datagrams in {sent_s:.2f} s, received {received}")
    assert received == 4000


def test_unpaced_flood_is_measured(tmp_path):
    received, sent_s = _flood(tmp_path, 20_000, 0)
    print(f"\nunpaced: sent 20000 HIGHRES_IMU datagrams in {sent_s:.3f} s "
          f"({20_000 / sent_s:.0f}/s), received {received} ({100 * received / 20_000:.1f} %)")
    assert received > 0
