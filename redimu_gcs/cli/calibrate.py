"""`redimu-gcs calibrate PATH` and `--auto-noise`: IMU noise from static data (paper III.B).

calibrate: a static recording's Allan deviation for every axis of every IMU, the noise terms
read from it, the datasheet comparison (Table 1 through eq. 7, as Table 3), a YAML noise
block that `--config` accepts, and the curves in the Rerun viewer.
--auto-noise: the same sigmas from a flight log's stationary stretch before takeoff (the
sensors' noise floor), raised per axis to the noise measured in flight after takeoff where
vibration makes it larger, put in place of the configuration's for `replay` and `report`.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from redimu_gcs.cli.arguments import parse_window, recording_start, window_from_start
from redimu_gcs.cli.progress import phase
from redimu_gcs.estimation.calibration.allan import (
    random_walk_per_sqrt_h,
    wideband_sigma_from_random_walk,
)
from redimu_gcs.estimation.calibration.flight_noise import (
    MIN_FLIGHT_S,
    WINDOW_S,
    airborne_span,
    flight_sigma,
)
from redimu_gcs.estimation.calibration.imu_noise import (
    AXES,
    ImuNoise,
    imu_noises,
    imus_with_samples,
)
from redimu_gcs.estimation.calibration.stationary import (
    StationaryTest,
    StationaryWindows,
    Stretch,
    preflight_stretch,
    stationary_windows,
)
from redimu_gcs.estimation.paper import G0
from redimu_gcs.pipeline.configuration import SIGMA_RATE_HZ, Config, load_config
from redimu_gcs.pipeline.recordings import read_recording
from redimu_gcs.records.batch import InputError, Recording
from redimu_gcs.sinks.allan_rerun import allan_blueprint, log_allan
from redimu_gcs.sinks.part_file import write_whole
from redimu_gcs.sinks.rerun_sink import open_from_arguments
from redimu_gcs.sinks.saved_rrd import finish_saved, mark_saved_from, part_path

MIN_TAUS = 4
"""The noise fit needs this many octave averaging times: at least 17 samples."""
MIN_SAMPLES = 2 * 2 ** (MIN_TAUS - 1) + 1
MIN_STATIONARY_SHARE = 0.95
"""calibrate refuses a recording whose windows are stationary less often than this."""
MIN_STRETCH_S = 5.0
"""--auto-noise needs a stationary stretch at least this long before takeoff."""
SAMPLE_TIME_S = 1.0 / SIGMA_RATE_HZ


def stationary_test(config: Config) -> StationaryTest:
    init = config.initialization
    return StationaryTest(gyro_dps=float(init.get("rest_gyro_dps", 3.0)),
                          accel_tolerance_mps2=float(init.get("rest_accel_tolerance_mps2", 0.5)))


def _read(path: str) -> Recording:
    return read_recording(path)


# --- calibrate -----------------------------------------------------------------------------

def cmd_calibrate(args) -> int:
    started = time.perf_counter()
    config = load_config(args.config)
    window = parse_window(args.window)
    out = args.out or f"{Path(args.path).stem}-noise.yaml"
    _check_writable(out)
    with phase(f"calibrate: reading {args.path}"):
        rec = _read(args.path)
    t = rec.imu.time_s
    span = window_from_start(window, rec) or (float(t[0]), float(t[-1]) + 1e-6)
    with phase("calibrate: Allan deviation"):
        windows = _stationary_windows(rec, config, args.path, span)
        _require_static(args.path, windows, recording_start(rec))
        noises = calibrate_imus(rec, span, args.path)
    start = recording_start(rec)
    print(f"{args.path}: {len(rec.imu)} IMU samples, {len(noises)} IMUs, static from "
          f"{span[0] - start:.2f} s to {min(span[1], float(t[-1])) - start:.2f} s from the "
          "start")
    print(format_noise_table(noises, config))
    text = noise_yaml(config, noises, rec.path, span, out)
    write_whole(out, lambda f: f.file.write(text))
    print(f"wrote the noise block to {out} (use it with --config {out})")
    _log_to_viewer(args, noises, config)
    print(f"calibrate took {time.perf_counter() - started:.1f} s")
    return 0


def _stationary_windows(rec: Recording, config: Config, path: str,
                        span: tuple[float, float] | None = None) -> StationaryWindows:
    try:
        return stationary_windows(rec.imu, rec.imu_count, stationary_test(config), span)
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None


def _require_static(path: str, windows: StationaryWindows, start: float) -> None:
    """InputError unless static; its spans in s from the recording's start (--window's)."""
    share = float(np.mean(windows.stationary))
    if share >= MIN_STATIONARY_SHARE:
        return
    moving = windows.runs(False)
    first = (f"first from {moving[0][0] - start:.1f} s to {moving[0][1] - start:.1f} s"
             if moving else "")
    raise InputError(f"{path}: not a static recording: moving in {100 * (1 - share):.0f}% of "
                     f"the {windows.window_s:g} s windows, {first} (give --window START:END "
                     "on a static part, or use replay/report --auto-noise on a flight log)")


def calibrate_imus(rec: Recording, span, path: str) -> list[ImuNoise]:
    """Every IMU with samples, over span [start_s, end_s); InputError when there is none or
    one has too few samples for the fit."""
    ks = imus_with_samples(rec.imu, rec.imu_count)
    if not ks:
        raise InputError(f"{path}: no IMU samples")
    for k in ks:
        rows = (rec.imu.imu == k) & (rec.imu.time_s >= span[0]) & (rec.imu.time_s < span[1])
        n = int(rows.sum())
        if n < MIN_SAMPLES:
            raise InputError(f"{path}: too short for an Allan deviation: IMU {k + 1} has {n} "
                             f"samples in {span[0]:g} s to {span[1]:g} s; the fit needs "
                             f"{MIN_TAUS} averaging times (at least {MIN_SAMPLES} samples)")
    return imu_noises(rec.imu, ks, span, SAMPLE_TIME_S)


def _check_writable(path: str) -> None:
    """Before the work: the output's folder exists and the file can be written (without
    creating it, so a failed run leaves nothing behind)."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise InputError(f"{path}: folder {folder} does not exist")
    target = Path(path) if Path(path).exists() else folder
    if Path(path).is_dir() or not os.access(target, os.W_OK):
        raise InputError(f"{path}: cannot write the noise YAML here")


# --- the table -----------------------------------------------------------------------------

def datasheet_sigma(config: Config, model: str):
    """(accel m/s^2, gyro rad/s) wide-band sigma at T_s = 0.02 s from the model's datasheet
    random walks in `imu_models` (eq. 7), or None when the model is not listed."""
    entry = config.raw.get("imu_models", {}).get(model)
    if entry is None:
        return None
    vrw = entry.get("accel_random_walk_mps_per_sqrt_h")
    arw = entry.get("gyro_random_walk_deg_per_sqrt_h")
    for key, value in (("accel_random_walk_mps_per_sqrt_h", vrw),
                       ("gyro_random_walk_deg_per_sqrt_h", arw)):
        if value is not None and not value > 0:
            raise InputError(f"{config.path}: imu_models.{model}.{key}: must be positive")
    accel = None if vrw is None else float(wideband_sigma_from_random_walk(vrw, SAMPLE_TIME_S))
    gyro = (None if arw is None else
            float(np.deg2rad(wideband_sigma_from_random_walk(arw, SAMPLE_TIME_S))))
    return accel, gyro


def _bias_text(noise: ImuNoise, a: int) -> str:
    b, tau = noise.terms.bias_instability[a], noise.terms.bias_tau_s[a]
    value = b / G0 * 1e3 if a < 3 else np.rad2deg(b) * 3600.0
    mark = "<" if noise.terms.bias_at_edge[a] else " "
    return f"{mark}{value:9.4g} {'mg   ' if a < 3 else 'deg/h'} at {tau:7.1f} s"


def _walk_text(noise: ImuNoise, a: int) -> str:
    k = noise.terms.rate_random_walk[a]
    if not np.isfinite(k):
        return "    not seen"
    value = k * 60.0 if a < 3 else np.rad2deg(k) * 3600.0 * 60.0
    return f"{value:12.4g}"


def format_noise_table(noises: list[ImuNoise], config: Config) -> str:
    """Per IMU and axis: the paper's wide-band sigma (config units), the random walk N,
    bias instability, rate random walk, and the datasheet's sigma (eq. 7, Table 3)."""
    lines = ["Allan deviation noise terms (sigma_wb: the -1/2 line at T_s = 0.02 s, per sample "
             "at 50 Hz as Table 2;",
             "  N: velocity/angle random walk; B: bias instability ('<': the curve still falls "
             "at its longest tau);",
             "  K: rate random walk, accel m/s^2/sqrt(h), gyro deg/h/sqrt(h); datasheet: Table 1 "
             "random walk through eq. 7)"]
    for noise in noises:
        imu = config.imu(noise.imu)
        tau = noise.curve.tau_s
        gaps = f"{noise.gaps} gaps" if noise.gaps else "no gaps"
        lines += ["", f"IMU {noise.imu + 1} ({imu.model}): {noise.sample_count} samples at "
                  f"{noise.rate_hz:g} Hz over {noise.duration_s:.1f} s, {gaps}; taus "
                  f"{tau[0]:g} s to {tau[-1]:g} s; sigma_wb good to about "
                  f"{100 * noise.sigma_relative_error:.2g}%",
                  f"  {'axis':<5}{'sigma_wb':>14}  {'N':>20}  {'B':>25}  {'K':>12}  "
                  "datasheet sigma_wb"]
        sheet = datasheet_sigma(config, imu.model)
        rw = random_walk_per_sqrt_h(noise.terms.white)
        for a, axis in enumerate(AXES):
            s = noise.sigma[a]
            if a < 3:
                wb, n = f"{s / G0:10.6f} g   ", f"{rw[a]:10.4f} m/s/sqrt(h)"
                ds = sheet[0] / G0 if sheet and sheet[0] is not None else None
            else:
                wb, n = f"{np.rad2deg(s):10.4f} deg/s", f"{np.rad2deg(rw[a]):10.4f} deg/sqrt(h)"
                ds = np.rad2deg(sheet[1]) if sheet and sheet[1] is not None else None
            ds_text = (f"{ds:.4g} (measured {s / (ds * G0 if a < 3 else np.deg2rad(ds)):.2f}x)"
                       if ds is not None else "(model not in imu_models)")
            lines.append(f"  {axis:<5}{wb:>14}  {n:>20}  {_bias_text(noise, a):>25}  "
                         f"{_walk_text(noise, a):>12}  {ds_text}")
    return "\n".join(lines)


# --- the YAML noise block ------------------------------------------------------------------

def _extends_target(config: Config, out: str) -> str:
    if config.path == "config/default.yaml":  # the embedded default's name
        return "default"
    base = os.path.abspath(config.path)
    try:
        return os.path.relpath(base, os.path.dirname(os.path.abspath(out)))
    except ValueError:  # another drive
        return base


def _sig(x: float) -> float:
    return float(f"{x:.6g}")


def calibrated_imus(config: Config, sigmas: dict[int, np.ndarray]) -> list[dict]:
    """The configuration's `imus` entries with the calibrated sigmas (k: (6,) SI) in place;
    an IMU the configuration lacks gets the entry it falls back to, renamed."""
    entries = {}
    for k in sorted(sigmas):
        base = config.imu(k)
        entries[k] = {
            "id": k, "name": base.name if base.id == k else f"IMU {k + 1}",
            "model": base.model, "mounting_rpy_deg": [float(v) for v in base.mounting_rpy_deg],
            "sigma": {"accel_g": [_sig(v / G0) for v in sigmas[k][:3]],
                      "gyro_dps": [_sig(np.rad2deg(v)) for v in sigmas[k][3:]]},
            "range": {"accel_g": _sig(base.accel_range_mps2 / G0),
                      "gyro_dps": _sig(np.rad2deg(base.gyro_range_rps))},
        }
    for i, item in enumerate(config.raw["imus"]):
        k = item.get("id", i)
        if k not in entries:
            entries[k] = item
    return [entries[k] for k in sorted(entries)]


def noise_yaml(config: Config, noises: list[ImuNoise], source: str, span, out: str) -> str:
    """A configuration that `extends` the one calibrated with and replaces its `imus`."""
    head = [f"# IMU noise from a static recording: redimu-gcs calibrate {source}",
            f"# span {span[0]:.2f} s to {span[1]:.2f} s; sigma = the Allan -1/2 line at "
            "T_s = 0.02 s (per sample at 50 Hz)."]
    for n in noises:
        head.append(f"# IMU {n.imu + 1}: {n.sample_count} samples at {n.rate_hz:g} Hz, "
                    f"sigma good to about {100 * n.sigma_relative_error:.2g}%")
    body = {"extends": _extends_target(config, out),
            "imus": calibrated_imus(config, {n.imu: n.sigma for n in noises})}
    return "\n".join(head) + "\n" + yaml.safe_dump(body, sort_keys=False,
                                                   default_flow_style=None)


def _log_to_viewer(args, noises: list[ImuNoise], config: Config) -> None:
    wanted = (args.save or args.connect or args.serve or args.serve_web
              or (not args.headless and (os.environ.get("DISPLAY")
                                         or os.environ.get("WAYLAND_DISPLAY"))))
    if not wanted:
        return

    to_part = argparse.Namespace(**{**vars(args), "save": args.save and part_path(args.save)})
    stream = open_from_arguments(to_part, "redimu-gcs-calibrate",
                                 blueprint=allan_blueprint([n.imu for n in noises]))
    try:
        mark_saved_from(stream, "calibrate", args.path)
        with phase(f"calibrate: saving {args.save}" if args.save
                   else "calibrate: sending to the viewer"):
            log_allan(stream, noises, [config.imu(n.imu).model for n in noises])
    finally:
        finish_saved(stream, args.save)
    if args.save:
        print(f"saved the Allan curves to {args.save} (open it with: rerun {args.save})")


# --- --auto-noise ----------------------------------------------------------------------------

def auto_noise_config(rec: Recording, config: Config) -> Config:
    """The configuration with each IMU's sigmas from the log itself: per axis, the larger
    of the static floor (the Allan deviation over the stationary stretch before takeoff,
    the paper's method) and the in-flight level (estimation/flight_noise.py, over the
    airborne part). Prints the stretch, what it limits, both figures and which one each
    IMU's Q got. InputError when there is no stretch of MIN_STRETCH_S."""
    windows = _stationary_windows(rec, config, rec.path)
    stretch = preflight_stretch(windows)
    if stretch is None or stretch.duration_s < MIN_STRETCH_S:
        found = "none" if stretch is None else f"only {stretch.duration_s:.1f} s"
        raise InputError(f"{rec.path}: --auto-noise: no stationary stretch of "
                         f"{MIN_STRETCH_S:g} s before takeoff ({found})")
    noises = calibrate_imus(rec, (stretch.start_s, stretch.end_s), rec.path)
    airborne = airborne_span(windows) if np.isfinite(stretch.takeoff_s) else None
    flight = {n.imu: None if airborne is None else
              flight_sigma(rec.imu, n.imu, airborne, SIGMA_RATE_HZ) for n in noises}
    print(auto_noise_summary(stretch, noises, flight, airborne, config))
    sigmas = {n.imu: n.sigma if flight[n.imu] is None else np.maximum(n.sigma, flight[n.imu])
              for n in noises}
    imus = [replace(config.imu(k), id=k, sigma=sigmas[k]) for k in sorted(sigmas)]
    others = [imu for imu in config.imus if imu.id not in sigmas]
    return replace(config, imus=sorted(imus + others, key=lambda imu: imu.id))


def _times(v: float) -> str:
    return f"{v:.2g}" if v < 10 else f"{v:.0f}"


def _sigma_text(s: np.ndarray) -> str:
    return (f"accel {', '.join(f'{v / G0:.5f}' for v in s[:3])} g, "
            f"gyro {', '.join(f'{np.rad2deg(v):.4f}' for v in s[3:])} deg/s")


def _q_source(floor: np.ndarray, flight: np.ndarray | None) -> str:
    used = 0 if flight is None else int(np.sum(flight > floor))
    if used == len(floor):
        return "the in-flight level"
    if used == 0:
        return "the static floor"
    return f"the in-flight level on {used} of {len(floor)} axes, the static floor on the rest"


def auto_noise_summary(stretch: Stretch, noises: list[ImuNoise], flight: dict,
                       airborne: tuple[float, float] | None, config: Config) -> str:
    """What --auto-noise found: the stretch and its limits; per IMU the static floor, the
    in-flight level (flight: IMU -> (6,) or None) and which one Q uses; and why."""
    n = min(x.sample_count for x in noises)
    longest = min(x.curve.tau_s[-1] for x in noises)
    err_long = max(x.curve.relative_error[-1] for x in noises)
    takeoff = (f"takeoff at {stretch.takeoff_s:.1f} s" if np.isfinite(stretch.takeoff_s)
               else "no takeoff seen")
    lines = [f"  auto-noise: stationary stretch {stretch.start_s:.1f} s to {stretch.end_s:.1f} s "
             f"({stretch.duration_s:.1f} s, {takeoff}), {n} samples per IMU",
             f"    limits: each sigma is good to about +-{100 / np.sqrt(2 * n):.1f}% "
             f"(1/sqrt(2N)); the Allan curve reaches only {longest:.1f} s (+-{100 * err_long:.0f}% "
             "there), so bias instability and rate random walk are not resolved"]
    if airborne is not None:
        lines.append(f"    in flight ({airborne[0]:.1f} s to {airborne[1]:.1f} s): "
                     "sample-to-sample noise, std(diff) / sqrt(2) per sample at "
                     f"{SIGMA_RATE_HZ:g} Hz, the median over {WINDOW_S:g} s windows; Q takes "
                     "the larger of it and the static floor")
    ratios = []
    for x in noises:
        base = config.imu(x.imu).sigma
        f = flight[x.imu]
        lines.append(f"    IMU {x.imu + 1}: static floor {_sigma_text(x.sigma)}")
        if f is not None:
            r = f / x.sigma
            ratios.append(r)
            lines.append(f"           in flight    {_sigma_text(f)} "
                         f"({_times(np.min(r))}-{_times(np.max(r))}x the floor)")
        lines.append(f"           Q: {_q_source(x.sigma, f)} (config: {base[0] / G0:.5f} g, "
                     f"{np.rad2deg(base[3]):.4f} deg/s on x)")
    lo = min((np.min(r) for r in ratios), default=np.nan)
    hi = max((np.max(r) for r in ratios), default=np.nan)
    if not ratios:
        why = ("no takeoff seen" if airborne is None
               else f"less than {MIN_FLIGHT_S:g} s of it per IMU")
        lines.append(f"    no in-flight level ({why}): Q is the static floor")
    elif hi < 2.0:
        lines.append(f"    in flight the noise is at most {_times(hi)}x the static floor: the "
                     "flight adds little noise")
    else:
        lines.append(f"    after takeoff the IMUs' sample-to-sample noise is {_times(lo)}-"
                     f"{_times(hi)}x the static floor (vibration): the floor is the sensors' "
                     "own noise, not the noise the filter sees in flight, so Q takes the "
                     "in-flight level there")
    return "\n".join(lines)
