"""Where `live` writes each MAVLink link's raw tlog: under --out, never over a file."""

import os
import subprocess
import sys
import threading
from pathlib import Path

from redimu_gcs.cli.live import _links_with_tlogs
from redimu_gcs.drivers.mavlink.dialect import common
from redimu_gcs.drivers.mavlink.sender import MavlinkSender
from redimu_gcs.drivers.sim.link_emitter import free_udp_port
from redimu_gcs.pipeline.configuration import load_config

CONFIG = Path(__file__).resolve().parents[2] / "config"


def test_shipped_configs_put_raw_tlogs_under_out_with_the_runs_stamp(tmp_path):
    for name in ("hil-bench.yaml", "serial-board.yaml", "socketcan-imus.yaml"):
        links, renamed = _links_with_tlogs(load_config(CONFIG / name), tmp_path,
                                           "20261222-120000")
        tlogs = [Path(o["tlog"]) for url, o in links if url.startswith("mavlink:")]
        assert tlogs == [tmp_path / "live-20261222-120000-raw.tlog"], name
        assert renamed == []


def _live(config, out, cwd, port):
    """One `live` run of 2 s on `config`, fed MAVLink heartbeats on `port` meanwhile."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "redimu_gcs", "live", "--config", str(config), "--out",
         str(out), "--duration", "2", "--headless"], cwd=cwd, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    done = threading.Event()

    def feed():
        sender = MavlinkSender(f"udpout:127.0.0.1:{port}")
        while not done.wait(0.05):
            sender.send(common.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3))
        sender.close()

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        out_text, err = proc.communicate(timeout=120)
    finally:
        done.set()
        feeder.join(5)
    assert "Traceback" not in err, err
    return out_text


def test_a_relative_tlog_option_goes_under_out_and_never_over_a_file(tmp_path):
    port = free_udp_port()
    config = tmp_path / "bench.yaml"
    config.write_text(f"extends: default\nlinks:\n  - url: mavlink:udpin:127.0.0.1:{port}\n"
                      "    tlog: bench.tlog\n")
    out, cwd = tmp_path / "rec", tmp_path / "cwd"
    out.mkdir()
    cwd.mkdir()
    (out / "bench.tlog").write_bytes(b"an earlier run")
    first = _live(config, out, cwd, port)
    second = _live(config, out, cwd, port)
    assert (out / "bench.tlog").read_bytes() == b"an earlier run"
    assert f"tlog {out / 'bench.tlog'} exists; writing {out / 'bench-2.tlog'}" in first
    assert f"tlog {out / 'bench.tlog'} exists; writing {out / 'bench-3.tlog'}" in second
    for name in ("bench-2.tlog", "bench-3.tlog"):  # each run's own packets
        assert (out / name).stat().st_size > 0, name
    assert list(cwd.iterdir()) == []
