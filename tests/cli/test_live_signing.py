"""`live` on a signed MAVLink link, as an operator runs it: the configuration names a key
file; what is unsigned or signed with another key is counted in the summary, and the key
(its passphrase, its bytes, their hex) is nowhere in the output, the .rrd or the raw tlog."""

import subprocess
import sys
import time

from rerun.chunk import RrdReader

from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.drivers.mavlink.signing import key_from_passphrase
from redimu_gcs.drivers.sim.link_emitter import free_udp_port
from tests.cli.test_live_command import ENV, Lines
from tests.drivers.mavlink.test_mavlink_link import _imu
from tests.drivers.mavlink.test_mavlink_signing import KEY, PASSPHRASE, _key_file


def test_live_counts_what_the_key_refuses_and_shows_the_key_nowhere(tmp_path):
    port = free_udp_port()
    config = tmp_path / "signed.yaml"
    config.write_text(f"extends: default\nlinks:\n  - url: mavlink:udpin:127.0.0.1:{port}\n"
                      f"    signing_key_file: {_key_file(tmp_path)}\n")
    live = subprocess.Popen([sys.executable, "-m", "redimu_gcs", "live", "--config", config,
                             "--out", tmp_path / "rec", "--duration", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    lines = Lines(live)
    lines.wait_for(r"^  recording ")
    target = f"udpout:127.0.0.1:{port}"
    with MavlinkSender(target, system=5, signing_key=KEY) as good, \
            MavlinkSender(target, system=5) as unsigned, \
            MavlinkSender(target, system=5, signing_key=key_from_passphrase("x")) as wrong:
        for k in range(50):
            good.send(_imu(1000 * (k + 1), 0, 0))
            unsigned.send(_imu(1000 * (k + 1) + 1, 0, 1))
            wrong.send(_imu(1000 * (k + 1) + 2, 0, 2))
            time.sleep(0.01)
    live.wait(60)
    lines.join()
    out, err = lines.text(), live.stderr.read()
    assert "mavlink:udpin" in out and "Traceback" not in err
    assert "dropped 50 unsigned" in out and "dropped 50 bad_signature" in out, out
    assert "links dropped 100" in out, out
    files = list((tmp_path / "rec").iterdir())
    assert {f.suffix for f in files} == {".rrd", ".tlog"}
    recorded = " ".join(str(c.to_record_batch()) for f in files if f.suffix == ".rrd"
                        for c in RrdReader(f).stream().to_chunks())
    assert "bad_signature" in recorded  # the drops are recorded, as /raw/dropped
    for text in (out, err, recorded):
        assert PASSPHRASE not in text and KEY.hex() not in text
    for f in files:
        assert PASSPHRASE.encode() not in f.read_bytes() and KEY not in f.read_bytes()
