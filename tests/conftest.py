"""Tests write only to temporary folders: the generated MAVLink dialect and Rerun's
files go under a session temp dir instead of the user's home. `records`: the live records
of a simulated 48 s flight, as a replayed tlog gives them (a module may define its own)."""

import os
import tempfile

import pytest

_HOME = tempfile.mkdtemp(prefix="redimu-tests-")
for var in ("XDG_CACHE_HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME"):
    os.environ[var] = os.path.join(_HOME, var.lower())


@pytest.fixture(scope="session")
def records(tmp_path_factory):
    """Shared by every module that does not define its own: no test changes the list."""
    from redimu_gcs.drivers.sim.flight import simulate_flight
    from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
    from redimu_gcs.drivers.source import open_source

    path = tmp_path_factory.mktemp("flight") / "f.tlog"
    write_flight_tlog(simulate_flight(seed=5, duration_s=48.0), path)
    got = []
    src = open_source(f"replay:{path}", got.extend)
    src.start()
    assert src.wait(60)
    src.close()
    return got
