"""Live records from any links, aligned on GPS time, as one Recording for the estimators.

Records are taken in arrival order (the order a live pipeline sees them in; ties keep
the order given): a ClockBinding updates the Aligner, and every other record is mapped to
GPS time with the bindings that arrived before it. Records of a domain that is not bound
yet are held back, and mapped once it is, so a link's first samples are not put on the
host clock while its later ones are on GPS time. A domain that never gets a binding is
mapped through arrival time and named in `unbound`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from redimu_gcs.records.batch import (
    REFERENCE_NAMES,
    AttitudeSamples,
    GpsVelocities,
    ImuSamples,
    ReadStats,
    Recording,
    autopilot_events,
)
from redimu_gcs.records.stream import (
    AttitudeSample,
    AutopilotEvent,
    ClockBinding,
    Dropped,
    GpsVelocity,
    ImuSample,
    LinkStatus,
)
from redimu_gcs.timing.aligner import Aligner, AlignerStatus

DOMAIN = "gps"


@dataclass
class AlignedRecording:
    """The Recording (times in GPS s of the reference week) and what aligning it found."""

    recording: Recording
    status: AlignerStatus
    unbound: list[str]
    held_back: int
    dropped: Counter = field(default_factory=Counter)
    links: dict[str, list[LinkStatus]] = field(default_factory=dict)


def align_records(records, path: str = "live", imu_count: int | None = None,
                  gps_domain: str | None = None) -> AlignedRecording:
    """Align `records` (any iterable of live records) into a Recording.

    GPS fixes come from one receiver: `gps_domain`, or the domain that delivers the most
    fixes; fixes from other domains are counted in `dropped` as "<domain>:secondary_gps".
    """
    records = sorted(records, key=lambda r: r.arrival_s)  # stable: ties keep their order
    if gps_domain is None:
        per_domain = Counter(r.domain for r in records if isinstance(r, GpsVelocity))
        gps_domain = per_domain.most_common(1)[0][0] if per_domain else None
    aligner = Aligner()
    imu_rows, gps_rows, att_rows, event_rows = [], [], [], []
    other_rows: dict[str, list[tuple]] = {}
    shown = []  # the autopilot's other estimates and its events
    pending: dict[str, list] = {}
    dropped: Counter = Counter()
    links: dict[str, list[LinkStatus]] = {}
    held_back = 0

    def place(rec, t):
        if isinstance(rec, ImuSample):
            imu_rows.append((rec.imu, t, *rec.accel, *rec.gyro))
        elif isinstance(rec, GpsVelocity):
            sig = rec.ecef_sigma or (np.nan, np.nan, np.nan)
            gps_rows.append((t, *rec.vel_ned, rec.speed_acc, *sig, rec.lat_deg, rec.lon_deg,
                             rec.tow_s, rec.week))
        elif isinstance(rec, AutopilotEvent):
            event_rows.append((t, rec.text))
        elif rec.name in REFERENCE_NAMES:
            att_rows.append((t, *rec.euler))
        else:  # the autopilot's other estimates (AHRS2): shown, never scored
            other_rows.setdefault(rec.name, []).append((t, *rec.euler))

    for rec in records:
        if isinstance(rec, ClockBinding):
            aligner.add(rec)
            waiting = pending.pop(rec.domain, None)
            if waiting and aligner.model(rec.domain).bound:
                for r in waiting:
                    place(r, aligner.to_gps(rec.domain, r.local_s)[0])
            elif waiting:
                pending[rec.domain] = waiting
        elif isinstance(rec, AutopilotEvent) or (isinstance(rec, AttitudeSample)
                                                 and rec.name not in REFERENCE_NAMES):
            shown.append(rec)
        elif isinstance(rec, (ImuSample, GpsVelocity, AttitudeSample)):
            if isinstance(rec, GpsVelocity):
                if rec.domain != gps_domain:
                    dropped[f"{rec.domain}:secondary_gps"] += 1
                    continue
            t, bound = aligner.to_gps(rec.domain, rec.local_s)
            if bound:
                place(rec, t)
            else:
                pending.setdefault(rec.domain, []).append(rec)
                held_back += 1
        elif isinstance(rec, Dropped):
            dropped[f"{rec.link}:{rec.reason}"] += rec.count
        elif isinstance(rec, LinkStatus):
            links.setdefault(rec.link, []).append(rec)
    unbound = sorted(pending)
    for r in shown:  # for the view: placed with every binding (or host arrival) known
        t = aligner.shown_at(r.domain, r.local_s, r.arrival_s)
        place(r, r.arrival_s if t is None else t)
    for domain, waiting in pending.items():
        for r in waiting:
            place(r, aligner.to_gps(domain, r.local_s, r.arrival_s)[0])
    recording = _recording(path, imu_rows, gps_rows, att_rows, imu_count)
    recording = replace(recording, autopilot=tuple(
        AttitudeSamples(a[:, 0], a[:, 1:4], name, DOMAIN) for name, a in
        ((n, _by_time(np.array(r, dtype=float))) for n, r in other_rows.items())),
        events=autopilot_events(event_rows, DOMAIN))
    return AlignedRecording(recording, aligner.status(), unbound, held_back, dropped, links)


def _by_time(rows: np.ndarray) -> np.ndarray:
    return rows[np.argsort(rows[:, 0], kind="stable")]



def _recording(path, imu_rows, gps_rows, att_rows, imu_count) -> Recording:
    imu = np.array(imu_rows, dtype=float).reshape(-1, 8)
    finite = np.isfinite(imu).all(axis=1)  # as the tlog and .bin readers: dropped, counted
    imu = imu[finite]
    order = np.lexsort((imu[:, 0], imu[:, 1]))
    imu = imu[order]
    samples = ImuSamples(imu[:, 0].astype(np.int16), imu[:, 1], imu[:, 2:5], imu[:, 5:8],
                         DOMAIN)
    g = np.array(gps_rows, dtype=float).reshape(-1, 12)
    usable = np.isfinite(g[:, :3]).all(axis=1)  # time and horizontal velocity; vd may be NaN
    g = g[usable]
    g = g[np.argsort(g[:, 0], kind="stable")]
    gps = GpsVelocities(g[:, 0], g[:, 1:4], g[:, 4], g[:, 5:8], g[:, 8], g[:, 9], g[:, 10],
                        g[:, 11].astype(np.int32), DOMAIN)
    a = np.array(att_rows, dtype=float).reshape(-1, 4)
    a = a[np.argsort(a[:, 0], kind="stable")]
    reference = AttitudeSamples(a[:, 0], a[:, 1:4], "ATTITUDE", DOMAIN) if len(a) else None
    n = imu_count if imu_count is not None else (int(imu[:, 0].max()) + 1 if len(imu) else 0)
    stats = ReadStats(read=Counter(imu_sample=len(finite), gps_fix=len(g), attitude=len(a)),
                      skipped=+Counter(non_finite=int((~finite).sum()),
                                       non_finite_gps=int((~usable).sum())))
    return Recording(path, samples, gps, reference, stats, n)
