"""The import contracts of pyproject.toml ([tool.importlinter]) hold, and they can fail."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def lint_imports(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    exe = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")
    return subprocess.run([exe, "--no-cache", *args], cwd=cwd, capture_output=True, text=True)


def test_the_import_contracts_are_kept():
    result = lint_imports()
    assert result.returncode == 0, result.stdout + result.stderr
    assert "4 kept, 0 broken" in result.stdout


def test_a_reversed_import_breaks_them(tmp_path):
    """A copy of the package where the records import the command line: the layers
    contract and the cycle contract both fail, naming the import."""
    copy = tmp_path / "repo"
    shutil.copytree(ROOT / "redimu_gcs", copy / "redimu_gcs",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    bad = copy / "redimu_gcs" / "records" / "batch.py"
    bad.write_text(bad.read_text() + "\nfrom redimu_gcs.cli import arguments  # noqa\n")
    env_path = f"{copy}"
    result = subprocess.run(
        [shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports"),
         "--no-cache"], cwd=copy, capture_output=True, text=True,
        env={"PYTHONPATH": env_path, "PATH": str(Path(sys.executable).parent)})
    assert result.returncode != 0
    assert "redimu_gcs.records.batch -> redimu_gcs.cli.arguments" in result.stdout
