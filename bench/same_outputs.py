"""The user-visible outputs of this tree against another commit's: byte for byte.

    .venv/bin/python bench/same_outputs.py --against a6aa33c [--skip-demo]

Builds the other commit into a temporary folder (git worktree, then a plain install of its
package with no dependencies, run with this venv's libraries), then runs in both:
`replay ../shared/data/log171.bin --export` and `demo --out DIR` (the live CSV and the
events CSV), and compares the files byte for byte. Prints one line per file; exits 1 on any
difference. A restructuring that changes no behaviour keeps every line `same`.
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


def install(ref: str, into: Path) -> Path:
    """The package of commit `ref`, installed (no dependencies) under `into`/site."""
    tree = into / "tree"
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), ref], cwd=ROOT, check=True,
                   capture_output=True)
    site = into / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--target", str(site), str(tree)], check=True)
    return site


def run(python_path: Path | None, out: Path, demo: bool) -> list[Path]:
    env = dict(os.environ)
    if python_path is not None:
        env["PYTHONPATH"] = str(python_path)
    out.mkdir(parents=True)
    cli = [sys.executable, "-m", "redimu_gcs"]
    cwd = out  # not the repository: the other commit's package must win the import
    subprocess.run([*cli, "replay", str(LOG171), "--export", str(out / "log171.csv")],
                   env=env, cwd=cwd, check=True, stdout=subprocess.DEVNULL)
    files = [out / "log171.csv"]
    if demo:
        subprocess.run([*cli, "demo", "--out", str(out / "demo")], env=env, cwd=cwd,
                       check=True, stdout=subprocess.DEVNULL)
        files += [out / "demo" / "demo-seed0-live.csv", out / "demo" / "demo-seed0-events.csv"]
    return files


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the commit to compare with")
    parser.add_argument("--skip-demo", action="store_true", help="only the log171 replay")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="same-outputs-") as tmp:
        tmp = Path(tmp)
        try:
            site = install(args.against, tmp / "ref")
            theirs = run(site, tmp / "theirs", not args.skip_demo)
            ours = run(None, tmp / "ours", not args.skip_demo)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "ref" / "tree")],
                           cwd=ROOT, capture_output=True)
        differ = 0
        for a, b in zip(ours, theirs):
            same = filecmp.cmp(a, b, shallow=False)
            differ += not same
            print(f"{'same' if same else 'DIFFERENT'}  {a.name}  ({a.stat().st_size} bytes here, "
                  f"{b.stat().st_size} at {args.against})")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
