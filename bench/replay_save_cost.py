"""What `replay --save FILE.rrd` costs: replay with --save against the same replay without it,
measured in the same run, on a simulated 4-IMU tlog and on an .rrd of its raw records.

    .venv/bin/python bench/replay_save_cost.py [--seconds 300] [--repeats 5] [--inputs tlog,rrd]

Both replays run in this process (imports paid once), alternating, `--repeats` times each;
the medians and their ratio are printed per input. Target: the ratio at most 1.5.

--save also turns the fault detection on (the saved view shows it), which a tlog's replay
otherwise leaves off; `replay --events FILE` runs it without saving, so the tlog line also
gives that third figure, splitting --save's cost into the fault detection and the view.
"""

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

from redimu_gcs.cli.main import main as cli
from redimu_gcs.drivers.sim.flight import simulate_flight
from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source
from redimu_gcs.sinks.rrd_recorder import RawRecorder


def record_rrd(tlog: Path, rrd: Path) -> None:
    """The tlog's raw records, as the live path reads them, into an .rrd (a live run's)."""
    recorder = RawRecorder.to_file(rrd)
    source = open_source(f"replay:{tlog}", recorder.record)
    source.start()
    source.wait()
    source.close()
    recorder.close()
    if source.error is not None:
        raise source.error


def replay_s(*args: str) -> float:
    out = io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(out):
        code = cli(["replay", *args])
    elapsed = time.perf_counter() - t
    if code != 0:
        sys.exit(f"replay {' '.join(args)} failed ({code}):\n{out.getvalue()}")
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=300.0, help="flight length, s")
    ap.add_argument("--repeats", type=int, default=5, help="runs of each replay")
    ap.add_argument("--inputs", default="tlog,rrd", help="which inputs (default: tlog,rrd)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="redimu-bench-") as tmp:
        folder = Path(tmp)
        tlog, rrd = folder / "flight.tlog", folder / "flight.rrd"
        write_flight_tlog(simulate_flight(seed=0, duration_s=args.seconds), tlog)
        record_rrd(tlog, rrd)
        print(f"{args.seconds:g} s simulated flight, 4 IMUs: tlog {tlog.stat().st_size / 1e6:.1f} "
              f"MB, rrd {rrd.stat().st_size / 1e6:.1f} MB; {args.repeats} runs each, medians")
        inputs = [(n, p) for n, p in (("tlog", tlog), ("rrd", rrd))
                  if n in args.inputs.split(",")]
        replay_s(str(inputs[0][1]))  # warm up: imports, the MAVLink dialect, file cache
        ratios = {}
        for name, path in inputs:
            plain, saved, fdi = [], [], []
            for i in range(args.repeats):
                plain.append(replay_s(str(path)))
                saved.append(replay_s(str(path), "--save", str(folder / f"saved-{i}.rrd")))
                if name == "tlog":
                    fdi.append(replay_s(str(path), "--events", str(folder / "events.csv")))
            a, b = statistics.median(plain), statistics.median(saved)
            ratios[name] = b / a
            size = (folder / "saved-0.rrd").stat().st_size / 1e6
            print(f"  {name}: replay {a:6.2f} s, replay --save {b:6.2f} s ({size:.1f} MB): "
                  f"ratio x{b / a:.2f}  (runs: {', '.join(f'{v:.2f}' for v in plain)} / "
                  f"{', '.join(f'{v:.2f}' for v in saved)})")
            if fdi:
                c = statistics.median(fdi)
                print(f"        with the fault detection, no --save (--events): {c:6.2f} s, "
                      f"x{c / a:.2f} of replay; --save against it x{b / c:.2f}")
        worst = max(ratios.values())
        print(f"replay --save / replay: worst x{worst:.2f} (target <= 1.5): "
              f"{'ok' if worst <= 1.5 else 'OVER'}")


if __name__ == "__main__":
    main()
