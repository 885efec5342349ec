"""MAVLink 2 signing on receive, over real UDP on 127.0.0.1 with pymavlink's own signing:
a link with a key accepts only packets signed with it and fresh, counts the others by
reason, and never shows the key."""

from __future__ import annotations

import hashlib
import os

import pytest

from redimu_gcs.drivers.logs.tlog import scan_tlog
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.link import MavlinkSource
from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.drivers.mavlink.signing import (
    NEW_STREAM_BEHIND,
    key_from_passphrase,
    load_signing_key,
    signing_clock_now,
)
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import ImuSample
from tests.drivers.mavlink.test_mavlink_link import Collector, _imu

PASSPHRASE = "correct-horse-battery-staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # as MAVProxy's `signing setup` makes it


def _key_file(tmp_path, content=PASSPHRASE + "\n"):
    path = tmp_path / "signing.key"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


def _signed_link(tmp_path, **options):
    got = Collector()
    src = MavlinkSource("udpin:127.0.0.1:0", got, {
        "tlog": str(tmp_path / "raw.tlog"), "signing_key_file": str(_key_file(tmp_path)),
        **options})
    src.start()
    return src, got, f"udpout:127.0.0.1:{src.address[1]}"


def test_the_key_is_the_passphrase_hashed_as_mavproxy_does_or_the_raw_bytes(tmp_path):
    from MAVProxy.modules.mavproxy_signing import SigningModule

    assert key_from_passphrase(PASSPHRASE) == SigningModule.passphrase_to_key(None, PASSPHRASE)
    for content in (PASSPHRASE, PASSPHRASE + "\n", PASSPHRASE + "\r\n"):
        assert load_signing_key(_key_file(tmp_path, content), "l")._secret == KEY
    raw = bytes(range(200, 232))
    assert load_signing_key(_key_file(tmp_path, raw), "l")._secret == raw


@pytest.mark.parametrize("content, why", [
    (None, "No such file"), (b"", "empty"), (b"\n\n", "empty"),
    (b"first-secret\nsecond-secret\n", "one line"),
    (bytes(range(128, 160)) + b"\xff", "33 bytes that are not text"),
    (b"x" * 5000, "longer than 4096 bytes"), ("dir", "not a regular file"),
    ("fifo", "not a regular file")])
def test_a_bad_key_file_is_one_line_naming_the_file_never_its_content(tmp_path, content, why):
    path = tmp_path / "signing.key"
    if content == "dir":
        path.mkdir()
    elif content == "fifo":
        os.mkfifo(path)
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError) as err:
        MavlinkSource("udpin:127.0.0.1:0", Collector(), {"signing_key_file": str(path)})
    text = str(err.value)
    assert why in text and str(path) in text and "\n" not in text
    assert "signing_key_file" in text and "udpin:127.0.0.1:0" in text
    if isinstance(content, bytes) and content.strip():
        assert content.decode(errors="replace").split()[0] not in text


def test_only_packets_signed_with_the_key_and_fresh_are_accepted_and_counted(tmp_path):
    src, got, target = _signed_link(tmp_path)
    now = signing_clock_now()
    good = MavlinkSender(target, system=7, signing_key=KEY)
    unsigned = MavlinkSender(target, system=7)
    wrong = MavlinkSender(target, system=7, signing_key=key_from_passphrase("guess"))
    stale = MavlinkSender(target, system=8, signing_key=KEY,
                          signing_timestamp=now - NEW_STREAM_BEHIND - 100_000)
    with src, good, unsigned, wrong, stale:
        good.send(_imu(1000, 0, 0))
        unsigned.send(_imu(2000, 0, 0))  # MAVLink 2, unsigned
        unsigned.send(_imu(2001, 0, 0), force_mavlink1=True)  # MAVLink 1 cannot be signed
        wrong.send(_imu(3000, 0, 0))  # an unknown key
        stale.send(_imu(4000, 0, 0))  # a new stream more than a minute behind
        early, late = good.pack(_imu(5000, 0, 0)), good.pack(_imu(6000, 0, 0))
        good.send_packets([late])
        good.send_packets([early])  # replayed: older than the stream's last time stamp
        radio = unsigned.pack(common.MAVLink_radio_status_message(200, 190, 90, 10, 12, 0, 0))
        unsigned.send_packets([radio])  # a SiK radio's own, unsigned: accepted
        good.send(_imu(7000, 0, 0))
        assert got.wait(lambda c: any(s.local_s == 7e-3 for s in c.of(ImuSample)))
    assert [s.local_s for s in got.of(ImuSample)] == [1e-3, 6e-3, 7e-3]
    expected = {"unsigned": 2, "bad_signature": 1, "stale_signature": 2}
    assert got.dropped() == expected
    assert {k: src.counts[k] for k in expected} == expected == dict(src.signatures.counts)
    assert src.messages["RADIO_STATUS"] == 1
    # the raw tlog holds what the link accepted, nothing else
    packets = [p for _, p in scan_tlog((tmp_path / "raw.tlog").read_bytes()).packets()]
    assert len(packets) == 4 and early not in packets and late in packets


def test_an_unsigned_link_still_takes_everything(tmp_path):
    got = Collector()
    src = MavlinkSource("udpin:127.0.0.1:0", got)
    with src.start(), MavlinkSender(f"udpout:127.0.0.1:{src.address[1]}",
                                    signing_key=KEY) as signed, \
            MavlinkSender(f"udpout:127.0.0.1:{src.address[1]}", system=2) as plain:
        signed.send(_imu(1, 0, 0))
        plain.send(_imu(2, 0, 0))
        assert got.wait(lambda c: len(c.of(ImuSample)) == 2)
    assert got.dropped() == {}


def test_the_key_shows_nowhere(tmp_path):
    src, got, target = _signed_link(tmp_path)
    with src, MavlinkSender(target, system=7, signing_key=KEY) as tx:
        tx.send(*[_imu(1000 + k, 0, 0) for k in range(20)])
        assert got.wait(lambda c: len(c.of(ImuSample)) == 20)
    shown = " ".join(map(repr, [src.options, src.signatures, src.signatures.key, vars(src),
                                got.records])) + str(src.signatures.key)
    for secret in (PASSPHRASE, KEY.hex(), repr(KEY)[2:-1]):
        assert secret not in shown
    assert KEY not in (tmp_path / "raw.tlog").read_bytes()
    with pytest.raises(TypeError):
        __import__("pickle").dumps(src.signatures.key)
