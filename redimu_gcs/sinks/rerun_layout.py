"""The Rerun viewer layout (DESIGN.md section 3): entity paths, the vehicle body, the blueprint.

Entity paths (one function or constant each, so no other module spells a path):
    /world                                   NED frame, static, RIGHT_HAND_Z_DOWN
    /world/vehicle/<estimator>               Transform3D, quaternion x,y,z,w body FRD -> NED
    /world/vehicle/<estimator>/body          static body geometry (opaque for the primary)
    /world/vehicle/<estimator>/label         static, its name above the fin
    /attitude/<estimator>/{roll,pitch,yaw}   Scalars, deg; yaw in (-180, 180]
    /instrument/...                          the primary's artificial horizon (instrument.py)
    /imu/<k>/{accel,gyro}                    Scalars x,y,z, m/s^2 and rad/s, body FRD: the
                                             samples (replay) or each epoch's mean (live)
    /residuals/<k>/{accel,gyro}              IMU k's windowed residual against the consensus
                                             of the others, Scalars x,y,z (m/s^2, deg/s)
    /residuals/<k>/statistic                 its excess statistic T, Scalars accel,gyro
                                             (fault at fdi.fault_level)
    /residuals/<k>/noise                     its residual spread over its usual level,
                                             Scalars accel,gyro (estimation/fdi.py)
    /residuals/gps_nis/<estimator>           GPS normalised innovation squared per filter
    /residuals/gps_nis_band/{low,high}       its two-sided 95% chi-square band at each fix
                                             (2 or 3 degrees of freedom)
    /faults/<k>                              StateChange (healthy, suspect, faulty, stale,
                                             missing), logged only when it changes
    /faults/<k>/reason                       TextLog: each change with its reason
    /thresholds/<name>                       Scalars: the fault detection's thresholds
    /gps/velocity/{n,e,d}                    Scalars, m/s NED
    /gps/track                               Points3D, m NED from the first fix with a position
    /pipeline/{latency_ms,queue_depth,dropped,refused,estimator_failed}  Scalars
    /links/<link>                            StateChange of a link ("up", "lost", "back"),
                                             and its rate_hz
    /link_notices                            TextLog: a link's notice (two senders, ...)
    /reference/<source>/{roll,pitch,yaw}     the autopilot's own estimates, one per source
                                             ("ATT", "AHR2", "EKF3 core 0", "AHRS2"), Scalars
                                             deg; yaw in (-180, 180]
    /reference/events                        TextLog: its lane switches and EKF messages

<k> is the IMU number from 1, as in the estimator names imu1..imuN (IMU index k - 1).
"reference" names the attitude reference (the autopilot's estimate, or truth in a sim).
Every time-varying entity is on TIMELINE, s since the recording's first epoch, and where the
GPS week is known also on UTC_TIMELINE (view_clock.py).
Series names and colours live in the blueprint, not in the data.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from redimu_gcs.estimation.fdi.monitor import STATES
from redimu_gcs.sinks.instrument import instrument_view

TIMELINE = "time"
UTC_TIMELINE = "utc"
REFERENCE = "reference"
WORLD = "/world"
ATTITUDE_AXES = ("roll", "pitch", "yaw")
IMU_SENSORS = ("accel", "gyro")
BODY_AXES = ("x", "y", "z")
NED_AXES = ("n", "e", "d")
GPS_TRACK = "/gps/track"
PIPELINE_LATENCY = "/pipeline/latency_ms"
PIPELINE_QUEUE_DEPTH = "/pipeline/queue_depth"
PIPELINE_DROPPED = "/pipeline/dropped"
PIPELINE_REFUSED = "/pipeline/refused"
PIPELINE_FAILED = "/pipeline/estimator_failed"
FAULT_STATES = STATES
FAULT_COLORS = ((60, 180, 60), (240, 170, 30), (214, 39, 40), (150, 110, 190), (150, 150, 150))
LINK_STATES = ("up", "back", "lost")
LIVE_WINDOW_S = 30.0


def part(name: str) -> str:
    """One entity path part for a free-form name ("m3:1+2+4", a link string), escaped."""
    return rr.escape_entity_path_part(name)


def vehicle_path(estimator: str) -> str:
    return f"{WORLD}/vehicle/{part(estimator)}"


def body_path(estimator: str) -> str:
    return f"{vehicle_path(estimator)}/body"


def label_path(estimator: str) -> str:
    """Static: the estimator's name beside its outline in 3D."""
    return f"{vehicle_path(estimator)}/label"


def attitude_path(estimator: str, axis: str) -> str:
    return f"/attitude/{part(estimator)}/{axis}"


def imu_sensor_path(imu: int, sensor: str) -> str:
    """imu: IMU index from 0 (shown as its number from 1); three series x, y, z."""
    return f"/imu/{imu + 1}/{sensor}"


def residual_path(imu: int, sensor: str) -> str:
    """Three series (x, y, z) in one entity: one send per IMU and sensor."""
    return f"/residuals/{imu + 1}/{sensor}"


def residual_statistic_path(imu: int) -> str:
    """Two series: accel, gyro."""
    return f"/residuals/{imu + 1}/statistic"


def residual_noise_path(imu: int) -> str:
    """Two series: accel, gyro."""
    return f"/residuals/{imu + 1}/noise"


def gps_nis_path(estimator: str) -> str:
    return f"/residuals/gps_nis/{part(estimator)}"


def gps_nis_band_path(side: str) -> str:
    """side: "low" or "high"."""
    return f"/residuals/gps_nis_band/{side}"


NIS_VIEW_MAX = 30.0
"""Top of the GPS NIS pane: about three times the 95% band's top for a full fix, so a
consistent filter's NIS is readable; Method 2's, whose covariance collapses to NIS of
thousands (docs/method2.md), gets a pane of its own."""


def collapses(name: str) -> bool:
    """The paper's Method 2 as it describes it (`m2`, `m2f`, `m2:1+2`, not `m2c`)."""
    label = name.partition(":")[0]
    return label in ("m2", "m2f")


def fault_path(imu: int) -> str:
    return f"/faults/{imu + 1}"


def fault_reason_path(imu: int) -> str:
    """TextLog: each health change of the IMU with its reason."""
    return f"{fault_path(imu)}/reason"


STATISTIC_VIEW_MAX = 100.0
"""Top of the fault statistic's pane: 2.5x the default fault level, so the thresholds and a
healthy IMU's statistic are readable; a fault's hundreds go off the top."""
THRESHOLD_NAMES = {"suspect": "suspect", "fault": "fault", "accel_high": "tolerance",
                   "accel_low": "-tolerance", "gyro_high": "tolerance",
                   "gyro_low": "-tolerance", "noise": "noise level"}


def threshold_path(name: str) -> str:
    """One of THRESHOLD_NAMES' lines, Scalars."""
    return f"/thresholds/{name}"


def threshold_values(fdi) -> dict[str, float]:
    """{threshold_path: value} from the fault detection's settings (FdiSettings): the
    statistic's suspect and fault levels, the residuals' tolerance floors (m/s^2, deg/s;
    a fraction of the signal adds to them) and the noise level."""
    values = {"suspect": fdi.suspect_level, "fault": fdi.fault_level,
              "accel_high": fdi.accel_tolerance_mps2, "gyro_high": fdi.gyro_tolerance_dps,
              "noise": fdi.noise_level}
    values["accel_low"], values["gyro_low"] = -values["accel_high"], -values["gyro_high"]
    return {threshold_path(k): float(v) for k, v in values.items()}


def gps_velocity_path(axis: str) -> str:
    return f"/gps/velocity/{axis}"


LINKS = "/links"
LINK_NOTICES = "/link_notices"
"""TextLog: what a link's driver found and named once (two senders on one link, ...)."""


def link_path(link: str) -> str:
    return f"{LINKS}/{part(link)}"


REFERENCE_ROOT = "/reference"
REFERENCE_EVENTS = f"{REFERENCE_ROOT}/events"


def reference_path(source: str, axis: str) -> str:
    """source: the autopilot's name of an estimate ("ATT", "EKF3 core 1"), escaped."""
    return f"{REFERENCE_ROOT}/{part(source)}/{axis}"


def euler_to_quaternion(euler_rad: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw (3-2-1, rad) -> (..., 4) quaternion x, y, z, w.

    The quaternion rotates body FRD into NED: q = qz(yaw) qy(pitch) qx(roll), the same
    rotation as estimation.model.rotation_body_to_ned. The only Euler-to-quaternion
    conversion of the package (Rerun wants x, y, z, w).
    """
    half = 0.5 * np.asarray(euler_rad, dtype=float)
    cr, cp, cy = np.cos(half[..., 0]), np.cos(half[..., 1]), np.cos(half[..., 2])
    sr, sp, sy = np.sin(half[..., 0]), np.sin(half[..., 1]), np.sin(half[..., 2])
    return np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=-1)


def yaw_deg(yaw_rad: np.ndarray) -> np.ndarray:
    """Yaw in degrees in (-180, 180], as in the export."""
    return -((-np.rad2deg(yaw_rad) + 180.0) % 360.0 - 180.0)


def attitude_deg(x: np.ndarray) -> np.ndarray:
    """(E, 6) state [vn, ve, vd, roll, pitch, yaw] (rad) -> (E, 3) roll, pitch, yaw in deg."""
    x = np.asarray(x, dtype=float)
    return np.column_stack([np.rad2deg(x[:, 3]), np.rad2deg(x[:, 4]), yaw_deg(x[:, 5])])


# --- colours (blueprint and body geometry) ---------------------------------------------

_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
            (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (127, 127, 127)]
"""Series colours by the estimator's place in the run (the default primary, m1f, 8th)."""
REFERENCE_COLOR = (20, 20, 20)
AXIS_COLORS = {"x": (230, 60, 60), "y": (60, 180, 60), "z": (60, 90, 230),
               "n": (230, 60, 60), "e": (60, 180, 60), "d": (60, 90, 230)}
GHOST_ALPHA = 70


def estimator_color(estimators: list[str], name: str) -> tuple[int, int, int]:
    if name == REFERENCE:
        return REFERENCE_COLOR
    return _PALETTE[estimators.index(name) % len(_PALETTE)] if name in estimators else _PALETTE[-1]


# --- static data ------------------------------------------------------------------------

# A small aircraft in body FRD, metres: fuselage, wing, tail plane, fin (centres, half sizes).
_BODY_CENTERS = [(0.0, 0.0, 0.0), (0.05, 0.0, -0.02), (-0.42, 0.0, -0.02), (-0.42, 0.0, -0.1)]
_BODY_HALF_SIZES = [(0.5, 0.07, 0.07), (0.12, 0.6, 0.015), (0.06, 0.2, 0.012),
                    (0.06, 0.012, 0.1)]


def log_world(rec: rr.RecordingStream) -> None:
    """The NED frames (static): the world the vehicles turn in, and the GPS track's."""
    rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
    rec.log(GPS_TRACK, rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)


def log_bodies(rec: rr.RecordingStream, estimators: list[str], primary: str,
               reference: bool = False) -> None:
    """Static body geometry: the primary opaque with its axes, the others as translucent
    wireframe ghosts in their series colour. Call again to switch the primary."""
    names = list(estimators) + ([REFERENCE] if reference else [])
    for name in names:
        r, g, b = estimator_color(list(estimators), name)
        is_primary = name == primary
        rec.log(body_path(name), rr.Boxes3D(
            centers=_BODY_CENTERS, half_sizes=_BODY_HALF_SIZES,
            colors=[(r, g, b, 255 if is_primary else GHOST_ALPHA)],
            fill_mode="solid" if is_primary else "majorwireframe"), static=True)
        rec.log(vehicle_path(name), rr.TransformAxes3D(0.8 if is_primary else 0.0), static=True)
        rec.log(label_path(name), rr.Points3D(  # above the fin, stacked: one per estimator
            [(-0.45, 0.0, -0.25 - 0.16 * names.index(name))], radii=[0.005],
            colors=[(r, g, b)], labels=[name], show_labels=True), static=True)


# --- blueprint --------------------------------------------------------------------------

def _scrolling(window_s: float | None):
    if window_s is None:
        return None
    return rrb.VisibleTimeRange(TIMELINE,
                                start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
                                end=rrb.TimeRangeBoundary.cursor_relative())


def _line(color, name: str) -> rr.SeriesLines:
    return rr.SeriesLines(colors=[color], names=[name])


def _lines(colors, names) -> rr.SeriesLines:
    return rr.SeriesLines(colors=list(colors), names=list(names))


def imu_labels(labels: list[str] | None, imu_count: int) -> list[str]:
    """Each IMU's label in the view ("IMU 3 (ADIS16405)"), "IMU k" where none is given."""
    labels = list(labels or [])
    return [labels[k] if k < len(labels) else f"IMU {k + 1}" for k in range(imu_count)]


_IMU_PALETTE = _PALETTE[4:] + _PALETTE[:4]
THRESHOLD_COLOR = (214, 39, 40)
SUSPECT_COLOR = (240, 170, 30)


def default_blueprint(estimators: list[str], imu_count: int, primary: str,
                      reference: bool = False,
                      window_s: float | None = LIVE_WINDOW_S,
                      labels: list[str] | None = None) -> rrb.Blueprint:
    """The operator's screen: the primary's attitude instrument and 3D view, each IMU's
    health row and the links; roll, pitch, yaw of every estimator (and the reference); the
    fault detection's statistic, residuals and noise, each in its own unit with its
    thresholds; GPS NIS with its band, GPS velocity and track; why each IMU's health
    changed; the pipeline. Opens on TIMELINE, following the newest data.

    window_s: plots show the last window_s seconds before the time cursor (they scroll
    when live); None shows the whole recording. labels: each IMU's name and model.
    """
    scroll = _scrolling(window_s)
    names = list(estimators) + ([REFERENCE] if reference else [])
    labels = imu_labels(labels, imu_count)

    def attitude_view(axis: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            name=f"{axis} (deg)", origin="/attitude",
            contents=[attitude_path(n, axis) for n in names],
            overrides={attitude_path(n, axis): _line(estimator_color(list(estimators), n), n)
                       for n in names},
            time_ranges=scroll)

    colors = list(estimators)
    band = {gps_nis_band_path(side): _line((150, 150, 150), f"95% band {side}")
            for side in ("low", "high")}

    def nis_view(title: str, members: list[str], axis=None) -> rrb.TimeSeriesView:
        lines = {gps_nis_path(n): _line(estimator_color(colors, n), n) for n in members}
        return rrb.TimeSeriesView(name=title, origin="/residuals",
                                  contents=[*lines, *band], overrides={**lines, **band},
                                  axis_y=axis, time_ranges=scroll)

    def fdi_view(title: str, sensor: str, axis_names, threshold_names,
                 axis=None) -> rrb.TimeSeriesView:
        """Every IMU's `sensor` series (`accel` or `gyro` residuals, or `statistic`,
        `noise`) in one pane, with the thresholds `threshold_names`."""
        path = {"statistic": residual_statistic_path, "noise": residual_noise_path}.get(
            sensor, lambda k: residual_path(k, sensor))
        paths = {path(k): _lines(
            [_IMU_PALETTE[k % len(_IMU_PALETTE)]] * len(axis_names),
            [f"{labels[k]} {a}" for a in axis_names]) for k in range(imu_count)}
        limits = {threshold_path(t): _line(
            SUSPECT_COLOR if t == "suspect" else THRESHOLD_COLOR, THRESHOLD_NAMES[t])
            for t in threshold_names}
        return rrb.TimeSeriesView(name=title, origin="/",
                                  contents=[*paths, *limits], overrides={**paths, **limits},
                                  axis_y=axis, time_ranges=scroll)

    steady = [n for n in estimators if not collapses(n)]
    gps = [nis_view("GPS NIS and its 95% band", steady,
                    rrb.ScalarAxis(range=(0.0, NIS_VIEW_MAX)))]
    if len(steady) < len(estimators):
        gps.append(nis_view("GPS NIS, Method 2 (collapses: docs/method2.md)",
                            [n for n in estimators if collapses(n)]))
    gps += [
        rrb.TimeSeriesView(
            name="GPS velocity (m/s)", origin="/gps/velocity",
            overrides={gps_velocity_path(a): _line(AXIS_COLORS[a], f"v{a}") for a in NED_AXES},
            time_ranges=scroll),
        rrb.Spatial3DView(name="GPS track (m, NED)", origin=GPS_TRACK,
                          time_ranges=rrb.VisibleTimeRange(
                              TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                              end=rrb.TimeRangeBoundary.cursor_relative())),
    ]
    fdi = [
        fdi_view("fault statistic T (isolated above 'fault')", "statistic",
                 ("accel", "gyro"), ("suspect", "fault"),
                 rrb.ScalarAxis(range=(0.0, STATISTIC_VIEW_MAX))),
        fdi_view("accel residual (m/s²)", "accel", BODY_AXES, ("accel_high", "accel_low")),
        fdi_view("gyro residual (deg/s)", "gyro", BODY_AXES, ("gyro_high", "gyro_low")),
        fdi_view("noise over its usual level", "noise", ("accel", "gyro"), ("noise",)),
    ]
    imus = [rrb.TimeSeriesView(
        name=f"{labels[k]} {sensor} ({'m/s²' if sensor == 'accel' else 'rad/s'})",
        origin=imu_sensor_path(k, sensor),
        overrides={imu_sensor_path(k, sensor): _lines(
            [AXIS_COLORS[a] for a in BODY_AXES], BODY_AXES)},
        time_ranges=scroll) for k in range(imu_count) for sensor in IMU_SENSORS]
    pipeline = rrb.TimeSeriesView(
        name="pipeline", origin="/pipeline",
        contents=[PIPELINE_LATENCY, PIPELINE_QUEUE_DEPTH, PIPELINE_DROPPED],
        overrides={PIPELINE_LATENCY: _line((230, 60, 60), "latency ms"),
                   PIPELINE_QUEUE_DEPTH: _line((60, 90, 230), "queue depth"),
                   PIPELINE_DROPPED: _line((120, 120, 120), "dropped")},
        time_ranges=scroll)
    states = [rr.StateConfiguration(
        values=[*FAULT_STATES, *LINK_STATES],
        colors=[*FAULT_COLORS, (60, 180, 60), (120, 200, 120), (214, 39, 40)])]
    health = [rrb.StateTimelineView(name=labels[k], origin=fault_path(k),
                                    contents=[fault_path(k)], defaults=states,
                                    time_ranges=scroll) for k in range(imu_count)]
    health.append(rrb.StateTimelineView(name="links", origin=LINKS, contents=[f"{LINKS}/**"],
                                        defaults=states, time_ranges=scroll))
    reasons = rrb.TextLogView(name="why each IMU's health changed", origin="/faults",
                              contents=[fault_reason_path(k) for k in range(imu_count)])
    notices = rrb.TextLogView(name="what the links found", origin=LINK_NOTICES,
                              contents=[LINK_NOTICES])
    autopilot = [
        rrb.TimeSeriesView(name="the autopilot's own estimates (deg)", origin=REFERENCE_ROOT,
                           contents=[f"{REFERENCE_ROOT}/**"], time_ranges=scroll),
        rrb.TextLogView(name="the autopilot's EKF messages", origin=REFERENCE_EVENTS,
                        contents=[REFERENCE_EVENTS])]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Vertical(
                    instrument_view(primary),
                    rrb.Spatial3DView(name=f"{primary} in 3D (the others as outlines)",
                                      origin=WORLD, eye_controls=rrb.EyeControls3D(
                                          position=(-3.5, 0.0, -1.2), eye_up=(0.0, 0.0, -1.0),
                                          look_target=(0.0, 0.0, 0.0)))),
                rrb.Vertical(*(attitude_view(a) for a in ATTITUDE_AXES)),
                rrb.Vertical(rrb.Tabs(*fdi), rrb.Tabs(*gps),
                             rrb.Tabs(reasons, notices, *autopilot, pipeline, *imus)),
                column_shares=[2, 2, 2]),
            rrb.Horizontal(*health),  # a status strip: one row per IMU, then the links
            row_shares=[5, 1]),
        rrb.TimePanel(timeline=TIMELINE, play_state="following"),  # the newest data
        collapse_panels=True)
