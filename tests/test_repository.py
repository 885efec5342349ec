"""The repository keeps its promises: lint clean, README commands match CI."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def readme_commands():
    text = (ROOT / "README.md").read_text().splitlines()
    start = text.index("```sh")
    end = text.index("```", start + 1)
    return [line for line in text[start + 1:end] if line.strip()]


def test_readme_starts_with_two_setup_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert lines[0].startswith("# ")
    assert lines[2] == "```sh"
    commands = readme_commands()
    assert len(commands) == 2
    assert commands[0].endswith("redimu-gcs demo")
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert readme_commands()[1] in ci


def test_ruff_is_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    result = subprocess.run([ruff, "check", str(ROOT)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
