"""Tests write only to temporary folders: the generated MAVLink dialect and Rerun's
files go under a session temp dir instead of the user's home. `records`: the live records
of a simulated 48 s flight, as a replayed tlog gives them (a module may define its own).
`demo_run`: the README's demo, run once (a 48 s flight at 2x real time) for the tests of
its run and of its recording (both realtime: one worker).

The suite runs in worker processes (pytest-xdist, `-n 3 --dist loadgroup` in addopts).
Tests marked `realtime` check timing on the wall clock: they all go to one worker, one at
a time (xdist group "realtime"), so that two of them never share the machine, and they
come first, being the longest unit. The other workers run at a lower CPU priority
(nice BACKGROUND_NICE), so that their number-crunching takes the cores the real-time
tests leave idle and never the time those tests measure. Every other module is one unit,
so that its module-scoped fixtures (a flight, a tlog, 20 seeded flights) are built once,
not once per worker."""

import os
import tempfile

import pytest

_HOME = tempfile.mkdtemp(prefix="redimu-tests-")
for var in ("XDG_CACHE_HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME"):
    os.environ[var] = os.path.join(_HOME, var.lower())


BACKGROUND_NICE = 10
LONGEST_MODULES = {"tests/pipeline/test_fusion_beats_single.py"}
"""Modules (one unit each) that take the longest: started first, so no worker is left
running one alone at the end (20 flights of 150 s: about a minute)."""


def pytest_runtest_setup(item):
    """A worker that has no real-time test left to run lowers its CPU priority, for good
    (the realtime group runs first on its worker, so it never runs after this)."""
    if os.environ.get("PYTEST_XDIST_WORKER") and item.get_closest_marker("realtime") is None:
        if os.getpriority(os.PRIO_PROCESS, 0) < BACKGROUND_NICE:
            os.setpriority(os.PRIO_PROCESS, 0, BACKGROUND_NICE)


def pytest_collection_modifyitems(items):
    realtime = [item for item in items if item.get_closest_marker("realtime") is not None]
    is_realtime = set(realtime)
    for item in items:
        group = "realtime" if item in is_realtime else item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(group))
    rest = [item for item in items if item not in is_realtime]
    rest.sort(key=lambda item: item.nodeid.split("::")[0] not in LONGEST_MODULES)  # stable
    items[:] = realtime + rest


@pytest.fixture(scope="session")
def records(tmp_path_factory):
    """Shared by every module that does not define its own: no test changes the list."""
    from redimu_gcs.drivers.sim.flight import simulate_flight
    from tests.replayed import replayed_records

    return replayed_records(simulate_flight(seed=5, duration_s=48.0),
                            tmp_path_factory.mktemp("flight") / "f.tlog", 60)


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """(OUT folder, the finished `redimu-gcs demo --out OUT --duration 48 --speed 2`)."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("demo") / "rec"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    done = subprocess.run([sys.executable, "-m", "redimu_gcs", "demo", "--out", str(out),
                           "--duration", "48", "--speed", "2"],
                          capture_output=True, text=True, timeout=300, env=env)
    return out, done
