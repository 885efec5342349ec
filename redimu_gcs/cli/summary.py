"""What the console says about a recording, a run and its fault detection."""

from __future__ import annotations

import numpy as np

from redimu_gcs.estimation.run import EstimateRun
from redimu_gcs.pipeline.record_guard import GUARD_REASONS
from redimu_gcs.records.batch import Recording
from redimu_gcs.sinks.events import event_rows, format_event, write_events
from redimu_gcs.sinks.view_clock import ViewClock


def recording_summary(rec: Recording) -> str:
    st = rec.stats
    t = rec.imu.time_s
    per_imu = ", ".join(f"IMU{k + 1} {int(np.sum(rec.imu.imu == k))}" for k in range(rec.imu_count))
    skipped = ", ".join(f"{n} {r}" for r, n in sorted(st.skipped.items())) or "none"
    if st.skipped_bytes:
        skipped += f"; {st.skipped_bytes} bytes in no valid record"
    span = f"{t[0]:.2f} s to {t[-1]:.2f} s ({t[-1] - t[0]:.1f} s)" if len(t) else "empty"
    ref = (f"{rec.reference.name} ({len(rec.reference)} rows)"
           if rec.reference is not None and len(rec.reference) else "none")
    return "\n".join([
        f"{rec.path}",
        f"  messages read {st.total_read}, skipped {st.total_skipped} ({skipped})",
        f"  samples per IMU: {per_imu}",
        f"  GPS fixes: {len(rec.gps)}; attitude reference: {ref}",
        f"  time span: {span} on the {rec.imu.domain} clock",
    ])


def run_summary(run: EstimateRun) -> str:
    lines = [f"  epochs: {len(run.epochs)} at {1 / run.epochs.dt:g} Hz; GPS updates: "
             f"{run.gps_used}{'' if run.use_gps else ' (dead reckoning)'}",
             f"  initial roll/pitch {run.init.attitude_source}; yaw {run.init.yaw_source}; "
             f"velocity {run.init.velocity_source}",
             "  time_s in the export: " + ("GPS time of week" if run.clock.bound
                                           else "source clock (no GPS time in the recording)")]
    lines += [f"  refused {n} IMU samples: {GUARD_REASONS[reason]}"
              for reason, n in sorted(run.refused.items())]
    delay = run.gps_delay
    if delay is not None:
        lines.append(f"  GPS delay measured from the flight: {delay.delay_s:.3f} s, 1-sigma "
                     f"{delay.sigma_s:.3f} s ({delay.pairs} fix pairs); the filters used "
                     f"{run.configured_delay_s:g} s (gps.delay_s)")
    for k, got in sorted(run.imu_offsets.items()):
        if not got.significant:
            continue
        how = ("taken out: a clock of its own (imu_time_offsets)" if k in run.offsets_applied
               else "not taken out (imu_time_offsets: auto takes out 20 ms or more, measure "
               "every offset)")
        lines.append(f"  IMU {k + 1}'s time stamps are {1000 * got.offset_s:+.1f} ms (1-sigma "
                     f"{1000 * got.sigma_s:.1f} ms) off IMU 1's, measured from the rates; {how}")
    if run.gaps:
        shown = ", ".join(f"{b - a:.1f} s from {a:.1f} s" for a, b in run.gaps[:5])
        more = f" and {len(run.gaps) - 5} more" if len(run.gaps) > 5 else ""
        lines.append(f"  logging gaps: {len(run.gaps)} ({shown}{more}, source clock): no "
                     "epochs in them; every filter started afresh after each")
    return "\n".join(lines)


MAX_EVENT_LINES = 40


def report_health(time_s, events, path: str | None = None, say=print,
                  clock: ViewClock | None = None) -> None:
    """Print the fault detection's state changes (the first MAX_EVENT_LINES; an IMU's
    first `healthy` is not news) at the epochs' GPS times time_s, on `clock` (default:
    from the first epoch), and write them all to `path` (--events)."""
    clock = clock or ViewClock(time_s[0] if len(time_s) else float("nan"))

    started: set[int] = set()
    news = []
    for e, imu, state, reason in events:
        if imu not in started:
            if state == "suspect" and reason.startswith("first samples"):
                continue
            started.add(imu)
            if state == "healthy":
                continue
        news.append((e, imu, state, reason))
    faulty = sorted({imu + 1 for _, imu, state, _ in events if state == "faulty"})
    say(f"  fault detection: {len(news)} state changes"
        + (f"; isolated IMU {', '.join(map(str, faulty))}" if faulty else "; nobody isolated"))
    for e, imu, state, reason in news[:MAX_EVENT_LINES]:
        say(format_event(clock.label(time_s[e]), imu, state, reason))
    if len(news) > MAX_EVENT_LINES:
        say(f"  ... {len(news) - MAX_EVENT_LINES} more" + (f" in {path}" if path else
                                                            " (--events FILE writes them all)"))
    if path:
        rows = write_events(path, event_rows(time_s, events))
        say(f"  wrote {rows} events to {path}")


