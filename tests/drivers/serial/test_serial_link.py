"""The serial driver over a real pseudo-terminal pair: records, counts and link status."""

import os
import threading
import time

import pytest

from redimu_gcs.drivers.serial.compact_frame import encode_imu
from redimu_gcs.drivers.serial.compact_frame_writer import CompactFrameWriter, open_pty
from redimu_gcs.drivers.serial.link import DEFAULT_BAUD, SerialSource, parse_serial_spec
from redimu_gcs.drivers.source import open_source
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import ClockBinding, Dropped, ImuSample, LinkStatus


class Collector:
    """An emit callback that keeps every batch, for the test thread to wait on."""

    def __init__(self):
        self.records = []
        self.batches = 0
        self._lock = threading.Lock()

    def __call__(self, batch):
        with self._lock:
            self.records.extend(batch)
            self.batches += 1

    def of(self, cls):
        with self._lock:
            return [r for r in self.records if isinstance(r, cls)]

    def states(self):
        """Link states in order, repeats (periodic reports) merged."""
        merged = []
        for status in self.of(LinkStatus):
            if not merged or merged[-1] != status.state:
                merged.append(status.state)
        return merged

    def wait_for(self, condition, timeout=3.0):
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, "timed out waiting"
            time.sleep(0.01)


@pytest.fixture
def pty():
    pair = open_pty()
    yield pair
    pair.close()


def write_samples(writer, n, t0_us=0, imus=(0, 1)):
    for k in range(n):
        for imu in imus:
            writer.write_imu(imu, t0_us + 2_000 * k, (0.25 * k, 0.0, -9.8125),
                             (0.0, 0.015625 * imu, 0.5))


def test_frames_written_to_the_pty_arrive_as_records(pty):
    emit = Collector()
    writer = CompactFrameWriter(pty.master_fd)
    with open_source(f"serial:{pty.slave_path}:921600", emit) as source:
        assert isinstance(source, SerialSource)
        write_samples(writer, 100)
        writer.write(b"\x00line noise\xa5")
        writer.write_pps(1_000_000, 2300, 100_000)
        writer.write_heartbeat(1_000_500, flags=1)
        emit.wait_for(lambda: source.counts["heartbeat"] == 1)
    imu = emit.of(ImuSample)
    domain = f"serial:{os.path.basename(pty.slave_path)}"
    assert len(imu) == 200 and source.counts["imu"] == 200
    assert [s.imu for s in imu[:4]] == [0, 1, 0, 1]
    assert imu[3] == ImuSample(1, 0.002, (0.25, 0.0, -9.8125), (0.0, 0.015625, 0.5),
                               domain, imu[3].arrival_s)
    (pps,) = emit.of(ClockBinding)
    assert (pps.domain, pps.local_s, pps.gps_s, pps.week, pps.kind) == (
        domain, 1.0, 100_000.0, 2300, "pps")
    assert source.decoder.last_heartbeat == (1_000_500, 1)
    assert sum(d.count for d in emit.of(Dropped) if d.reason == "garbage_bytes") == 12
    assert source.counts["garbage_bytes"] == 12 and source.counts["lost_frames"] == 0
    assert source.counts["bytes"] == 200 * 40 + 12 + 21 + 17
    assert emit.states()[0] == "up"
    assert emit.batches < len(emit.records)  # records come in batches
    assert not source.running


@pytest.mark.realtime
def test_link_reads_lost_after_silence_and_back_when_frames_return(pty):
    """Real time: the link's 0.2 s timeout is on the wall clock."""
    emit = Collector()
    writer = CompactFrameWriter(pty.master_fd)
    with SerialSource(pty.slave_path, emit, {"timeout_s": 0.2}):
        emit.wait_for(lambda: emit.states() == ["lost"])  # silent since it opened
        write_samples(writer, 5)
        emit.wait_for(lambda: emit.states() == ["lost", "up"])
        emit.wait_for(lambda: emit.states() == ["lost", "up", "lost"])
        write_samples(writer, 5, t0_us=1_000_000)
        emit.wait_for(lambda: emit.states()[-1] == "back")
        # the link reads "back" at the first frame; the other four are still on their way
        emit.wait_for(lambda: len(emit.of(ImuSample)) == 20)
    statuses = emit.of(LinkStatus)
    lost_again = [s for s in statuses if s.state == "lost"][-1]
    assert 0.2 < lost_again.last_age_s < 1.0 and lost_again.link == f"serial:{pty.slave_path}"
    assert len(emit.of(ImuSample)) == 20


def test_a_writer_nobody_reads_drops_and_counts_then_sends_again(pty):
    """The pty's buffer (about 20 kB) fills with no reader: later frames are dropped and
    counted, not blocked on; once a reader opens the port (pyserial empties the buffer
    then), frames go out again."""
    writer = CompactFrameWriter(pty.master_fd, drop_after_s=0.01)
    write_samples(writer, 500)  # 1000 frames of 40 bytes
    assert writer.dropped > 400 and sum(writer.sent.values()) + writer.dropped == 1000
    assert sum(writer.sent.values()) * 40 <= 20 * 1024 + 40
    emit = Collector()
    with SerialSource(pty.slave_path, emit) as source:
        dropped = writer.dropped
        write_samples(writer, 5, t0_us=10_000_000)
        emit.wait_for(lambda: source.counts["imu"] == 10)
    assert writer.dropped == dropped
    assert [s.local_s for s in emit.of(ImuSample)][-2:] == [10.008, 10.008]


def test_sequence_gaps_on_the_link_are_counted(pty):
    emit = Collector()
    writer = CompactFrameWriter(pty.master_fd)  # used for raw writes only
    with SerialSource(pty.slave_path, emit) as source:
        for seq in (0, 1, 2, 4, 5, 6):  # frame 3 lost on the wire
            writer.write(encode_imu(0, 2_000 * seq, (0, 0, -9.8), (0, 0, 0), seq=seq))
        emit.wait_for(lambda: source.counts["imu"] == 6)
    assert source.counts["lost_frames"] == 1
    assert source.decoder.lost_by_stream == {"imu0": 1}


def test_options_set_the_domain_and_remap_imus(pty):
    emit = Collector()
    writer = CompactFrameWriter(pty.master_fd)
    options = {"domain": "board-a", "imu_map": {0: 3}}
    with SerialSource(f"{pty.slave_path}:115200", emit, options) as source:
        write_samples(writer, 2, imus=(0, 1))
        emit.wait_for(lambda: source.counts["unknown_imu"] == 2)
    assert source.baud == 115200
    assert {(s.imu, s.domain) for s in emit.of(ImuSample)} == {(3, "board-a")}


def test_close_is_idempotent_and_ends_the_reader_thread(pty):
    source = SerialSource(pty.slave_path, Collector()).start()
    thread = source._thread
    assert source.running
    source.close()
    source.close()
    assert not source.running and not thread.is_alive()
    assert source._serial is None


def test_a_port_that_vanishes_reads_as_lost_and_the_source_keeps_running(pty):
    emit = Collector()
    writer = CompactFrameWriter(pty.master_fd)
    with SerialSource(pty.slave_path, emit) as source:
        write_samples(writer, 2)
        emit.wait_for(lambda: emit.states() == ["up"])
        pty.close()  # the board is unplugged
        emit.wait_for(lambda: emit.states() == ["up", "lost"])
        assert source.counts["read_error"] >= 1 and source.running
    assert not source.running and source.error is None


def test_a_missing_port_is_one_line_naming_it():
    source = open_source("serial:/nonexistent/ttyNOPE:115200", Collector())
    with pytest.raises(InputError, match="/nonexistent/ttyNOPE") as info:
        source.start()
    assert "\n" not in str(info.value)
    source.close()


@pytest.mark.parametrize(("spec", "expected"), [
    ("/dev/ttyUSB1:921600", ("/dev/ttyUSB1", 921600)),
    ("/dev/ttyUSB1", ("/dev/ttyUSB1", DEFAULT_BAUD)),
    ("COM3:115200", ("COM3", 115200)),
    ("/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0",
     ("/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0", DEFAULT_BAUD)),
])
def test_connection_strings(spec, expected):
    assert parse_serial_spec(spec) == expected


@pytest.mark.parametrize(("spec", "options"), [
    ("", {}),
    (":921600", {}),
    ("/dev/ttyUSB1:0", {}),
    ("/dev/ttyUSB1", {"timeout_s": -1}),
    ("/dev/ttyUSB1", {"timeout_s": "soon"}),
    ("/dev/ttyUSB1", {"imu_map": [0, 1]}),
    ("/dev/ttyUSB1", {"imu_map": {"a": 1}}),
])
def test_bad_connection_strings_and_options_are_input_errors(spec, options):
    with pytest.raises(InputError):
        SerialSource(spec, Collector(), options)
