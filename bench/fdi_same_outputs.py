"""The fault detection's user-visible outputs against another commit's, byte for byte.

    .venv/bin/python bench/fdi_same_outputs.py --against 2929eaa

same_outputs.py's `replay log171.bin --export` runs no fault detection (the default
estimators are not fault-tolerant). This runs it, in both trees (the other one built as
same_outputs.py builds it): `replay ../shared/data/log171.bin` and `replay` of a simulated
4-IMU flight with a bias, a stuck IMU, a dropout and a noise burst (written once, by this
tree's `sim`), each with the fault-tolerant estimators, `--events` and `--export`: the
batch path. (The live path's outputs are the demo's, in same_outputs.py.)
Prints one line per file; exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from same_outputs import LOG171, ROOT, install

FAULTS = ("bias:imu=2,start=20,axis=3,size=0.035", "stuck:imu=1,start=40,duration=5",
          "dropout:imu=4,start=55,duration=2", "noise:imu=3,start=65,duration=8,factor=10")
ESTIMATORS = "imu1,m1f,m2f,m3f"


def run(python_path: Path | None, flight: Path, out: Path) -> list[Path]:
    env = dict(os.environ)
    if python_path is not None:
        env["PYTHONPATH"] = str(python_path)
    out.mkdir(parents=True)
    cli = [sys.executable, "-m", "redimu_gcs", "replay"]
    files = []
    for name, path in (("log171", LOG171), ("flight", flight)):
        events, export = out / f"{name}-events.csv", out / f"{name}.csv"
        # not the repository: the other commit's package must win the import
        subprocess.run([*cli, str(path), "--estimators", ESTIMATORS, "--events", str(events),
                        "--export", str(export), "--headless"], env=env, cwd=out, check=True,
                       stdout=subprocess.DEVNULL)
        files += [events, export]
    return files


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the commit to compare with")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="fdi-same-outputs-") as tmp:
        tmp = Path(tmp)
        flight = tmp / "flight.tlog"
        faults = [a for f in FAULTS for a in ("--fault", f)]
        subprocess.run([sys.executable, "-m", "redimu_gcs", "sim", "--tlog", str(flight),
                        "--duration", "90", "--imus", "4", "--seed", "3", *faults],
                       cwd=tmp, check=True, stdout=subprocess.DEVNULL)
        try:
            site = install(args.against, tmp / "ref")
            theirs = run(site, flight, tmp / "theirs")
            ours = run(None, flight, tmp / "ours")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "ref" / "tree")],
                           cwd=ROOT, capture_output=True)
        differ = 0
        for a, b in zip(ours, theirs):
            same = filecmp.cmp(a, b, shallow=False)
            differ += not same
            lines = len(a.read_text().splitlines())
            print(f"{'same' if same else 'DIFFERENT'}  {a.name}  ({lines} lines here, "
                  f"{b.stat().st_size} bytes at {args.against})")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
