"""live's status panel on a terminal (cli/progress.py rewrites it in place): each link, each
IMU's fault-detection state and reason, the primary estimator's attitude, the latency and
the counters of a LiveRun (pipeline/assembly.py), coloured by state."""

from __future__ import annotations

import time

from rich.console import Group
from rich.table import Table
from rich.text import Text

from redimu_gcs.pipeline.assembly import LiveRun

LINK_STYLES = {"up": "green", "back": "yellow", "lost": "bold red", "waiting": "dim"}
HEALTH_STYLES = {"healthy": "green", "suspect": "yellow", "faulty": "bold red",
                 "stale": "magenta", "missing": "dim"}


def status_panel(run: LiveRun) -> Group:
    """The panel for `run` now."""
    now = time.monotonic()
    h = run.pipe.health
    head = "  ".join(filter(None, [f"{now - run.started_s:.1f} s", f"{h.epochs} epochs",
                                   f"latency {run.latency_text()}", f"queue {h.queue_depth}",
                                   run.delay_text()]))
    rows = Table.grid(padding=(0, 2))
    rows.add_column(no_wrap=True)
    rows.add_column(no_wrap=True)
    rows.add_column(no_wrap=True, overflow="ellipsis")  # a long reason: cut at the edge
    for name, st in sorted(run.monitor.links.items()):
        shown = st.shown(now)
        rows.add_row(f"link {name}", Text(shown, style=LINK_STYLES.get(shown, "")),
                     f"{st.rate_hz:.0f}/s" + (f", lost {st.losses}x" if st.losses else ""))
    if not run.monitor.links:
        rows.add_row("links", Text("no link status yet", style="dim"), "")
    config = run.pipe.estimator.config
    health = run.imu_health()
    for k, state, reason in health:
        rows.add_row(config.imu_label(k),
                     Text(state, style=HEALTH_STYLES.get(state, "")), reason)
    if not health:
        rows.add_row("IMUs", Text("no epoch yet", style="dim"), "")
    attitude = run.primary_attitude_deg()
    shown = "-" if attitude is None else "roll {:+.1f}  pitch {:+.1f}  yaw {:+.1f} deg".format(
        *attitude)
    skipped, link_drops = run.viewer_skipped, sum(run.monitor.dropped.values())
    counts = (f"dropped {h.dropped_records} records, viewer skipped {skipped} epochs, "
              f"links dropped {link_drops}, refused {h.refused_records}")
    return Group(Text(head, style="bold"), rows, Text(f"{run.primary} attitude  {shown}"),
                 Text(counts, style="dim"),
                 *(Text(alert, style="bold red") for alert in run.alerts()))
