"""Two `sim` processes sending to one `live` UDP port: the cause is named once, on the
console and in the recording, and the estimation goes on."""

import os
import re
import subprocess
import sys
import time

from redimu_gcs.drivers.logs.rrd_reader import read_raw_records
from redimu_gcs.drivers.sim.link_emitter import free_udp_port
from redimu_gcs.records.stream import LinkNotice

ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def _start(*args):
    return subprocess.Popen([sys.executable, "-m", "redimu_gcs", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def test_two_sims_on_one_port_are_named_once_and_estimation_goes_on(tmp_path):
    port = free_udp_port()
    link = f"mavlink:udpin:127.0.0.1:{port}"
    live = _start("live", "--link", link, "--out", tmp_path, "--duration", "30", "--headless")
    sims = []
    try:
        for seed in (1, 2):
            time.sleep(2.0)  # not in step: the second one's packets are no copies
            sims.append(_start("sim", "--mavlink", f"udpout:127.0.0.1:{port}", "--duration",
                               "60", "--speed", "4", "--seed", seed))
        out, err = live.communicate(timeout=240)
    finally:
        for proc in (live, *sims):
            proc.kill()
            proc.wait(60)
    named = [ln for ln in out.splitlines() if "two senders (" in ln]
    pattern = (rf"  {re.escape(link)}: two senders \(sysid 1 compid 1 from "
               r"127\.0\.0\.1:(\d+) and 127\.0\.0\.1:(\d+)\)")
    # said once as it was found, and again in the summary after the run, with the count
    assert len(named) == 2 and re.fullmatch(pattern, named[0]), out
    counted = re.fullmatch(pattern + r"; its sequence stepped back (\d+) times \(every "
                           r"packet kept\)", named[1])
    assert counted and counted.groups()[:2] == re.fullmatch(pattern, named[0]).groups()
    assert int(counted.group(3)) > 100, named[1]
    status = [ln for ln in out.splitlines() if re.search(r"^ +[\d.]+ s  ", ln)]
    assert any(f"{link} up" in ln and ", two senders;" in ln for ln in status), status[-3:]
    epochs = int(re.search(r": (\d+) epochs;", out.split("live: stopped")[1]).group(1))
    assert epochs > 1000, out  # the estimation went on
    # the clock events the two interleaved clocks cause: counted, one summary line a kind
    clock_lines = [ln for ln in out.splitlines()
                   if re.search(r"the sender's clock (restarted|jumped|GPS)", ln)]
    assert 1 <= len(clock_lines) <= 3, clock_lines[:5]
    (rrd,) = tmp_path.glob("live-*.rrd")
    notices = [r for r in read_raw_records(rrd) if isinstance(r, LinkNotice)]
    assert [n.text for n in notices] == [named[0].strip()]
