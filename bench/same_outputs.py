"""The user-visible outputs of this tree against another commit's: byte for byte.

    .venv/bin/python bench/same_outputs.py --against a6aa33c [--skip-demo]

Builds the other commit into a temporary folder (git worktree, then a plain install of its
package with no dependencies, run with this venv's libraries), then runs in both:
- `replay ../shared/data/log171.bin --export` (the default estimators: no fault detection);
- the batch path's fault detection: `replay` of log171 and of a simulated 4-IMU flight with a
  bias, a stuck IMU, a dropout and a noise burst (written once, by this tree's `sim`), with
  fault-tolerant estimators, `--events` and `--export`;
- `demo --out DIR`: the live path (the live CSV and the events CSV).
and compares the files byte for byte. Prints one line per file; exits 1 on any difference.
The demo runs over real links in real time, and its live CSV can differ between two runs of
the same commit: when it differs, the other commit's demo runs again, and the line says
whether that commit agrees with itself. This tree's demo recording (.rrd) is then replayed
through both trees' live path (`replay demo-seed0.rrd --export`), which leaves the links'
timing out: that file must be the same.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOG171 = ROOT.parent / "shared" / "data" / "log171.bin"
FAULTS = ("bias:imu=2,start=20,axis=3,size=0.035", "stuck:imu=1,start=40,duration=5",
          "dropout:imu=4,start=55,duration=2", "noise:imu=3,start=65,duration=8,factor=10")
FDI_ESTIMATORS = "imu1,m1f,m2f,m3f"


def install(ref: str, into: Path) -> Path:
    """The package of commit `ref`, installed (no dependencies) under `into`/site."""
    tree = into / "tree"
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), ref], cwd=ROOT, check=True,
                   capture_output=True)
    site = into / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--target", str(site), str(tree)], check=True)
    return site


def _cli(python_path: Path | None, out: Path, *args) -> None:
    env = dict(os.environ)
    if python_path is not None:
        env["PYTHONPATH"] = str(python_path)
    # not in the repository: the other commit's package must win the import
    subprocess.run([sys.executable, "-m", "redimu_gcs", *map(str, args)], env=env, cwd=out,
                   check=True, stdout=subprocess.DEVNULL)


def run(python_path: Path | None, flight: Path, out: Path) -> list[Path]:
    """The replays' files under `out`, from the package at python_path (None: this tree)."""
    out.mkdir(parents=True)
    _cli(python_path, out, "replay", LOG171, "--export", out / "log171.csv")
    files = [out / "log171.csv"]
    for name, path in (("log171-fdi", LOG171), ("faulty-flight", flight)):
        _cli(python_path, out, "replay", path, "--estimators", FDI_ESTIMATORS, "--headless",
             "--events", out / f"{name}-events.csv", "--export", out / f"{name}.csv")
        files += [out / f"{name}-events.csv", out / f"{name}.csv"]
    return files


def demo(python_path: Path | None, out: Path) -> list[Path]:
    out.mkdir(parents=True)
    _cli(python_path, out, "demo", "--out", out)
    return [out / "demo-seed0-live.csv", out / "demo-seed0-events.csv"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the commit to compare with")
    parser.add_argument("--skip-demo", action="store_true", help="only the replays")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="same-outputs-") as tmp:
        tmp = Path(tmp)
        flight = tmp / "faulty-flight.tlog"
        _cli(None, tmp, "sim", "--tlog", flight, "--duration", 90, "--imus", 4, "--seed", 3,
             *[a for f in FAULTS for a in ("--fault", f)])
        try:
            site = install(args.against, tmp / "ref")
            pairs = list(zip(run(None, flight, tmp / "ours"), run(site, flight, tmp / "theirs")))
            if not args.skip_demo:
                pairs += [(a, b, tmp / "theirs-again")
                          for a, b in zip(demo(None, tmp / "ours" / "demo"),
                                          demo(site, tmp / "theirs" / "demo"))]
                # one live recording through both trees' live path: timing left out
                rrd = tmp / "ours" / "demo" / "demo-seed0.rrd"
                for name, where in (("ours", None), ("theirs", site)):
                    _cli(where, tmp / name, "replay", rrd, "--export",
                         tmp / name / "demo-rrd-replay.csv")
                pairs.append((tmp / "ours" / "demo-rrd-replay.csv",
                              tmp / "theirs" / "demo-rrd-replay.csv"))
            differ = 0
            for a, b, *again in pairs:
                same = filecmp.cmp(a, b, shallow=False)
                differ += not same
                note = ""
                if not same and again:
                    if not again[0].exists():
                        demo(site, again[0])
                    agrees = filecmp.cmp(b, again[0] / b.name, shallow=False)
                    note = (f"; {args.against} run again gives "
                            f"{'the same file' if agrees else 'another file: the demo varies'}")
                print(f"{'same' if same else 'DIFFERENT'}  {a.name}  ({a.stat().st_size} "
                      f"bytes here, {b.stat().st_size} at {args.against}{note})")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "ref" / "tree")],
                           cwd=ROOT, capture_output=True)
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
