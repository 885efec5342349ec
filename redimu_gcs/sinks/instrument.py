"""The primary estimator's attitude instrument: an artificial horizon with roll, pitch and
yaw as numbers, drawn as a 2D view under INSTRUMENT.

View units are degrees of pitch; y points down the screen. Rolling right turns the sky
anticlockwise and pitching up moves the horizon down, as on a cockpit's attitude indicator.
The colours, widths and the aircraft symbol are static; each row sends only the moving
lines and the numbers.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

INSTRUMENT = "/instrument"
HALF_WIDTH_DEG, HALF_HEIGHT_DEG = 40.0, 30.0
FILL_DEG = 200.0
"""Half thickness of the sky and ground strips: they cover the view at any attitude."""
LADDER_DEG = (-20.0, -10.0, 10.0, 20.0)
LADDER_HALF_DEG = 8.0
SKY, GROUND = (70, 130, 200), (140, 95, 55)
_PARTS = ("sky", "ground", "ladder", "horizon", "aircraft", "readout")


def _path(name: str) -> str:
    return f"{INSTRUMENT}/{name}"


def horizon_geometry(roll_deg, pitch_deg) -> dict[str, np.ndarray]:
    """The moving lines for E attitudes (deg): {part: (E, strips, 2 points, xy)}."""
    roll = np.deg2rad(np.asarray(roll_deg, dtype=float))
    pitch = np.asarray(pitch_deg, dtype=float)
    along = np.stack([np.cos(roll), -np.sin(roll)], axis=-1)  # the horizon's direction
    down = np.stack([np.sin(roll), np.cos(roll)], axis=-1)  # towards the ground
    centre = pitch[:, None] * down

    def strip(offset, half_length):
        mid = centre + np.asarray(offset)[..., None] * down
        return np.stack([mid - half_length * along, mid + half_length * along], axis=1)

    far = 4 * FILL_DEG
    return {
        "sky": strip(np.full(len(pitch), -FILL_DEG), far)[:, None],
        "ground": strip(np.full(len(pitch), FILL_DEG), far)[:, None],
        "horizon": strip(np.zeros(len(pitch)), far)[:, None],
        "ladder": np.stack([strip(np.full(len(pitch), -d), LADDER_HALF_DEG)  # up: nose up
                            for d in LADDER_DEG], axis=1),
    }


def readout_labels(roll_deg, pitch_deg, yaw_deg) -> list[str]:
    """Three labels per row: roll, pitch, yaw in degrees."""
    return [text for r, p, y in zip(roll_deg, pitch_deg, yaw_deg)
            for text in (f"roll {r:+6.1f}°", f"pitch {p:+6.1f}°", f"yaw {y:+6.1f}°")]


def log_instrument_static(rec: rr.RecordingStream) -> None:
    """Colours, widths, draw order and the fixed aircraft symbol."""
    rec.log(_path("sky"), rr.LineStrips2D.from_fields(colors=[SKY], radii=[FILL_DEG],
                                                       draw_order=0.0), static=True)
    rec.log(_path("ground"), rr.LineStrips2D.from_fields(colors=[GROUND], radii=[FILL_DEG],
                                                          draw_order=0.0), static=True)
    rec.log(_path("ladder"), rr.LineStrips2D.from_fields(
        colors=[(235, 235, 235)], radii=[0.25], draw_order=1.0,
        labels=[f"{d:+.0f}" for d in LADDER_DEG], show_labels=True), static=True)
    rec.log(_path("horizon"), rr.LineStrips2D.from_fields(colors=[(255, 255, 255)],
                                                           radii=[0.4], draw_order=2.0),
            static=True)
    rec.log(_path("aircraft"), rr.LineStrips2D(
        [[(-18, 0), (-6, 0), (0, 4), (6, 0), (18, 0)]], colors=[(255, 210, 0)], radii=[0.8],
        draw_order=3.0), static=True)
    corner = (-HALF_WIDTH_DEG + 2, -HALF_HEIGHT_DEG + 3)
    rec.log(_path("readout"), rr.Points2D.from_fields(
        positions=[corner, (corner[0], corner[1] + 4), (corner[0], corner[1] + 8)],
        radii=[0.01], colors=[(255, 255, 255)], show_labels=True, draw_order=4.0),
        static=True)


def send_instrument(rec: rr.RecordingStream, indexes, attitude_deg: np.ndarray) -> None:
    """Rows of the instrument at `indexes` (TimeColumns) for attitude_deg (E, 3) roll,
    pitch, yaw."""
    att = np.asarray(attitude_deg, dtype=float)
    if len(att) == 0:
        return
    for part, strips in horizon_geometry(att[:, 0], att[:, 1]).items():
        e, k = strips.shape[:2]
        rec.send_columns(_path(part), indexes=indexes, columns=rr.LineStrips2D.columns(
            strips=list(strips.reshape(e * k, 2, 2))).partition([k] * e))
    rec.send_columns(_path("readout"), indexes=indexes, columns=rr.Points2D.columns(
        labels=readout_labels(*att.T)).partition([3] * len(att)))


def instrument_view(primary: str) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(
        name=f"{primary}: horizon, roll, pitch, yaw", origin=INSTRUMENT,
        visual_bounds=rrb.VisualBounds2D(x_range=[-HALF_WIDTH_DEG, HALF_WIDTH_DEG],
                                         y_range=[-HALF_HEIGHT_DEG, HALF_HEIGHT_DEG]))
