"""A simulated flight as the live path receives it: written as a tlog and read back through
the replay source, records in arrival order."""

from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
from redimu_gcs.drivers.source import open_source


def replayed_records(flight, path, timeout_s: float = 120.0) -> list:
    """The records of `flight` (simulate_flight's), its tlog written to `path`."""
    write_flight_tlog(flight, path)
    got = []
    src = open_source(f"replay:{path}", got.extend)
    src.start()
    assert src.wait(timeout_s)
    src.close()
    return got
