"""A MAVLink packet that arrives twice (a router with two paths, a radio repeating) is fed
to the filters once: the copy is dropped and counted as "duplicate". Packets that only
share a sequence number (after it wraps at 256, or after the sender restarts) are kept."""

from __future__ import annotations

import time

from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.duplicates import WINDOW_S, DuplicateFilter
from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer
from redimu_gcs.records.stream import ImuSample
from tests.drivers.mavlink.test_mavlink_link import _imu, _packer, _udp_source


def test_a_highres_imu_sent_twice_over_udp_is_estimated_once(tmp_path):
    src, got, tx = _udp_source(tmp_path)
    with src, tx:
        first, second = tx.pack(_imu(1000, 0, 0)), tx.pack(_imu(2000, 0, 0))
        tx.send_packets([first])
        tx.send_packets([first])  # the same bytes again, in a datagram of its own
        tx.send_packets([second + second])  # and twice in one datagram
        tx.send(_imu(3000, 0, 0))
        assert got.wait(lambda c: any(s.local_s == 3e-3 for s in c.of(ImuSample)))
    assert [s.local_s for s in got.of(ImuSample)] == [1e-3, 2e-3, 3e-3]
    assert got.dropped() == {"duplicate": 2} and src.counts["duplicate"] == 2


def test_the_sequence_wrapping_and_a_restarted_sender_lose_nothing(tmp_path):
    src, got, tx = _udp_source(tmp_path)
    with src, tx:
        for k in range(600):  # the sequence byte wraps twice
            tx.send(_imu(1000 + k, 0, 0))
        again = MavlinkSender(f"udpout:127.0.0.1:{src.address[1]}", system=7, component=1)
        with again:  # a reboot: the sequence starts again from 0, the clock too
            for k in range(10):
                again.send(_imu(10 + k, 0, 0))
        assert got.wait(lambda c: len(c.of(ImuSample)) == 610)
    assert got.dropped() == {}


def _batch(framer, packets, t):
    return framer.feed([b"".join(packets)], [t])


def test_a_copy_counts_only_within_the_window_and_only_with_the_same_bytes():
    tx, other = _packer(3), _packer(4)
    heartbeat = common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    beat = tx.pack(heartbeat)
    tx.mav.seq = 0
    beat_same_seq = tx.pack(common.MAVLink_heartbeat_message(6, 8, 0, 0, 3, 3))  # other bytes
    from_other = other.pack(heartbeat)  # seq 0 too, another sender
    framer, dedup = StreamFramer(datagrams=True), DuplicateFilter()
    assert dedup.keep(_batch(framer, [beat, from_other], 10.0)).tolist() == [True, True]
    assert dedup.keep(_batch(framer, [from_other, beat], 10.0 + WINDOW_S / 2)).tolist() == [
        False, False]
    # the same sender and sequence number with other bytes: a packet of its own
    assert dedup.keep(_batch(framer, [beat_same_seq], 10.0 + WINDOW_S / 2)).tolist() == [True]
    # the same bytes once the window is over: a constant message on a wrapped sequence
    assert dedup.keep(_batch(framer, [beat_same_seq], 10.0 + 2 * WINDOW_S)).tolist() == [True]
    assert dedup.dropped == 2


def test_the_filter_remembers_a_bounded_number_of_senders():
    dedup = DuplicateFilter()
    framer = StreamFramer(datagrams=True)
    t = time.monotonic()
    for system in range(1, 256):
        for component in range(0, 256, 16):
            tx = MavlinkSender(_packer(system).sock, system=system, component=component)
            dedup.keep(_batch(framer, [tx.pack(_imu(1, 0, 0))], t))
    assert dedup.senders <= dedup.max_senders
