"""MAVLink packets of one live link to live records (redimu_gcs.records.stream).

Works on a whole framed batch at once: one numpy decode per message type, then one
record per message. Which messages become what:
    HIGHRES_IMU, RAW_IMU (id), SCALED_IMU/2/3 (sender IMU 0/1/2) -> ImuSample
    GPS_INPUT, HIL_GPS, GPS_RAW_INT (horizontal only)             -> GpsVelocity
    GPS_INPUT with GPS week and ms of week                         -> ClockBinding "gps_time"
    ATTITUDE                                                       -> AttitudeSample "ATTITUDE"
    AHRS2 (ArduPilot's second AHRS)                                -> AttitudeSample "AHRS2"
    EKF_STATUS_REPORT (when its flags change), STATUSTEXT about an
    EKF, the AHRS, a lane or a primary (messages.LANE_TEXT)        -> AutopilotEvent
    PPS_EDGE (drivers/mavlink/redimu.xml)                                  -> ClockBinding "pps"
Other valid messages are not records (the raw tlog keeps them). Units and frames as in
drivers/mavlink/messages.py.

Two mappers, the same records bit for bit (tests/drivers/mavlink/test_mavlink_packets.py):
- a batch of up to PER_PACKET_MAX packets (a live link's usual read) is mapped packet by
  packet in plain Python (packet_mapping.py): there it is many times faster than numpy's
  fixed cost per message type;
- a larger batch (a burst of up to SLICE_CHUNKS datagrams, the tlog replay source's
  chunks), and any batch holding a GPS_RAW_INT, is mapped here with numpy: on a burst
  numpy is about twice as fast, and GPS_RAW_INT's cosine and sine must be numpy's.
Both figures: bench/latency_floor.py --twins.

Clock domains: "mavlink:SYSID" per sender (options clock_domain="component":
"mavlink:SYSID.COMPID"); a message whose own time stamp is 0 is put on
"<domain>:arrival" with local_s = its arrival time, as is every AHRS2, EKF_STATUS_REPORT
and STATUSTEXT (they have no time field); a PPS_EDGE with source k > 0 binds
"<domain>:clockK".
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping

import numpy as np

from redimu_gcs.drivers.mavlink.framing import MSGID
from redimu_gcs.drivers.mavlink.messages import (
    GPS_2D_FIX,
    GPS_3D_FIX,
    GPS_FIELDS,
    GPS_MESSAGES,
    IMU_MESSAGES,
    WEEK_S,
    ekf_status_text,
    gps_velocity,
    imu_instance,
    imu_si,
    own_time,
    status_text,
)
from redimu_gcs.drivers.mavlink.packet_mapping import packet_records
from redimu_gcs.drivers.mavlink.stream_framing import FramedBatch
from redimu_gcs.records.batch import InputError
from redimu_gcs.records.stream import (
    AttitudeSample,
    AutopilotEvent,
    ClockBinding,
    GpsVelocity,
    ImuSample,
    LiveRecord,
)

PER_PACKET_MAX = 512
"""Batches of up to this many packets are mapped packet by packet: below it that is
faster than numpy's pass per message type (bench/latency_floor.py --twins)."""


def _imu_map(raw: Mapping | None) -> dict | None:
    """options["imu_map"]: {sender id or "MESSAGE:id": IMU index from 0}."""
    if raw is None:
        return None
    out = {}
    for key, value in dict(raw).items():
        text = str(key).strip().upper()
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InputError(f"imu_map[{key!r}]: expected an IMU index >= 0, got {value!r}")
        if text.isdigit():
            out[int(text)] = value
        elif ":" in text and text.rsplit(":", 1)[1].isdigit():
            name, ident = text.rsplit(":", 1)
            out[(name, int(ident))] = value
        else:
            raise InputError(f"imu_map: key {key!r} is not an id or MESSAGE:id")
    return out


def _names(options: Mapping, key: str, allowed: tuple[str, ...]) -> frozenset[str]:
    names = options.get(key)
    if names is None:
        return frozenset(allowed)
    bad = [n for n in names if n not in allowed]
    if bad:
        raise InputError(f"{key}: {', '.join(map(str, bad))} not among {', '.join(allowed)}")
    return frozenset(names)


class MessageMapper:
    """Maps the framed packets of one link to records, counting what it drops.

    options: imu_map, imu_messages, gps_messages, gps_id, clock_domain (see module doc).
    `notes` counts what was used with a caveat (fallback_time:MESSAGE); `names`: the
    message ids mapped, to their names. per_packet_max: batches up to this many packets
    are decoded packet by packet (the same records; 0: always with numpy).
    """

    def __init__(self, options: Mapping | None = None, per_packet_max: int = PER_PACKET_MAX):
        options = dict(options or {})
        self.imu_map = _imu_map(options.get("imu_map"))
        self.imu_messages = _names(options, "imu_messages", IMU_MESSAGES)
        self.gps_messages = _names(options, "gps_messages", GPS_MESSAGES)
        self.gps_id = options.get("gps_id")
        mode = options.get("clock_domain", "system")
        if mode not in ("system", "component"):
            raise InputError(f"clock_domain: expected system or component, got {mode!r}")
        self.per_component = mode == "component"
        self.notes: Counter = Counter()
        self._domains: dict[tuple[int, int], str] = {}
        self._primary_gps: dict[str, int] = {}
        handlers = {n: self._imu for n in self.imu_messages}
        handlers.update({n: self._gps for n in self.gps_messages})
        handlers.update(ATTITUDE=self._attitude, PPS_EDGE=self._pps, AHRS2=self._ahrs2,
                        EKF_STATUS_REPORT=self._ekf_status, STATUSTEXT=self._statustext)
        self._ekf_flags: dict[str, int] = {}
        self._handlers = {MSGID[n]: (n, h) for n, h in handlers.items()}
        self.names = {msgid: n for msgid, (n, _) in self._handlers.items()}
        self.per_packet_max = per_packet_max

    # ------------------------------------------------------------------------------
    def records(self, batch: FramedBatch, dropped: Counter) -> list[LiveRecord]:
        """Records of `batch` in packet order; drops are added to `dropped` by reason."""
        found = batch.found
        if not len(found):
            return []
        if len(found) <= self.per_packet_max and found.stamp == 0:
            records = packet_records(self, batch, dropped)
            if records is not None:
                return records
        sysid, compid = found.headers().sender(found.data)
        rows_out: list[np.ndarray] = []
        recs: list[LiveRecord] = []
        gps = []
        for msgid in sorted(set(found.msgid.tolist())):
            if msgid not in self._handlers:
                continue
            name, handler = self._handlers[msgid]
            rows = np.flatnonzero(found.msgid == msgid)
            m = found.decode(name, rows)
            ctx = _Rows(self, name, rows, m, batch.arrival_s[rows], sysid[rows], compid[rows],
                        dropped)
            if handler == self._gps:  # finished below, once the primary receivers are known
                gps.append((ctx, self._gps(ctx)))
                continue
            kept, made = handler(ctx)
            rows_out.append(rows[kept])
            recs.extend(made)
        for (ctx, fixes), primary in zip(gps, self._primaries(gps)):
            kept, made = self._gps_records(ctx, fixes, primary)
            rows_out.append(ctx.rows[kept])
            recs.extend(made)
        if len(recs) > 1:  # a GPS_INPUT's fix and binding share a row: fix first
            order = np.argsort(np.concatenate(rows_out), kind="stable")
            recs = [recs[i] for i in order.tolist()]
        return recs

    def domain(self, sysid: int, compid: int) -> str:
        key = (sysid, compid if self.per_component else 0)
        name = self._domains.get(key)
        if name is None:
            name = f"mavlink:{sysid}.{compid}" if self.per_component else f"mavlink:{sysid}"
            self._domains[key] = name
        return name

    # handlers: each returns (indices into the rows it kept, their records) ------------
    def _imu(self, r: _Rows):
        acc, gyr = imu_si(r.name, r.m)
        keep = r.keep(np.ones(len(r.m), bool),
                      np.isfinite(acc).all(1) & np.isfinite(gyr).all(1), "non_finite")
        imu = self._imu_index(r.name, imu_instance(r.name, r.m))
        keep = r.keep(keep, imu >= 0, "unmapped_imu")
        idx = np.flatnonzero(keep)
        local, domains = r.times(idx)
        accs = zip(*acc[idx].T.tolist())
        gyrs = zip(*gyr[idx].T.tolist())
        return idx, [ImuSample(i, t, a, g, d, arr) for i, t, a, g, d, arr in zip(
            imu[idx].tolist(), local, accs, gyrs, domains, r.arrival[idx].tolist())]

    def _imu_index(self, name: str, ident: np.ndarray) -> np.ndarray:
        if self.imu_map is None:
            return ident
        return np.array([self.imu_index(name, i) for i in ident.tolist()], np.int64)

    def imu_index(self, name: str, ident: int) -> int:
        """The IMU index of message `name` from sender IMU `ident` (-1: not mapped)."""
        if self.imu_map is None:
            return ident
        return self.imu_map.get((name, ident), self.imu_map.get(ident, -1))

    def _gps(self, r: _Rows):
        """The first half of a GPS message type: what each fix says and whether it is
        usable; _gps_records makes the records once the primary receivers are known."""
        m, fix = r.m, GPS_FIELDS[r.name](r.m)
        keep = r.keep(np.ones(len(m), bool), m["fix_type"] >= GPS_3D_FIX, "no_3d_fix")
        keep = r.keep(keep, fix.usable, "no_velocity")
        vel, speed_acc, finite = gps_velocity(fix)
        keep = r.keep(keep, finite, "non_finite")
        return fix, keep, vel, speed_acc

    def _primaries(self, gps: list) -> list[np.ndarray]:
        """Per GPS message type of a batch, whether each row is from the receiver used:
        options gps_id, else the first receiver whose fix was usable from each sender (a
        GpsVelocity has no receiver id), taken in packet order across the message types."""
        if self.gps_id is not None:
            return [fields[0].gps_id == self.gps_id for _, fields in gps]
        rows = [(row, t, i) for t, (ctx, _) in enumerate(gps)
                for i, row in enumerate(ctx.rows.tolist())]
        primary = [np.zeros(len(ctx.rows), bool) for ctx, _ in gps]
        for _, t, i in sorted(rows):
            ctx, (fix, keep, _, _) = gps[t]
            gps_id = int(fix.gps_id[i])
            primary[t][i] = gps_id == self.primary_gps(ctx.domain_names()[i], gps_id,
                                                       bool(keep[i]))
        return primary

    def _gps_records(self, r: _Rows, fields, primary: np.ndarray):
        fix, keep, vel, speed_acc = fields
        m = r.m
        bindings = self._gps_time(r, fix) if r.name == "GPS_INPUT" else ([], [])
        keep = r.keep(keep, primary, "secondary_gps")
        idx = np.flatnonzero(keep)
        local, domains = r.times(idx)
        fixes = [GpsVelocity(t, v, sa, tow, wk, la, lo, d, arr)
                 for t, v, sa, tow, wk, la, lo, d, arr
                 in zip(local, zip(*vel[idx].T.tolist()), speed_acc[idx].tolist(),
                        fix.tow_s[idx].tolist(), fix.week[idx].tolist(),
                        (m["lat"][idx] / 1e7).tolist(), (m["lon"][idx] / 1e7).tolist(),
                        domains, r.arrival[idx].tolist())]
        b_idx, b_recs = bindings
        if not len(b_idx):
            return idx, fixes
        both = np.concatenate([idx, b_idx])
        return both, fixes + b_recs

    def _gps_time(self, r: _Rows, fix) -> tuple[np.ndarray, list[ClockBinding]]:
        ok = ((r.m["fix_type"] >= GPS_2D_FIX) & (fix.week >= 0)
              & np.isfinite(fix.tow_s) & (fix.tow_s < WEEK_S))
        idx = np.flatnonzero(ok)
        local, domains = r.times(idx, note=False)
        return idx, [ClockBinding(d, t, tow, wk, "gps_time", arr) for d, t, tow, wk, arr in zip(
            domains, local, fix.tow_s[idx].tolist(), fix.week[idx].tolist(),
            r.arrival[idx].tolist())]

    def primary_gps(self, domain: str, gps_id: int, usable: bool) -> int:
        """The receiver used for `domain`: the first whose fix was `usable`, or this one's
        `gps_id` while there is none."""
        if usable and domain not in self._primary_gps:
            self._primary_gps[domain] = gps_id
        return self._primary_gps.get(domain, gps_id)

    def _attitude(self, r: _Rows):
        m = r.m
        euler = np.stack([m["roll"], m["pitch"], m["yaw"]], 1).astype(np.float64)
        keep = r.keep(np.ones(len(m), bool), np.isfinite(euler).all(1), "non_finite")
        idx = np.flatnonzero(keep)
        local, domains = r.times(idx)
        return idx, [AttitudeSample(t, e, "ATTITUDE", d, arr) for t, e, d, arr in zip(
            local, zip(*euler[idx].T.tolist()), domains, r.arrival[idx].tolist())]

    def _ahrs2(self, r: _Rows):
        m = r.m
        euler = np.stack([m["roll"], m["pitch"], m["yaw"]], 1).astype(np.float64)
        keep = r.keep(np.ones(len(m), bool), np.isfinite(euler).all(1), "non_finite")
        idx = np.flatnonzero(keep)
        local, domains = r.times(idx, note=False)
        return idx, [AttitudeSample(t, e, "AHRS2", d, arr) for t, e, d, arr in zip(
            local, zip(*euler[idx].T.tolist()), domains, r.arrival[idx].tolist())]

    def ekf_status(self, domain: str, flags: int) -> str | None:
        """The event text of an EKF_STATUS_REPORT from `domain`, when its flags changed."""
        text = ekf_status_text(flags, self._ekf_flags.get(domain))
        self._ekf_flags[domain] = flags
        return text

    def _ekf_status(self, r: _Rows):
        names = r.domain_names()
        texts = [self.ekf_status(names[i], flags)
                 for i, flags in enumerate(r.m["flags"].tolist())]
        return self._events(r, texts)

    def _statustext(self, r: _Rows):
        return self._events(r, [status_text(raw) for raw in r.m["text"].tolist()])

    def _events(self, r: _Rows, texts: list[str | None]):
        idx = np.array([i for i, text in enumerate(texts) if text is not None], np.int64)
        local, domains = r.times(idx, note=False)
        return idx, [AutopilotEvent(t, texts[i], d, arr) for i, t, d, arr in zip(
            idx.tolist(), local, domains, r.arrival[idx].tolist())]

    def _pps(self, r: _Rows):
        m = r.m
        keep = r.keep(np.ones(len(m), bool), m["time_usec"] != 0, "pps_without_time")
        keep = r.keep(keep, m["gps_tow_s"] < WEEK_S, "bad_gps_time")
        idx = np.flatnonzero(keep)
        names = r.domain_names()
        out = []
        for i, t, tow, wk, src, arr in zip(idx.tolist(), (m["time_usec"][idx] / 1e6).tolist(),
                                            m["gps_tow_s"][idx].tolist(),
                                            m["gps_week"][idx].tolist(),
                                            m["source"][idx].tolist(), r.arrival[idx].tolist()):
            dom = names[i] if src == 0 else f"{names[i]}:clock{src}"
            out.append(ClockBinding(dom, t, float(tow), wk, "pps", arr))
        return idx, out


class _Rows:
    """The packets of one message type in one batch, and helpers over them."""

    def __init__(self, mapper, name, rows, m, arrival, sysid, compid, dropped):
        self.mapper, self.name, self.rows, self.m = mapper, name, rows, m
        self.arrival, self.sysid, self.compid, self.dropped = arrival, sysid, compid, dropped
        self._names: list[str] | None = None

    def keep(self, keep: np.ndarray, good: np.ndarray, reason: str) -> np.ndarray:
        """keep & good, counting the rows this drops under `reason`."""
        lost = int((keep & ~good).sum())
        if lost:
            self.dropped[reason] += lost
        return keep & good

    def domain_names(self) -> list[str]:
        if self._names is None:
            self._names = [self.mapper.domain(s, c) for s, c in
                           zip(self.sysid.tolist(), self.compid.tolist())]
        return self._names

    def times(self, idx: np.ndarray, note: bool = True) -> tuple[list[float], list[str]]:
        """(local_s, domain) of rows idx: the message's own time on its sender's clock, or
        where that is 0 its arrival time on "<domain>:arrival"."""
        own = own_time(self.name, self.m[idx])
        names = self.domain_names()
        domains = [names[i] for i in idx.tolist()]
        zero = np.flatnonzero(own == 0)
        if zero.size:
            own[zero] = self.arrival[idx[zero]]
            for z in zero.tolist():
                domains[z] = f"{domains[z]}:arrival"
            if note:
                self.mapper.notes[f"fallback_time:{self.name}"] += int(zero.size)
        return own.tolist(), domains
