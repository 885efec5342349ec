"""The Rerun viewer layout (DESIGN.md section 3): entity paths, the vehicle body, the blueprint.

Entity paths (one function or constant each, so no other module spells a path):
    /world                                   NED frame, static, RIGHT_HAND_Z_DOWN
    /world/vehicle/<estimator>               Transform3D, quaternion x,y,z,w body FRD -> NED
    /world/vehicle/<estimator>/body          static body geometry (opaque for the primary)
    /attitude/<estimator>/{roll,pitch,yaw}   Scalars, deg; yaw in (-180, 180]
    /imu/<k>/{accel,gyro}/{x,y,z}            Scalars, m/s^2 and rad/s, body FRD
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
    /gps/velocity/{n,e,d}                    Scalars, m/s NED
    /gps/track                               Points3D, m NED from the first fix with a position
    /pipeline/{latency_ms,queue_depth,dropped,refused,estimator_failed}  Scalars
    /pipeline/links/<link>                   StateChange of a link ("up", "lost", "back")
    /reference/<source>/{roll,pitch,yaw}     the autopilot's own estimates, one per source
                                             ("ATT", "AHR2", "EKF3 core 0", "AHRS2"), Scalars
                                             deg; yaw in (-180, 180]
    /reference/events                        TextLog: its lane switches and EKF messages

<k> is the IMU number from 1, as in the estimator names imu1..imuN (IMU index k - 1).
"reference" names the attitude reference (the autopilot's estimate, or truth in a sim).
Every time-varying entity is on one timeline, TIMELINE: s, GPS time of week when the run is
bound to GPS time, else the source clock (EstimateRun.time_s).
Series names and colours live in the blueprint, not in the data.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from redimu_gcs.estimation.fdi.monitor import STATES

TIMELINE = "time"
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


def attitude_path(estimator: str, axis: str) -> str:
    return f"/attitude/{part(estimator)}/{axis}"


def imu_path(imu: int, sensor: str, axis: str) -> str:
    """imu: IMU index from 0 (shown as its number from 1)."""
    return f"/imu/{imu + 1}/{sensor}/{axis}"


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


def gps_velocity_path(axis: str) -> str:
    return f"/gps/velocity/{axis}"


def link_path(link: str) -> str:
    return f"/pipeline/links/{part(link)}"


def reference_path(source: str, axis: str) -> str:
    """source: the autopilot's name of an estimate ("ATT", "EKF3 core 1"), escaped."""
    return f"/reference/{part(source)}/{axis}"


REFERENCE_EVENTS = "/reference/events"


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
            (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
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


# --- blueprint --------------------------------------------------------------------------

def _scrolling(window_s: float | None):
    if window_s is None:
        return None
    return rrb.VisibleTimeRange(TIMELINE,
                                start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
                                end=rrb.TimeRangeBoundary.cursor_relative())


def _line(color, name: str) -> rr.SeriesLines:
    return rr.SeriesLines(colors=[color], names=[name])


def default_blueprint(estimators: list[str], imu_count: int, primary: str,
                      reference: bool = False,
                      window_s: float | None = LIVE_WINDOW_S) -> rrb.Blueprint:
    """3D attitude, roll/pitch/yaw plots, residuals, fault and link timeline, GPS, pipeline.

    window_s: plots show the last window_s seconds before the time cursor (they scroll
    when live); None shows the whole recording.
    """
    scroll = _scrolling(window_s)
    names = list(estimators) + ([REFERENCE] if reference else [])

    def attitude_view(axis: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            name=f"{axis} (deg)", origin="/attitude",
            contents=[attitude_path(n, axis) for n in names],
            overrides={attitude_path(n, axis): _line(estimator_color(list(estimators), n), n)
                       for n in names},
            time_ranges=scroll)

    def imu_view(k: int, sensor: str) -> rrb.TimeSeriesView:
        unit = "m/s²" if sensor == "accel" else "rad/s"
        return rrb.TimeSeriesView(
            name=f"IMU {k + 1} {sensor} ({unit})", origin=f"/imu/{k + 1}/{sensor}",
            overrides={imu_path(k, sensor, a): _line(AXIS_COLORS[a], a) for a in BODY_AXES},
            time_ranges=scroll)

    colors = list(estimators)
    band = {gps_nis_band_path(side): _line((150, 150, 150), f"95% band {side}")
            for side in ("low", "high")}

    def nis_view(title: str, members: list[str], axis=None) -> rrb.TimeSeriesView:
        lines = {gps_nis_path(n): _line(estimator_color(colors, n), n) for n in members}
        return rrb.TimeSeriesView(name=title, origin="/residuals",
                                  contents=[*lines, *band], overrides={**lines, **band},
                                  axis_y=axis, time_ranges=scroll)

    steady = [n for n in estimators if not collapses(n)]
    residuals = [nis_view("GPS NIS and its 95% band", steady,
                          rrb.ScalarAxis(range=(0.0, NIS_VIEW_MAX)))]
    if len(steady) < len(estimators):
        residuals.append(nis_view("GPS NIS, Method 2 (collapses: docs/method2.md)",
                                  [n for n in estimators if collapses(n)]))
    residuals += [rrb.TimeSeriesView(name=f"IMU {k + 1} residuals", origin=f"/residuals/{k + 1}",
                                     time_ranges=scroll) for k in range(imu_count)]
    gps = [
        rrb.TimeSeriesView(
            name="GPS velocity (m/s)", origin="/gps/velocity",
            overrides={gps_velocity_path(a): _line(AXIS_COLORS[a], f"v{a}") for a in NED_AXES},
            time_ranges=scroll),
        rrb.Spatial3DView(name="GPS track (m, NED)", origin=GPS_TRACK,
                          time_ranges=rrb.VisibleTimeRange(
                              TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                              end=rrb.TimeRangeBoundary.cursor_relative())),
    ]
    pipeline = rrb.TimeSeriesView(
        name="pipeline", origin="/pipeline",
        contents=[PIPELINE_LATENCY, PIPELINE_QUEUE_DEPTH, PIPELINE_DROPPED],
        overrides={PIPELINE_LATENCY: _line((230, 60, 60), "latency ms"),
                   PIPELINE_QUEUE_DEPTH: _line((60, 90, 230), "queue depth"),
                   PIPELINE_DROPPED: _line((120, 120, 120), "dropped")},
        time_ranges=scroll)
    health = rrb.StateTimelineView(
        name="faults and links", origin="/", contents=["/faults/**", "/pipeline/links/**"],
        defaults=[rr.StateConfiguration(
            values=[*FAULT_STATES, *LINK_STATES],
            colors=[*FAULT_COLORS, (60, 180, 60), (120, 200, 120), (214, 39, 40)])],
        time_ranges=scroll)
    imus = [imu_view(k, s) for k in range(imu_count) for s in IMU_SENSORS]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name=f"attitude ({primary})", origin=WORLD),
                health, row_shares=[3, 1]),
            rrb.Vertical(*(attitude_view(a) for a in ATTITUDE_AXES)),
            rrb.Vertical(
                rrb.Tabs(*residuals, *imus),
                rrb.Tabs(*gps),
                pipeline, row_shares=[2, 2, 1]),
            column_shares=[2, 2, 2]),
        collapse_panels=True)
