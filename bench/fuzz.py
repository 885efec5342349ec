"""Fuzz every decoder: seeded mutations of real inputs, run on through what a replay or a
live run does next; prints cases, refusals, crashes, hangs and peak RSS per format.

    .venv/bin/python bench/fuzz.py                    # 100,500 cases, ~15-20 min on 2 cores
    .venv/bin/python bench/fuzz.py --cases 3000       # the same mix, scaled down
    .venv/bin/python bench/fuzz.py --format tlog --case 17 --trace   # one case, traceback

One case per format (the seeds: a sim flight's first SEED_S s through the project's own
writers, and the heads of the real ArduPilot logs in ../shared/data, read only):
- tlog: the flight's tlog mutated, read_recording, then pipeline.batch.estimate;
- bin: a log's head (BIN_HEAD bytes) mutated, read_recording, estimate (with the log's
  own profile, as `replay` with no --config);
- rrd: the flight's live records recorded by RawRecorder, the file mutated (or the records,
  then recorded), read_recording (align) and estimate, and the raw records through a
  LiveEstimator as `replay FILE.rrd` feeds them;
- mavlink: a window of the flight's packets as UDP datagrams and as a byte stream, mutated
  (field mutations re-sign the CRC), StreamFramer + MessageMapper, then a LiveEstimator;
- serial: compact frames, mutated, CompactFrameDecoder, then a LiveEstimator;
- dronecan: CAN frames of RawIMU and Fix2, mutated (payload mutations re-sign the transfer
  CRC), CanSource's frame path, then a LiveEstimator;
- yaml: config/default.yaml mutated as text, load_config, and a config that loads
  estimates the flight.
Mutators: bit flips, byte overwrites, inserts, deletes, truncation, splices from another
seed, duplicated chunks, and field mutations (huge, negative, zero, NaN, inf values in
length, time, index and value fields).

Outcomes: ok (records whose every value is finite or flagged), refused (an InputError of
one line, naming the file for a file), crash (any other exception, an estimator failure
the live path counted, or records breaking the contract; by type and place, deduplicated),
hang (over --timeout s: the worker's alarm, or the worker killed when even that fails).
Each worker process runs its cases in-process under an address-space limit (--limit-gb),
so a runaway allocation is a MemoryError (a crash), never the machine's OOM killer.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import queue
import random
import resource
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import warnings
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
SEED_S = 4.0
BIN_HEAD = 120_000
MIX = {"tlog": 2500, "bin": 600, "rrd": 400, "mavlink": 25000, "serial": 35000,
       "dronecan": 35000, "yaml": 2000}
"""Default cases per format (100,500): the fast decoders get most, the log formats as many
as their estimate (about 0.15 s a tlog case, 0.3 s a .bin, 0.8 s an .rrd) allows."""
CHUNK = {"tlog": 500, "bin": 150, "rrd": 100, "yaml": 500}
"""Cases per worker process (the rest: 5000)."""
EXTREMES_F = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -1e6, 0.0, 1e30)
EXTREMES_I = (0, 1, -1, 255, 2**31 - 1, -2**31, 2**32 - 1, 2**53, 2**63 - 1, 2**64 - 1)
LIVE = ("mavlink", "serial", "dronecan")
LIVE_RESET = 400
"""A worker's LiveEstimator takes this many live cases' records, then starts afresh."""


# ----------------------------------------------------------------------------------------
# Seeds (built once by the parent, read by the workers)

def build_seeds(folder: Path) -> None:
    from redimu_gcs.drivers.can import dronecan_codec as codec
    from redimu_gcs.drivers.logs.tlog import iter_frames
    from redimu_gcs.drivers.mavlink.mapping import MessageMapper
    from redimu_gcs.drivers.mavlink.raw_tlog import tlog_bytes
    from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer
    from redimu_gcs.drivers.serial import compact_frame as cf
    from redimu_gcs.drivers.sim.flight import simulate_flight
    from redimu_gcs.drivers.sim.tlog_writer import write_flight_tlog
    from redimu_gcs.sinks.rrd_recorder import RawRecorder

    flight = simulate_flight(seed=3, duration_s=48.0)
    write_flight_tlog(flight, folder / "full.tlog")
    packets = list(iter_frames(folder / "full.tlog"))
    t0 = packets[0][0]
    packets = [p for p in packets if p[0] - t0 < SEED_S * 1e6]
    (folder / "seed.tlog").write_bytes(tlog_bytes(*zip(*packets)))
    framer, mapper, records = StreamFramer(datagrams=True), MessageMapper(), []
    for t, p in packets:
        records += mapper.records(framer.feed([p], [(t - t0) / 1e6]), Counter())
    with RawRecorder.to_file(folder / "seed.rrd") as rec:
        rec.record(records)
    imu = flight.recording.imu
    keep = imu.time_s < SEED_S
    serial, can_frames, seq = [], [], Counter()
    for k, t, a, g in zip(imu.imu[keep].tolist(), imu.time_s[keep].tolist(),
                          imu.accel[keep].tolist(), imu.gyro[keep].tolist()):
        serial.append(cf.encode_imu(k, int(t * 1e6) + 10**7, a, g, seq=seq[k] & 0xFF))
        can_frames += codec.encode_raw_imu(10 + k, seq[k], int(t * 1e6) + 10**7, g, a)
        seq[k] += 1
        if k == 0 and seq[k] % 50 == 1:  # once a second: PPS and heartbeat, Fix2
            s = int(t)
            serial.append(cf.encode_pps(int(s * 1e6) + 10**7, 2300, 100_000 + s,
                                        seq=seq["pps"] & 0xFF))
            serial.append(cf.encode_heartbeat(int(t * 1e6) + 10**7, seq=seq["hb"] & 0xFF))
            seq["pps"] += 1
            seq["hb"] += 1
            can_frames += codec.encode_fix2(
                20, seq["fix"], int(t * 1e6) + 10**7,
                codec.gnss_timestamp_us_from_gps(2300, 100_000 + t), (10.0, 2.0, -0.5),
                lat_deg=47.1, lon_deg=8.5, covariance=(4.0, 4.0, 9.0, 0.04, 0.04, 0.09))
            seq["fix"] += 1
    bins = [(SHARED / name).read_bytes()[:BIN_HEAD] for name in sorted(os.listdir(SHARED))
            if name.endswith(".bin")]
    with open(folder / "seeds.pkl", "wb") as f:
        pickle.dump({"packets": [p for _, p in packets], "records": records,
                     "serial": serial, "can": can_frames, "bins": bins}, f)


# ----------------------------------------------------------------------------------------
# Mutators

def mutate_bytes(rng: random.Random, data: bytes, others: list[bytes], rounds: int = 0
                 ) -> bytes:
    """`rounds` (1-4 if 0) random byte-level mutations of `data`."""
    b = bytearray(data)
    for _ in range(rounds or rng.choice((1, 1, 1, 2, 3, 4))):
        n = len(b)
        op = rng.randrange(8)
        if op == 0 and n:  # bit flips
            for _ in range(rng.choice((1, 1, 2, 8))):
                b[rng.randrange(n)] ^= 1 << rng.randrange(8)
        elif op == 1 and n:  # overwrite bytes
            at = rng.randrange(n)
            b[at:at + 4] = bytes(rng.choice((0, 0xFF, rng.randrange(256))) for _ in range(4))
        elif op == 2:  # insert bytes
            at = rng.randrange(n + 1)
            b[at:at] = rng.randbytes(rng.choice((1, 3, 16, 300)))
        elif op == 3 and n:  # delete a range
            at = rng.randrange(n)
            del b[at:at + rng.choice((1, 2, 7, 64, 1000))]
        elif op == 4 and n:  # truncate
            del b[rng.randrange(n):]
        elif op == 5 and others:  # splice in a piece of another seed
            other = rng.choice(others)
            if other:
                s = rng.randrange(len(other))
                at = rng.randrange(n + 1)
                b[at:at] = other[s:s + rng.choice((8, 100, 2000))]
        elif op == 6 and n:  # duplicate a chunk
            s = rng.randrange(n)
            piece = b[s:s + rng.choice((10, 200, 5000))]
            at = rng.randrange(n + 1)
            b[at:at] = piece * rng.choice((1, 2, 5))
        elif op == 7 and n >= 8:  # an extreme value at a random place
            at = rng.randrange(n - 7)
            b[at:at + 8] = extreme_bytes(rng)
    return bytes(b)


def extreme_bytes(rng: random.Random) -> bytes:
    if rng.random() < 0.5:
        v = rng.choice(EXTREMES_F)
        return struct.pack("<d", v) if rng.random() < 0.3 else struct.pack("<f", v) * 2
    return (rng.choice(EXTREMES_I) % 2**64).to_bytes(8, "little")


def extreme_value(rng: random.Random, kind: str):
    """An extreme value for a field of struct code `kind`, clipped to fit it."""
    if kind in "fd":
        return rng.choice(EXTREMES_F)
    bits = {"b": 8, "B": 8, "h": 16, "H": 16, "i": 32, "I": 32, "q": 64, "Q": 64}[kind]
    v = rng.choice(EXTREMES_I + (rng.getrandbits(bits),))
    if kind.islower():
        lo, hi = -2**(bits - 1), 2**(bits - 1) - 1
    else:
        lo, hi = 0, 2**bits - 1
    return min(max(v, lo), hi)


# ----------------------------------------------------------------------------------------
# Checks on what a decoder gave

class BadOutput(Exception):
    """A decoder's output breaks its contract."""


def check_recording(rec) -> None:
    import numpy as np

    imu = rec.imu
    if len(imu) == 0:
        raise BadOutput("a Recording with no IMU samples")
    for name in ("time_s", "accel", "gyro"):
        if not np.isfinite(getattr(imu, name)).all():
            raise BadOutput(f"imu.{name} not finite")
    if np.any(np.diff(imu.time_s) < 0):
        raise BadOutput("imu.time_s not sorted")
    if imu.imu.min() < 0 or imu.imu.max() >= rec.imu_count:
        raise BadOutput(f"imu index outside 0..{rec.imu_count - 1}")
    if not np.isfinite(rec.gps.time_s).all() or not np.isfinite(rec.gps.vel_ned[:, :2]).all():
        raise BadOutput("gps time or horizontal velocity not finite")


def check_live(records) -> None:
    from redimu_gcs.records.stream import ClockBinding, Dropped, GpsVelocity, ImuSample

    for r in records:
        if isinstance(r, ImuSample):
            if not (isinstance(r.imu, int) and math.isfinite(r.local_s)
                    and all(map(math.isfinite, r.accel + r.gyro))):
                raise BadOutput(f"ImuSample {r}")
        elif isinstance(r, GpsVelocity):
            if not (math.isfinite(r.local_s) and all(map(math.isfinite, r.vel_ned[:2]))):
                raise BadOutput(f"GpsVelocity {r}")
        elif isinstance(r, ClockBinding):
            if not (math.isfinite(r.local_s) and math.isfinite(r.gps_s)):
                raise BadOutput(f"ClockBinding {r}")
        elif isinstance(r, Dropped) and r.count <= 0:
            raise BadOutput(f"Dropped {r}")


# ----------------------------------------------------------------------------------------
# Targets: one case each

class Worker:
    """What one worker process needs: the seeds, a config, a live estimator."""

    def __init__(self, seeds: Path, tmp: Path):
        import can  # noqa: F401  (every import before the address-space limit)
        import rerun.chunk  # noqa: F401

        from redimu_gcs.pipeline.configuration import load_config
        from redimu_gcs.sinks.rrd_recorder import RawRecorder

        with RawRecorder.to_file(tmp / "warm.rrd") as rec:  # its threads and buffers too
            rec.record([])
        with open(seeds / "seeds.pkl", "rb") as f:
            self.s = pickle.load(f)
        self.folder, self.tmp = seeds, tmp
        self.tlog = (seeds / "seed.tlog").read_bytes()
        self.rrd = (seeds / "seed.rrd").read_bytes()
        self.yaml = (ROOT / "config" / "default.yaml").read_text()
        self.config = load_config()
        self.live = None
        self.live_cases = 0
        self.clock = 0.0
        self.failures = 0

    # logs --------------------------------------------------------------------------------
    def replay(self, path: Path, config=None) -> str:
        from redimu_gcs.pipeline.batch import estimate
        from redimu_gcs.pipeline.recording_profile import profile_config
        from redimu_gcs.pipeline.recordings import read_recording

        rec = read_recording(path)
        check_recording(rec)
        if config is None:  # as `replay` with no --config: the log's own profile, if any
            config = profile_config(rec, self.config, None, say=lambda line: None)
        estimate(rec, config)
        return "ok"

    def case_tlog(self, rng: random.Random) -> str:
        if rng.random() < 0.4:
            data = self.tlog_fields(rng)
        else:
            data = mutate_bytes(rng, self.tlog, [self.tlog, self.rrd])
        return self.replay(self.write("case.tlog", data))

    def tlog_fields(self, rng: random.Random) -> bytes:
        """The tlog with fields of a few packets (or their stamps) set to extremes, CRCs
        valid: what a sender's bug or a corrupt log that passed its CRC gives."""
        from redimu_gcs.drivers.mavlink.raw_tlog import tlog_bytes

        packets = list(self.s["packets"])
        stamps = [10**15 + 20_000 * i for i in range(len(packets))]
        for _ in range(rng.choice((1, 1, 2, 5, 40))):
            i = rng.randrange(len(packets))
            if rng.random() < 0.15:
                stamps[i] = extreme_value(rng, "Q")
            else:
                packets[i] = mutate_fields(rng, packets[i])
        if rng.random() < 0.2:  # a clock that jumps from some packet on
            i, jump = rng.randrange(len(packets)), rng.choice((2**32, 10**11, -10**7, 2**62))
            packets[i:] = [shift_time(p, jump) for p in packets[i:]]
        return tlog_bytes(stamps, packets)

    def case_bin(self, rng: random.Random) -> str:
        seed = rng.choice(self.s["bins"])
        if rng.random() < 0.3:  # the formats at the start are what DFReader trusts most
            b = bytearray(seed)
            for _ in range(rng.choice((1, 2, 4))):
                at = rng.randrange(min(len(b) - 8, 6000))
                b[at:at + 8] = extreme_bytes(rng) if rng.random() < 0.5 else rng.randbytes(8)
            data = bytes(b)
        elif rng.random() < 0.3:  # values in the messages
            b = bytearray(seed)
            for _ in range(rng.choice((1, 5, 50))):
                at = rng.randrange(len(b) - 8)
                b[at:at + 8] = extreme_bytes(rng)
            data = bytes(b)
        else:
            data = mutate_bytes(rng, seed, self.s["bins"])
        return self.replay(self.write("case.bin", data))

    def case_rrd(self, rng: random.Random) -> str:
        from redimu_gcs.drivers.logs.rrd_reader import read_raw_records

        path = self.tmp / "case.rrd"
        if rng.random() < 0.3:
            from redimu_gcs.sinks.rrd_recorder import RawRecorder

            path.unlink(missing_ok=True)
            with RawRecorder.to_file(path) as rec:
                rec.record(mutate_records(rng, self.s["records"]))
        else:
            self.write("case.rrd", mutate_bytes(rng, self.rrd, [self.rrd, self.tlog]))
        outcome = self.replay(path)
        records = read_raw_records(path)  # raw: a NaN a link sent is the live path's to flag
        self.live_path(records, fresh=True, imu_from_records=True, check=False)
        return outcome

    def case_yaml(self, rng: random.Random) -> str:
        from redimu_gcs.pipeline.configuration import load_config

        path = self.write("case.yaml", mutate_yaml(rng, self.yaml).encode())
        config = load_config(str(path))
        return self.replay(self.folder / "seed.tlog", config)

    def write(self, name: str, data: bytes) -> Path:
        path = self.tmp / name
        path.write_bytes(data)
        return path

    # live --------------------------------------------------------------------------------
    def live_path(self, records, fresh: bool = False, imu_from_records: bool = False,
                  check: bool = True) -> None:
        """The records through a LiveEstimator (its RecordGuard first); a record it fails
        on is a crash here (the live run would count it and go on)."""
        from redimu_gcs.pipeline.stream_estimator import LiveEstimator
        from redimu_gcs.records.stream import ImuSample

        if check:
            check_live(records)
        n = len(self.config.imus)
        if imu_from_records:  # as `replay FILE.rrd` sizes its estimators
            imus = {r.imu for r in records if isinstance(r, ImuSample)}
            if not imus:
                return
            n = max(n, max(imus) + 1)
        if fresh or self.live is None or self.live_cases >= LIVE_RESET:
            self.live, self.live_cases = LiveEstimator(self.config, n), 0
        self.live_cases += 1
        self.live.process(records)
        if fresh:
            self.live.finish()
        if self.live.failures:
            failure, self.live = self.live.last_failure, None
            raise BadOutput(f"live estimator failed: {failure}")

    def arrivals(self, n: int) -> list[float]:
        out = []
        for _ in range(n):
            self.clock += 0.005
            out.append(self.clock)
        return out

    def case_mavlink(self, rng: random.Random) -> str:
        from redimu_gcs.drivers.mavlink.mapping import MessageMapper
        from redimu_gcs.drivers.mavlink.stream_framing import StreamFramer

        packets = self.s["packets"]
        at = rng.randrange(len(packets) - 40)
        window = [mutate_fields(rng, p) if rng.random() < 0.1 else p
                  for p in packets[at:at + rng.randrange(1, 40)]]
        grams = []
        while window:
            k = rng.choice((1, 1, 1, 2, 3))
            gram = b"".join(window[:k])
            window = window[k:]
            if rng.random() < 0.2:
                gram = mutate_bytes(rng, gram, packets)
            grams.append(gram)
        if rng.random() < 0.05:
            grams.append(rng.randbytes(rng.randrange(1, 2000)))
        stream = rng.random() < 0.3
        framer = StreamFramer(datagrams=not stream, per_packet=rng.random() < 0.7)
        options = rng.choice(({}, {"imu_map": {1: 0, "HIGHRES_IMU:2": 1}},
                              {"clock_domain": "component", "gps_id": 0}))
        mapper = MessageMapper(options, per_packet_max=rng.choice((0, 512)))
        records = []
        times = self.arrivals(len(grams))
        if stream:  # a byte stream cut anywhere
            data = b"".join(grams)
            cuts = sorted(rng.randrange(len(data) + 1) for _ in range(rng.randrange(4)))
            grams = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)])]
            times = self.arrivals(len(grams))
        i = 0
        while i < len(grams):
            k = rng.choice((1, 1, 4))
            dropped = Counter()
            records += mapper.records(framer.feed(grams[i:i + k], times[i:i + k]), dropped)
            i += k
        records += mapper.records(framer.finish(), Counter())
        self.live_path(records)
        return "ok"

    def case_serial(self, rng: random.Random) -> str:
        from redimu_gcs.drivers.serial import compact_frame as cf

        frames = self.s["serial"]
        at = rng.randrange(len(frames) - 40)
        window = [mutate_compact(rng, f) if rng.random() < 0.1 else f
                  for f in frames[at:at + rng.randrange(1, 40)]]
        data = b"".join(window)
        if rng.random() < 0.5:
            data = mutate_bytes(rng, data, frames)
        imu_map = rng.choice((None, {0: 0, 1: 1, 2: 2, 3: 3}, {0: 3, 7: 1}))
        decoder = cf.CompactFrameDecoder("serial:fuzz", imu_map=imu_map)
        cuts = sorted(rng.randrange(len(data) + 1) for _ in range(rng.randrange(5)))
        records = []
        for (a, b), t in zip(zip([0, *cuts], [*cuts, len(data)]), self.arrivals(len(cuts) + 1)):
            records += decoder.feed(data[a:b], t)
        records += decoder.flush(self.clock)
        if decoder.pending >= cf.MAX_FRAME:
            raise BadOutput(f"{decoder.pending} bytes held")
        self.live_path(records)
        return "ok"

    def case_dronecan(self, rng: random.Random) -> str:
        import can

        from redimu_gcs.drivers.can.link import CanSource

        frames = self.s["can"]
        at = rng.randrange(len(frames) - 60)
        window = list(frames[at:at + rng.randrange(1, 60)])
        if rng.random() < 0.3:
            window += mutate_transfer(rng)
        for _ in range(rng.choice((0, 1, 2, 5))):
            if not window:
                break
            i = rng.randrange(len(window))
            can_id, data = window[i]
            op = rng.randrange(5)
            if op == 0:
                data = mutate_bytes(rng, data, [], rounds=1)[:rng.choice((8, 8, 12))]
            elif op == 1:
                can_id ^= 1 << rng.randrange(29)
            elif op == 2:
                window.insert(i, window[i])
            elif op == 3:
                del window[i]
                continue
            else:  # moved elsewhere
                window.insert(rng.randrange(len(window) + 1), window.pop(i))
                continue
            window[i] = (can_id, data)
        source = CanSource("virtual:fuzz", lambda records: None,
                           {"node_map": {10: 0, 11: 1, 12: 2, 13: 3, 99: 1}})
        records = []
        for (can_id, data), t in zip(window, self.arrivals(len(window))):
            extended = rng.random() > 0.02
            msg = can.Message(arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
                              data=data, is_extended_id=extended, check=False)
            source._on_frame(msg, t, records)
        source.decoder.expire(self.clock + 10)
        if source.decoder.partial_count > source.decoder.max_partial:
            raise BadOutput("partial transfers unbounded")
        self.live_path(records)
        return "ok"


def mutate_fields(rng: random.Random, packet: bytes) -> bytes:
    """The MAVLink packet with one to three fields set to extremes, CRC recomputed (so the
    decoders, not the CRC, see them); unknown ids come back as they were."""
    from redimu_gcs.drivers.mavlink.dialect import common

    parser = common.MAVLink(None)
    try:
        msg = parser.decode(bytearray(packet))
    except Exception:
        return packet
    names = list(msg.ordered_fieldnames)
    fmt = type(msg).unpacker.format.lstrip("<")
    codes = []
    for token in _format_tokens(fmt):
        codes.append(token)
    for _ in range(rng.choice((1, 1, 2, 3))):
        j = rng.randrange(len(names))
        code = codes[j]
        if code[0] or code[1] in "cs":  # arrays and strings: left alone
            continue
        setattr(msg, names[j], extreme_value(rng, code[1]))
    sender = common.MAVLink(None, srcSystem=msg.get_srcSystem(),
                            srcComponent=msg.get_srcComponent())
    sender.seq = msg.get_seq()
    try:
        return bytes(msg.pack(sender, force_mavlink1=packet[0] == 0xFE))
    except Exception:
        return packet


def _format_tokens(fmt: str) -> list[tuple[int, str]]:
    import re

    return [(int(n) if n else 0, c) for n, c in re.findall(r"(\d*)([a-zA-Z?])", fmt)]


def shift_time(packet: bytes, jump_us: int) -> bytes:
    """A HIGHRES_IMU / GPS_INPUT packet with time_usec moved by jump_us (others as they were)."""
    from redimu_gcs.drivers.mavlink.dialect import common

    try:
        msg = common.MAVLink(None).decode(bytearray(packet))
    except Exception:
        return packet
    if not hasattr(msg, "time_usec"):
        return packet
    msg.time_usec = min(max(msg.time_usec + jump_us, 0), 2**64 - 1)
    sender = common.MAVLink(None, srcSystem=msg.get_srcSystem(),
                            srcComponent=msg.get_srcComponent())
    sender.seq = msg.get_seq()
    return bytes(msg.pack(sender))


def mutate_compact(rng: random.Random, frame: bytes) -> bytes:
    """A compact frame with payload fields set to extremes and a valid CRC."""
    from redimu_gcs.drivers.serial import compact_frame as cf

    kind, seq, payload = frame[3], frame[4], frame[5:-2]
    layout = {cf.TYPE_IMU: cf.IMU_PAYLOAD, cf.TYPE_PPS: cf.PPS_PAYLOAD,
              cf.TYPE_HEARTBEAT: cf.HEARTBEAT_PAYLOAD}[kind]
    values = list(layout.unpack(payload))
    codes = [c for _, c in _format_tokens(layout.format.lstrip("<")) for _ in range(max(_, 1))]
    for _ in range(rng.choice((1, 2))):
        j = rng.randrange(len(values))
        values[j] = extreme_value(rng, codes[j])
    if rng.random() < 0.1:  # a valid CRC around a length or type the spec does not have
        return cf.encode_frame(rng.randrange(256), rng.randbytes(rng.randrange(70)), seq=seq)
    return cf.encode_frame(kind, layout.pack(*values), seq=seq)


def mutate_transfer(rng: random.Random) -> list[tuple[int, bytes]]:
    """One RawIMU or Fix2 transfer with extreme values, or mutated payload bytes, with a
    valid transfer CRC."""
    from redimu_gcs.drivers.can import dronecan_codec as codec

    v = [rng.choice(EXTREMES_F) if rng.random() < 0.3 else rng.uniform(-10, 10)
         for _ in range(7)]
    t_us = extreme_value(rng, "Q") % 2**56 if rng.random() < 0.3 else 10**7
    if rng.random() < 0.5:
        cov = [rng.choice(EXTREMES_F) for _ in range(rng.choice((0, 1, 6, 36)))]
        payload = codec.encode_raw_imu_payload(t_us, v[:3], v[3:6], abs(v[6]),
                                               covariance=cov)
        type_id, sig, node = codec.RAW_IMU_ID, codec.RAW_IMU_SIGNATURE, 10 + rng.randrange(4)
    else:
        cov = [rng.choice(EXTREMES_F) for _ in range(rng.choice((0, 1, 6, 36)))]
        ecef = None
        if rng.random() < 0.3:
            ecef = codec.EcefPositionVelocity(tuple(v[:3]), (1, 2, 3), tuple(cov[:6]))
        payload = codec.encode_fix2_payload(
            t_us, extreme_value(rng, "Q") % 2**56 if rng.random() < 0.3
            else codec.gnss_timestamp_us_from_gps(2300, 100_000),
            v[:3], gnss_time_standard=rng.randrange(8), status=rng.randrange(4),
            covariance=cov, pdop=v[3], ecef=ecef)
        type_id, sig, node = codec.FIX2_ID, codec.FIX2_SIGNATURE, 20
    if rng.random() < 0.4:
        payload = mutate_bytes(rng, payload, [], rounds=1)
    return codec.frames_of_transfer(codec.message_can_id(type_id, node), sig,
                                    rng.randrange(32), payload)


def mutate_records(rng: random.Random, records: list) -> list:
    """Live records with some fields set to extremes (what a recorder may have been given)."""
    import dataclasses

    out = list(records)
    for _ in range(rng.choice((1, 3, 20))):
        i = rng.randrange(len(out))
        r = out[i]
        fields = [f for f in dataclasses.fields(r)]
        f = rng.choice(fields)
        value = getattr(r, f.name)
        if isinstance(value, bool) or isinstance(value, str) or value is None:
            continue
        if isinstance(value, int):
            new = rng.choice((-1, 4, 255, 10**6, 2**31 - 1, -2**31))
        elif isinstance(value, float):
            new = rng.choice(EXTREMES_F + (2.0**63, -1e11))
        else:
            new = tuple(rng.choice(EXTREMES_F) if rng.random() < 0.5 else x for x in value)
        out[i] = dataclasses.replace(r, **{f.name: new})
    if rng.random() < 0.2:  # a sender's clock jumping from some record on
        i, jump = rng.randrange(len(out)), rng.choice((1e5, -1e3, 2.0**40))
        out[i:] = [dataclasses.replace(r, local_s=r.local_s + jump) if hasattr(r, "local_s")
                   else r for r in out[i:]]
    return out


def mutate_yaml(rng: random.Random, text: str) -> str:
    """Text mutations of a YAML file: numbers to extremes, lines dropped, doubled, indented
    or spliced, aliases, deep nesting, random bytes."""
    import re

    lines = text.splitlines()
    for _ in range(rng.choice((1, 1, 2, 3))):
        op = rng.randrange(7)
        i = rng.randrange(len(lines))
        if op <= 1:  # a number to an extreme
            nums = list(re.finditer(r"-?\d+(\.\d+)?(e-?\d+)?", lines[i]))
            if nums:
                m = rng.choice(nums)
                new = rng.choice(("1e300", "-1", "0", ".nan", ".inf", "-.inf", "100000", "1e-300",
                                  "99999999999999999999", "true", "[]", "{}", "null", "0x10"))
                lines[i] = lines[i][:m.start()] + new + lines[i][m.end():]
        elif op == 2:
            del lines[i]
        elif op == 3:
            lines.insert(i, lines[i])
        elif op == 4:
            lines[i] = rng.choice(("  ", "\t", "")) + lines[i].strip()
        elif op == 5:
            lines.insert(i, rng.choice((
                "bogus: 1", "extends: default", "extends: case.yaml", "viewer: {x: 1}",
                "a: &a [1, 1, 1, 1, 1, 1, 1, 1]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\n"
                "c: &c [*b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c]\n"
                "e: [*d, *d, *d, *d, *d, *d, *d, *d, *d]",
                "[" * 5000 + "]" * 5000, "x: " + "{a: " * 2000 + "1" + "}" * 2000,
                "epoch_rate_hz: 1e6", "estimators: {run: [imu9, m1:1+9], primary: zz}")))
        else:
            lines[i] = mutate_bytes(rng, lines[i].encode(), [], rounds=1).decode("latin-1")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------
# Running cases: the worker side

class Hang(BaseException):
    """The case ran past its time (raised by the alarm)."""


def _on_alarm(signum, frame):
    raise Hang()


def where(exc: BaseException) -> str:
    """file:line function of the innermost frame in redimu_gcs (else the innermost)."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if "redimu_gcs" in f.filename] or frames
    f = ours[-1] if ours else None
    if f is None:
        return "?"
    name = f.filename.split("redimu_gcs/")[-1] if "redimu_gcs" in f.filename else f.filename
    return f"{name}:{f.lineno} {f.name}"


def run_case(worker: Worker, fmt: str, seed: int, index: int, timeout: float,
             trace: bool = False) -> tuple[str, str]:
    """(outcome, detail) of one case: ok, refused, crash or hang."""
    from redimu_gcs.records.batch import InputError

    rng = random.Random(f"{seed}:{fmt}:{index}")
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        getattr(worker, f"case_{fmt}")(rng)
        signal.setitimer(signal.ITIMER_REAL, 0)
        return "ok", ""
    except InputError as exc:
        signal.setitimer(signal.ITIMER_REAL, 0)
        text = str(exc)
        if fmt in LIVE:
            return "crash", f"InputError from a live decoder: {text[:120]!r}"
        if "\n" in text or str(worker.tmp) not in text and "seed.tlog" not in text:
            return "crash", f"InputError not one line naming the file: {text[:120]!r}"
        return "refused", ""
    except Hang:
        if trace:
            traceback.print_exc()
        return "hang", "past the alarm"
    except BaseException as exc:  # noqa: BLE001  every other exception is what we count
        signal.setitimer(signal.ITIMER_REAL, 0)
        if trace:
            traceback.print_exc()
        if isinstance(exc, KeyboardInterrupt):
            raise
        return "crash", f"{type(exc).__name__} at {where(exc)}: {str(exc)[:100]}"


def address_space() -> int:
    """Bytes of address space this process has mapped (VmSize)."""
    with open("/proc/self/status") as f:
        size = next(line for line in f if line.startswith("VmSize:"))
    return int(size.split()[1]) * 1024


def worker_main(args) -> None:
    warnings.simplefilter("ignore")
    signal.signal(signal.SIGALRM, _on_alarm)
    with tempfile.TemporaryDirectory(prefix="redimu-fuzz-") as tmp:
        worker = Worker(Path(args.seeds), Path(tmp))
        # Rerun maps about 1.5 GB it never touches: the limit is on what comes after
        limit = address_space() + int(args.limit_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        for i in range(args.start, args.start + args.count):
            print(json.dumps({"start": i}), flush=True)
            outcome, detail = run_case(worker, args.worker, args.seed, i, args.timeout)
            print(json.dumps({"i": i, "outcome": outcome, "detail": detail}), flush=True)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"rss_mb": rss_mb}), flush=True)


# ----------------------------------------------------------------------------------------
# The parent: workers, watchdog, report

class Tally:
    def __init__(self):
        self.n: Counter = Counter()
        self.crashes: dict[str, list[int]] = {}
        self.rss_mb = 0.0
        self.seconds = 0.0

    def add(self, i: int, outcome: str, detail: str) -> None:
        self.n[outcome] += 1
        self.n["cases"] += 1
        if outcome in ("crash", "hang"):
            self.crashes.setdefault(f"{outcome}: {detail}", []).append(i)


def _pump(pipe, lines: queue.Queue) -> None:
    for line in pipe:
        lines.put(line)
    lines.put(None)


def run_chunk(args, fmt: str, start: int, count: int, tally: Tally) -> None:
    """Cases [start, start + count) in worker processes; a worker that stops answering is
    killed, its case counted as a hang, and a new one takes the cases after it."""
    while count > 0:
        cmd = [sys.executable, __file__, "--worker", fmt, "--start", str(start), "--count",
               str(count), "--seed", str(args.seed), "--seeds", args.seeds,
               "--timeout", str(args.timeout), "--limit-gb", str(args.limit_gb)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                text=True, cwd=ROOT, start_new_session=True)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_pump, args=(proc.stdout, lines), daemon=True).start()
        current, done = None, start
        while True:
            try:
                line = lines.get(timeout=args.timeout * 3 + 60)
            except queue.Empty:  # not even the alarm got through: kill it
                os.killpg(proc.pid, signal.SIGKILL)
                tally.add(current, "hang", "worker killed")
                done = current + 1
                break
            if line is None:
                break
            msg = json.loads(line)
            if "start" in msg:
                current = msg["start"]
            elif "rss_mb" in msg:
                tally.rss_mb = max(tally.rss_mb, msg["rss_mb"])
            else:
                tally.add(msg["i"], msg["outcome"], msg["detail"])
                done = msg["i"] + 1
        proc.wait()
        if proc.returncode not in (0, -signal.SIGKILL) and done < start + count:
            tally.add(done, "crash", f"worker exited with {proc.returncode}")
            done += 1
        count -= done - start
        start = done


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, default=sum(MIX.values()),
                   help="total cases, split as the default mix")
    p.add_argument("--format", choices=sorted(MIX), action="append",
                   help="only these formats (repeatable)")
    p.add_argument("--case", type=int, help="run one case in this process (with --format)")
    p.add_argument("--trace", action="store_true", help="print the traceback of --case")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--timeout", type=float, default=20.0, help="s per case")
    p.add_argument("--jobs", type=int, default=2, help="worker processes at once")
    p.add_argument("--limit-gb", type=float, default=2.0,
                   help="address space a worker may map beyond its imports (GB)")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--start", type=int, help=argparse.SUPPRESS)
    p.add_argument("--count", type=int, help=argparse.SUPPRESS)
    p.add_argument("--seeds", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker_main(args)
    formats = args.format or list(MIX)
    with tempfile.TemporaryDirectory(prefix="redimu-fuzz-seeds-") as seeds:
        args.seeds = seeds
        build_seeds(Path(seeds))
        if args.case is not None:
            signal.signal(signal.SIGALRM, _on_alarm)
            with tempfile.TemporaryDirectory() as tmp:
                worker = Worker(Path(seeds), Path(tmp))
                for fmt in formats:
                    print(fmt, args.case, *run_case(worker, fmt, args.seed, args.case,
                                                    args.timeout, trace=args.trace))
            return
        fuzz(args, formats)


def fuzz(args, formats: list[str]) -> None:
    scale = args.cases / sum(MIX.values())
    jobs = []
    for fmt in formats:
        total = max(1, round(MIX[fmt] * scale))
        step = CHUNK.get(fmt, 5000)
        jobs += [(fmt, s, min(step, total - s)) for s in range(0, total, step)]
    tallies = {fmt: Tally() for fmt in formats}
    todo: queue.Queue = queue.Queue()
    for job in sorted(jobs, key=lambda j: j[0] not in ("bin", "rrd", "tlog")):
        todo.put(job)
    lock = threading.Lock()
    began = time.monotonic()

    def drain():
        while True:
            try:
                fmt, start, count = todo.get_nowait()
            except queue.Empty:
                return
            t0 = time.monotonic()
            part = Tally()
            run_chunk(args, fmt, start, count, part)
            with lock:
                t = tallies[fmt]
                t.n.update(part.n)
                for k, v in part.crashes.items():
                    t.crashes.setdefault(k, []).extend(v)
                t.rss_mb = max(t.rss_mb, part.rss_mb)
                t.seconds += time.monotonic() - t0
                print(f"  {fmt}: {t.n['cases']} cases, {t.n['crash']} crashes, "
                      f"{t.n['hang']} hangs ({(time.monotonic() - began) / 60:.1f} min)",
                      file=sys.stderr, flush=True)

    threads = [threading.Thread(target=drain) for _ in range(args.jobs)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    report(tallies, time.monotonic() - began, args)


def report(tallies: dict[str, Tally], wall_s: float, args) -> None:
    print(f"fuzz: seed {args.seed}, timeout {args.timeout:g} s a case, {args.jobs} workers, "
          f"{wall_s / 60:.1f} min wall")
    head = ("format", "cases", "ok", "refused", "crash", "hang", "peak RSS MB", "worker s")
    print("{:<10}{:>8}{:>8}{:>9}{:>7}{:>6}{:>13}{:>10}".format(*head))
    total = Tally()
    for fmt, t in tallies.items():
        n = t.n
        print(f"{fmt:<10}{n['cases']:>8}{n['ok']:>8}{n['refused']:>9}{n['crash']:>7}"
              f"{n['hang']:>6}{t.rss_mb:>13.0f}{t.seconds:>10.0f}")
        total.n.update(n)
        total.rss_mb = max(total.rss_mb, t.rss_mb)
    n = total.n
    print(f"{'total':<10}{n['cases']:>8}{n['ok']:>8}{n['refused']:>9}{n['crash']:>7}"
          f"{n['hang']:>6}{total.rss_mb:>13.0f}")
    for fmt, t in tallies.items():
        for what, cases in sorted(t.crashes.items(), key=lambda kv: -len(kv[1])):
            print(f"  {fmt} x{len(cases)} (e.g. --format {fmt} --case {cases[0]}): {what}")


if __name__ == "__main__":
    main()
