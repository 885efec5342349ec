"""DroneCAN decode speed: the project's codec against the `dronecan` package, same frames.

    .venv/bin/python bench/dronecan_decode.py [--transfers 3000] [--repeats 5]

Both decode the same RawIMU (7 frames each) and Fix2 (10 frames each) transfers from
frames, the whole way: reassembly, transfer CRC, payload. dronecan goes through its own
TransferManager and Transfer.from_frames, as its node does. Prints µs per transfer
(median of the repeats), the ratio dronecan / own, encode times, the cost of importing
dronecan and its installed size. Needs `pip install dronecan`.
"""

import argparse
import importlib.metadata
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

from redimu_gcs.drivers.can import dronecan_codec as codec


def make_frames(n: int) -> tuple[list, list]:
    raw_imu, fix2 = [], []
    for k in range(n):
        t = 0.002 * k
        raw_imu += codec.encode_raw_imu(
            10 + k % 4, k, 1_000_000 + 2000 * k,
            (0.1 * math.sin(t), 0.2 * math.cos(t), -0.05), (0.3, -0.2 * math.sin(t), -9.81),
            integration_interval=0.002)
        fix2 += codec.encode_fix2(
            20, k, 1_000_000 + 100_000 * k, codec.gnss_timestamp_us_from_gps(2300, 1000 + 0.1 * k),
            (20.0 * math.cos(t), 20.0 * math.sin(t), -0.5), lat_deg=47.1, lon_deg=8.5,
            covariance=(4.0, 4.0, 9.0, 0.04, 0.04, 0.09))
    return raw_imu, fix2


def own_decode(frames: list) -> int:
    decoder = codec.DroneCanDecoder()
    push = decoder.push
    n = 0
    for can_id, data in frames:
        if push(can_id, data, 0.0) is not None:
            n += 1
    return n


def dronecan_decode(frames: list) -> int:
    from dronecan.transport import Frame, Transfer, TransferManager

    manager = TransferManager()
    n = 0
    for can_id, data in frames:
        done = manager.receive_frame(Frame(can_id, bytearray(data)))
        if done is not None:
            transfer = Transfer()
            transfer.from_frames(done)
            n += 1
    return n


def dronecan_encode(n: int) -> float:
    import dronecan
    from dronecan.transport import Transfer

    start = time.perf_counter()
    for k in range(n):
        msg = dronecan.uavcan.equipment.ahrs.RawIMU(
            integration_interval=0.002, rate_gyro_latest=[0.1, 0.2, -0.05],
            rate_gyro_integral=[0.0002, 0.0004, -0.0001],
            accelerometer_latest=[0.3, -0.2, -9.81],
            accelerometer_integral=[0.0006, -0.0004, -0.01962])
        msg.timestamp.usec = 2000 * k
        Transfer(transfer_id=k % 32, source_node_id=10, payload=msg).to_frames()
    return (time.perf_counter() - start) / n


def own_encode(n: int) -> float:
    start = time.perf_counter()
    for k in range(n):
        codec.encode_raw_imu(10, k, 2000 * k, (0.1, 0.2, -0.05), (0.3, -0.2, -9.81))
    return (time.perf_counter() - start) / n


def per_transfer_us(fn, frames: list, n: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        assert fn(frames) == n
        times.append(time.perf_counter() - start)
    return statistics.median(times) / n * 1e6


def installed_size_mb(dist: str) -> float:
    files = importlib.metadata.distribution(dist).files or []
    return sum(Path(f.locate()).stat().st_size for f in files if Path(f.locate()).exists()) / 1e6


def import_time_s() -> float:
    code = "import time; t = time.perf_counter(); import dronecan; print(time.perf_counter() - t)"
    runs = [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 check=True).stdout) for _ in range(3)]
    return statistics.median(runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transfers", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    raw_imu, fix2 = make_frames(args.transfers)
    dronecan_decode(raw_imu[:70])  # the first use of each type loads its DSDL
    dronecan_decode(fix2[:80])
    for name, frames in (("RawIMU", raw_imu), ("Fix2", fix2)):
        own = per_transfer_us(own_decode, frames, args.transfers, args.repeats)
        theirs = per_transfer_us(dronecan_decode, frames, args.transfers, args.repeats)
        print(f"{name:6s} decode: own {own:7.1f} us/transfer, dronecan {theirs:7.1f} "
              f"us/transfer, ratio dronecan/own {theirs / own:5.1f}x "
              f"({len(frames) // args.transfers} frames per transfer)")
    n_enc = min(args.transfers, 2000)
    own_enc, their_enc = own_encode(n_enc) * 1e6, dronecan_encode(n_enc) * 1e6
    print(f"RawIMU encode: own {own_enc:.1f} us, dronecan {their_enc:.1f} us, "
          f"ratio {their_enc / own_enc:.1f}x")
    print(f"dronecan {importlib.metadata.version('dronecan')}: import {import_time_s():.2f} s, "
          f"installed {installed_size_mb('dronecan'):.1f} MB, no dependencies")


if __name__ == "__main__":
    main()
