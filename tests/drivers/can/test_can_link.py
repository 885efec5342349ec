"""CAN link over python-can's virtual bus: a sender bus and a CanSource on one channel."""

import itertools
import math
import threading
import time

import can
import pytest

from redimu_gcs.drivers.can import dronecan_codec as codec
from redimu_gcs.drivers.can.link import CanSource, parse_can_spec, speed_accuracy
from redimu_gcs.drivers.source import open_source
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import ClockBinding, Dropped, GpsVelocity, ImuSample, LinkStatus

GYRO, ACCEL = (0.01, -0.02, 0.03), (0.5, -0.25, -9.81)
_channels = itertools.count()


class Collector:
    def __init__(self):
        self.records = []
        self._lock = threading.Lock()

    def __call__(self, batch):
        with self._lock:
            self.records.extend(batch)

    def of(self, kind):
        with self._lock:
            return [r for r in self.records if isinstance(r, kind)]

    def wait_for(self, condition, timeout=5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition(self):
                return True
            time.sleep(0.01)
        return False

    def dropped(self, reason):
        return sum(d.count for d in self.of(Dropped) if d.reason == reason)


@pytest.fixture
def channel():
    return f"redimu-test-{next(_channels)}"


@pytest.fixture
def sender(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def send(bus, frames):
    for can_id, data in frames:
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True))


def imu_frames(node, k):
    return codec.encode_raw_imu(node, k, 1_000_000 + 2000 * k, GYRO, ACCEL,
                                integration_interval=0.002)


def start(channel, collector, **options):
    options.setdefault("node_map", {10: 0, 11: 1})
    return open_source(f"can:virtual:{channel}", collector, options).start()


def test_imu_samples_fix2_binding_and_unknown_nodes(channel, sender):
    got = Collector()
    with start(channel, got, gnss_node=20) as source:
        for k in range(50):
            for node in (10, 11, 12):
                send(sender, imu_frames(node, k))
        gps_stamp = codec.gnss_timestamp_us_from_gps(2300, 345_600.25)
        send(sender, codec.encode_fix2(20, 0, 1_500_000, gps_stamp - 18_000_000,
                                       (12.0, -3.5, 0.25), gnss_time_standard=codec.
                                       TIME_STANDARD_UTC, lat_deg=47.25, lon_deg=8.5,
                                       covariance=(4, 4, 9, 0.04, 0.09, 0.16)))
        assert got.wait_for(lambda c: len(c.of(ImuSample)) == 100 and c.of(GpsVelocity)
                            and c.dropped("unknown_node") == 50)
    assert source.counts["frames"] == 150 * 7 + 10
    samples = got.of(ImuSample)
    for imu in (0, 1):
        mine = [s for s in samples if s.imu == imu]
        assert [s.local_s for s in mine] == pytest.approx([1.0 + 0.002 * k for k in range(50)])
        assert mine[0].gyro == pytest.approx(GYRO, rel=1e-6)
        assert mine[0].accel == pytest.approx(ACCEL, rel=1e-6)
        assert {s.domain for s in mine} == {f"can:{channel}"}
    [binding] = got.of(ClockBinding)
    assert (binding.kind, binding.domain, binding.week) == ("fix2", f"can:{channel}", 2300)
    assert binding.local_s == 1.5
    assert binding.gps_s == pytest.approx(345_600.25, abs=1e-9)
    [fix] = got.of(GpsVelocity)
    assert fix.vel_ned == (12.0, -3.5, 0.25)
    assert (fix.tow_s, fix.week, fix.local_s) == (binding.gps_s, 2300, 1.5)
    assert fix.speed_acc == pytest.approx(math.sqrt((0.04 + 0.09 + 0.16) / 3), rel=1e-3)
    assert (fix.lat_deg, fix.lon_deg) == pytest.approx((47.25, 8.5))
    assert all(d.link == f"can:virtual:{channel}" for d in got.of(Dropped))


def test_fix2_from_another_node_and_without_a_fix(channel, sender):
    got = Collector()
    with start(channel, got, gnss_node=20, domain="can:gnss-bus"):
        send(sender, codec.encode_fix2(21, 0, 1_000_000, 1, (1, 2, 3)))
        send(sender, codec.encode_fix2(20, 1, 2_000_000, codec.gnss_timestamp_us_from_gps(
            2300, 10.0), (1, 2, 3), status=codec.STATUS_TIME_ONLY))
        send(sender, codec.encode_fix2(20, 2, 3_000_000, 0, (1, 2, 3),
                                       status=codec.STATUS_2D_FIX,
                                       gnss_time_standard=codec.TIME_STANDARD_NONE))
        assert got.wait_for(lambda c: c.of(GpsVelocity) and c.dropped("no_fix") == 1)
    [binding] = got.of(ClockBinding)
    assert (binding.domain, binding.local_s, binding.gps_s) == ("can:gnss-bus", 2.0, 10.0)
    [fix] = got.of(GpsVelocity)
    assert math.isnan(fix.vel_ned[2]) and fix.vel_ned[:2] == (1, 2)  # 2D: no vertical
    assert math.isnan(fix.tow_s) and fix.week == -1
    assert got.dropped("unknown_node") == 1


def test_a_domain_per_node(channel, sender):
    got = Collector()
    with start(channel, got, domain_per_node=True):
        send(sender, imu_frames(10, 0) + imu_frames(11, 0))
        send(sender, codec.encode_fix2(11, 0, 5, codec.gnss_timestamp_us_from_gps(1, 2), (0,) * 3))
        assert got.wait_for(lambda c: len(c.of(ImuSample)) == 2 and c.of(ClockBinding))
    assert {(s.imu, s.domain) for s in got.of(ImuSample)} == {
        (0, f"can:{channel}:node10"), (1, f"can:{channel}:node11")}
    assert got.of(ClockBinding)[0].domain == f"can:{channel}:node11"


def test_bad_frames_are_dropped_with_reasons(channel, sender):
    got = Collector()
    with start(channel, got):
        frames = imu_frames(10, 0)
        can_id, data = frames[2]
        frames[2] = (can_id, bytes([data[0] ^ 1]) + data[1:])
        send(sender, frames)
        nan = codec.encode_raw_imu(11, 1, 5, (math.nan, 0, 0), ACCEL)
        send(sender, nan + codec.encode_raw_imu(11, 2, 0, GYRO, ACCEL))
        sender.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        sender.send(can.Message(is_error_frame=True))
        send(sender, imu_frames(10, 1))
        assert got.wait_for(lambda c: len(c.of(ImuSample)) == 1 and all(
            c.dropped(r) == 1 for r in ("bad_crc", "non_finite", "no_timestamp",
                                        "not_dronecan", "error_frame")))
    assert got.of(ImuSample)[0].local_s == pytest.approx(1.002)


def test_link_status_up_lost_back(channel, sender):
    got = Collector()
    with start(channel, got, timeout=0.2):
        assert got.wait_for(lambda c: [s.state for s in c.of(LinkStatus)] == ["lost"])
        send(sender, imu_frames(10, 0))
        assert got.wait_for(lambda c: [s.state for s in c.of(LinkStatus)][-1:] == ["up"])
        assert got.wait_for(lambda c: [s.state for s in c.of(LinkStatus)][-1:] == ["lost"])
        send(sender, imu_frames(10, 1))
        assert got.wait_for(lambda c: [s.state for s in c.of(LinkStatus)][-1:] == ["back"])
    states = [s.state for s in got.of(LinkStatus)]
    assert states == ["lost", "up", "lost", "back"]
    up = got.of(LinkStatus)[1]
    assert up.rate_hz == pytest.approx(7.0) and up.link == f"can:virtual:{channel}"
    assert got.of(LinkStatus)[2].last_age_s > 0.2


def test_periodic_status_while_up(channel, sender):
    got = Collector()
    with start(channel, got, timeout=5.0):
        deadline = time.monotonic() + 1.3
        k = 0
        while time.monotonic() < deadline:
            send(sender, imu_frames(10, k))
            k += 1
            time.sleep(0.01)
    states = [s.state for s in got.of(LinkStatus)]
    assert states[0] == "up" and "up" in states[1:] and "lost" not in states
    assert got.of(LinkStatus)[-1].rate_hz > 100


def test_close_is_idempotent_and_the_thread_ends(channel):
    got = Collector()
    source = start(channel, got)
    assert source.running
    source.close()
    source.close()
    assert not source.running and source._bus is None
    assert not [t for t in threading.enumerate() if t.name == f"source:virtual:{channel}"]


def test_an_interface_that_cannot_be_opened_is_one_line_naming_it():
    source = CanSource("no_such_interface:bus7", Collector())
    with pytest.raises(InputError) as err:
        source.start()
    message = str(err.value)
    assert "no_such_interface" in message and "bus7" in message and "\n" not in message
    with pytest.raises(InputError, match="slcan.*/nonexistent/tty"):
        CanSource("slcan:/nonexistent/tty@1000000", Collector()).start()


@pytest.mark.parametrize("spec, options", [
    ("virtual", {}), ("virtual:", {}), (":x", {}), ("virtual:x,fd", {}),
    ("virtual:x", {"node_mapp": {}}), ("virtual:x", {"node_map": {0: 1}}),
    ("virtual:x", {"node_map": {"a": 1}}), ("virtual:x", {"gnss_node": 200}),
    ("virtual:x", {"node_map": {10: "first"}}), ("virtual:x", {"timeout": "soon"}),
    ("virtual:x", {"node_map": [10, 11]}),
])
def test_bad_specs_and_options(spec, options):
    with pytest.raises(InputError, match="can:"):
        CanSource(spec, Collector(), options)


def test_parse_can_spec():
    assert parse_can_spec("virtual:sim") == ("virtual", "sim", {})
    assert parse_can_spec("socketcan:can0") == ("socketcan", "can0", {})
    assert parse_can_spec("slcan:/dev/ttyACM0@1000000") == (
        "slcan", "/dev/ttyACM0", {"bitrate": 1_000_000})
    assert parse_can_spec("pcan:PCAN_USBBUS1@500000,fd=true,data_bitrate=2000000,x=1.5,y=a") == (
        "pcan", "PCAN_USBBUS1", {"bitrate": 500_000, "fd": True, "data_bitrate": 2_000_000,
                                 "x": 1.5, "y": "a"})
    assert parse_can_spec("socketcand:can0@x,host=10.0.0.1") == (
        "socketcand", "can0@x", {"host": "10.0.0.1"})


def test_speed_accuracy_from_each_covariance_form():
    assert math.isnan(speed_accuracy(()))
    assert speed_accuracy((0.25,)) == 0.5
    assert speed_accuracy((9, 9, 9, 0.01, 0.04, 0.09)) == pytest.approx(math.sqrt(0.14 / 3))
    full = [0.0] * 36
    full[21] = full[28] = full[35] = 0.04
    assert speed_accuracy(tuple(full)) == pytest.approx(0.2)
    assert math.isnan(speed_accuracy((1, 1, 1, -1, 0, 0)))


def test_ecef_velocity_sigma_reaches_the_gps_fix(channel, sender):
    got = Collector()
    ecef = codec.EcefPositionVelocity((1, 2, 3), (0, 0, 0), (1, 1, 1, 0.25, 0.25, 1.0))
    with start(channel, got):
        send(sender, codec.encode_fix2(30, 0, 1, 0, (1, 2, 3), ecef=ecef,
                                       gnss_time_standard=codec.TIME_STANDARD_NONE))
        assert got.wait_for(lambda c: c.of(GpsVelocity))
    assert got.of(GpsVelocity)[0].ecef_sigma == (0.5, 0.5, 1.0)
    assert math.isnan(got.of(GpsVelocity)[0].speed_acc) and not got.of(ClockBinding)


def test_a_failing_bus_is_reported_lost_and_the_reader_keeps_going(channel, sender):
    got = Collector()
    with start(channel, got, timeout=5.0) as source:
        send(sender, imu_frames(10, 0))
        assert got.wait_for(lambda c: [s.state for s in c.of(LinkStatus)] == ["up"])
        source._bus.shutdown()  # its recv now raises CanOperationError, as a lost adapter does
        assert got.wait_for(lambda c: [s.state for s in c.of(LinkStatus)][-1:] == ["lost"])
        assert source.running and source.counts["bus_error"] >= 1 and source.error is None
