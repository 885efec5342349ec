"""Two senders on one MAVLink link (two simulators to one port, the same sysid/compid
from two sources): found from their interleaved sequence numbers, named once with the
addresses they came from, counted, and never stopping the records."""

from __future__ import annotations

import re

from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.records.stream import ImuSample, LinkNotice
from tests.drivers.mavlink.test_mavlink_link import _imu, _udp_source


def _address(sender):
    host, port = sender.sock.getsockname()
    return f"{host}:{port}"


def test_two_processes_on_one_udp_port_are_named_once_with_their_addresses(tmp_path):
    src, got, a = _udp_source(tmp_path)
    b = MavlinkSender(f"udpout:127.0.0.1:{src.address[1]}", system=7, component=1)
    b.mav.seq = 100  # started a while after the first
    with src, a, b:
        addresses = _address(a), _address(b)
        for k in range(300):
            a.send(_imu(1000 + 20_000 * k, k, 0))
            b.send(_imu(5_000_000 + 20_000 * k, k, 0))
        assert got.wait(lambda c: len(c.of(ImuSample)) == 600)
    (notice,) = got.of(LinkNotice)
    assert notice.kind == "two_senders" and notice.link == src.link
    assert notice.text == (f"{src.link}: two senders (sysid 7 compid 1 from "
                           f"{addresses[0]} and {addresses[1]})")
    assert src.counts["sequence_interleaved"] > 100  # every step back is counted


def test_interleaved_sequences_from_one_address_are_named_without_addresses(tmp_path):
    """Two sources behind one router (or on a serial line): one address, two counts."""
    src, got, a = _udp_source(tmp_path)
    b = MavlinkSender(a.sock, system=7, component=1)  # packs with its own sequence
    b.mav.seq = 200
    with src, a:
        for k in range(300):
            a.send(_imu(1000 + 20_000 * k, k, 0))
            b.send(_imu(5_000_000 + 20_000 * k, k, 0))
        assert got.wait(lambda c: len(c.of(ImuSample)) == 600)
    (notice,) = got.of(LinkNotice)
    assert re.fullmatch(rf"{re.escape(src.link)}: two senders \(sysid 7 compid 1: their "
                        r"sequence numbers interleave\)", notice.text), notice.text


def test_one_sender_through_two_addresses_or_restarted_is_not_two(tmp_path):
    src, got, a = _udp_source(tmp_path)
    b = MavlinkSender(f"udpout:127.0.0.1:{src.address[1]}", system=7, component=1)
    b.mav = a.mav  # one sequence count, two routes (a router's two paths)
    with src, a, b:
        for k in range(300):
            (a if k % 3 else b).send(_imu(1000 + 20_000 * k, k, 0))
        restarted = MavlinkSender(f"udpout:127.0.0.1:{src.address[1]}", system=7,
                                  component=1)
        with restarted:  # a reboot: the sequence starts again from 0, once
            for k in range(300):
                restarted.send(_imu(9_000_000 + 20_000 * k, k, 0))
        assert got.wait(lambda c: len(c.of(ImuSample)) == 600)
    assert got.of(LinkNotice) == [] and src.counts["sequence_interleaved"] <= 1
