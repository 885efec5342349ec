"""The truth of a simulated flight: a small fixed-wing circuit like the one in Rhudy et al. (2012).

The truth obeys exactly the kinematics the estimator uses, on a flat, non-rotating Earth
(no Earth rate, no transport rate):

    dV/dt = g_vec + C_nb(phi, theta, psi) f_b,      d(phi, theta, psi)/dt = E(phi, theta) omega_b

with V the NED velocity in m/s, 3-2-1 Euler angles in rad, f_b the body (FRD) specific force in
m/s^2, omega_b the body rates in rad/s and g_vec = [0, 0, 9.80665] m/s^2.

The flight is built from four smooth profiles, each a sum of quintic ramps (C2, so rates and
specific force are continuous with continuous derivatives): speed along the path V, flight-path
angle gamma, angle of attack alpha and bank phi. Heading follows the coordinated-turn rate
psi_dot = g tan(phi) / V, pitch is theta = gamma + alpha, and the velocity points along the
heading (no wind, no sideslip): V_ned = V [cos(gamma) cos(psi), cos(gamma) sin(psi), -sin(gamma)].
Rates and specific force come from the analytic derivatives of these profiles.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from redimu_gcs.estimation.paper import G0

from .frames import rotation_body_to_ned

GRAVITY_NED = np.array([0.0, 0.0, G0])
"""g_vec of the model, m/s^2 in NED."""

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3

# Durations of the manoeuvre building blocks, in s.
_ROTATE_S = 2.0  # pitch ramps: rotation, level-off, push-over, flare, de-rotation
_ROLL_IN_S = 2.0  # bank ramps of a turn
_DOUBLET_RAMP_S = 0.8
_DOUBLET_HOLD_S = 1.0
_MANEUVER_GAP_S = 3.0  # straight and level between manoeuvres
_LEG_MIN_S = 3.0  # shortest straight leg of the circuit
_APPROACH_DECEL_S = 4.0
_MIN_AIRSPEED_MPS = 1.0  # floor for g tan(phi)/V; bank is always 0 below flying speed


@dataclass(frozen=True)
class FlightPlan:
    """What the simulated aircraft flies. Angles in deg, speeds in m/s, heights in m, times in s.

    `turns` is 4 (a rectangular left- or right-hand circuit back to the runway) or 0 (take off,
    fly straight ahead, land straight ahead). Altitudes: `alt0_m` is the runway (MSL, m);
    `cruise_alt_m` is the height above it.
    """

    rest_start_s: float = 10.0
    rest_end_s: float = 4.0
    takeoff_roll_s: float = 8.0
    rollout_s: float = 8.0
    cruise_speed_mps: float = 20.0
    approach_speed_mps: float = 18.0
    climb_deg: float = 8.0
    descent_deg: float = 5.0
    cruise_alt_m: float = 60.0
    aoa_cruise_deg: float = 2.0
    aoa_approach_deg: float = 4.0
    turns: int = 4
    turn_bank_deg: float = 28.0
    left_hand_circuit: bool = True
    lateral_doublets: int = 4
    longitudinal_doublets: int = 4
    lateral_doublet_deg: float = 15.0
    longitudinal_doublet_deg: float = 5.0
    runway_heading_deg: float = 30.0
    lat0_deg: float = 39.65
    lon0_deg: float = -79.95
    alt0_m: float = 380.0


SHORT_FLIGHT_STEPS = (
    # cruise_alt_m, turns, lateral_doublets, longitudinal_doublets
    (40.0, 4, 4, 4),
    (30.0, 4, 2, 2),
    (20.0, 0, 2, 2),
    (10.0, 0, 1, 1),
    (10.0, 0, 1, 0),
    (10.0, 0, 0, 0),
)
"""How the default plan shrinks, step by step, when the requested duration is too short for it."""


@dataclass(frozen=True)
class Phase:
    """A named part of the flight, [start_s, end_s) in s."""

    name: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Truth:
    """The true state and true inertial signals of a flight, on a uniform time grid.

    time_s (n,) s from the start of the simulation; euler_rad (n, 3) roll, pitch, yaw (3-2-1)
    in rad with yaw wrapped to (-pi, pi]; yaw_continuous_rad (n,) the same yaw unwrapped;
    vel_ned (n, 3) m/s; pos_ned (n, 3) m from the start point; lat_deg, lon_deg (n,);
    alt_m (n,) MSL; accel (n, 3) specific force m/s^2 body FRD; gyro (n, 3) body rates rad/s.
    """

    time_s: np.ndarray
    euler_rad: np.ndarray
    yaw_continuous_rad: np.ndarray
    vel_ned: np.ndarray
    pos_ned: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    phases: tuple[Phase, ...] = ()
    plan: FlightPlan | None = None

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    def sample(self, times_s) -> Truth:
        """The truth at arbitrary times (s, within the grid), linearly interpolated."""
        t = np.atleast_1d(np.asarray(times_s, dtype=float))
        if t.size and (t.min() < self.time_s[0] - 1e-9 or t.max() > self.time_s[-1] + 1e-9):
            raise ValueError(f"times outside the truth's span "
                             f"[{self.time_s[0]}, {self.time_s[-1]}] s")

        def interp(y: np.ndarray) -> np.ndarray:
            if y.ndim == 1:
                return np.interp(t, self.time_s, y)
            return np.column_stack([np.interp(t, self.time_s, y[:, j]) for j in range(y.shape[1])])

        yaw = interp(self.yaw_continuous_rad)
        euler = np.column_stack([interp(self.euler_rad[:, 0]), interp(self.euler_rad[:, 1]),
                                 wrap_angle(yaw)])
        return Truth(t, euler, yaw, interp(self.vel_ned), interp(self.pos_ned),
                     interp(self.lat_deg), interp(self.lon_deg), interp(self.alt_m),
                     interp(self.accel), interp(self.gyro), self.phases, self.plan)

    def window_mean(self, t_end_s, window_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean specific force and body rate over (t_end - window, t_end], (n, 3) each.

        Exact for the piecewise-linear interpolant of the grid, whatever the window's phase.
        Needs the uniform grid of `build_truth`, not a Truth returned by `sample`.
        """
        t1 = np.asarray(t_end_s, dtype=float)
        both = (self._signal_integral(t1) - self._signal_integral(t1 - window_s)) / window_s
        return both[:, :3], both[:, 3:]

    @cached_property
    def _signals(self) -> np.ndarray:
        return np.hstack([self.accel, self.gyro])

    @cached_property
    def _signal_cumulative(self) -> np.ndarray:
        return cumulative_trapezoid(self._signals, self._step_s)

    @cached_property
    def _step_s(self) -> float:
        return float(self.time_s[1] - self.time_s[0])

    def _signal_integral(self, t: np.ndarray) -> np.ndarray:
        """Integral from time_s[0] to t of [accel, gyro], (n, 6)."""
        h = self._step_s
        signals = self._signals
        tau_all = t - self.time_s[0]
        if tau_all.min() < -1e-9 or tau_all.max() > self.duration_s + 1e-9:
            raise ValueError("IMU window outside the truth's span")
        i = np.clip(np.floor(tau_all / h).astype(np.int64), 0, len(self.time_s) - 2)
        tau = (tau_all - i * h)[:, None]
        y0, y1 = signals[i], signals[i + 1]
        return self._signal_cumulative[i] + tau * y0 + tau**2 / (2.0 * h) * (y1 - y0)


def wrap_angle(a):
    """Angle(s) in rad wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def cumulative_trapezoid(y: np.ndarray, h: float) -> np.ndarray:
    """Running integral of samples y (n, ...) spaced h apart, starting at 0."""
    out = np.zeros_like(y, dtype=float)
    np.cumsum(0.5 * h * (y[1:] + y[:-1]), axis=0, out=out[1:])
    return out


def build_truth(duration_s: float = 300.0, plan: FlightPlan | None = None,
                rate_hz: float = 1000.0) -> Truth:
    """The truth of a flight lasting exactly `duration_s` s, on a grid at `rate_hz`.

    With `plan=None` the default plan is used, shrunk by `SHORT_FLIGHT_STEPS` (lower altitude,
    fewer manoeuvres, no circuit) until it fits; the straight legs stretch to fill the rest.
    An explicit plan is flown as given, or a ValueError says how long it needs.
    """
    if plan is None:
        candidates = [FlightPlan()] + [
            replace(FlightPlan(), cruise_alt_m=alt, turns=turns, lateral_doublets=lat,
                    longitudinal_doublets=lon)
            for alt, turns, lat, lon in SHORT_FLIGHT_STEPS]
    else:
        candidates = [plan]
    needed = []
    for candidate in candidates:
        schedule = _fit_schedule(candidate, duration_s)
        if isinstance(schedule, _Schedule):
            return _evaluate(schedule, duration_s, rate_hz)
        needed.append(schedule)
    raise ValueError(f"a {duration_s:g} s flight is too short: the plan needs at least "
                     f"{min(needed):.1f} s")


class _Profile:
    """A scalar that is `initial` plus a sum of quintic ramps, each (start_s, duration_s, delta)."""

    def __init__(self, initial: float = 0.0):
        self.initial = initial
        self.ramps: list[tuple[float, float, float]] = []

    def ramp(self, start_s: float, duration_s: float, delta: float) -> None:
        self.ramps.append((start_s, duration_s, delta))

    def final(self) -> float:
        return self.initial + sum(r[2] for r in self.ramps)

    def value_and_rate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        value = np.full_like(t, self.initial)
        rate = np.zeros_like(t)
        for start, duration, delta in self.ramps:
            i0, i1 = np.searchsorted(t, [start, start + duration])
            s = (t[i0:i1] - start) / duration
            value[i0:i1] += delta * s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
            value[i1:] += delta
            rate[i0:i1] += delta / duration * 30.0 * s**2 * (1.0 - s) ** 2
        return value, rate


def _ramp_mean(fn, amplitude: float) -> float:
    """Mean of fn(amplitude * S(s)) over s in [0, 1] for the quintic ramp S (Gauss-Legendre)."""
    nodes, weights = np.polynomial.legendre.leggauss(64)
    s = 0.5 * (nodes + 1.0)
    return float(0.5 * np.sum(weights * fn(amplitude * s**3 * (10.0 - 15.0 * s + 6.0 * s**2))))


@dataclass
class _Schedule:
    plan: FlightPlan
    speed: _Profile
    gamma: _Profile
    aoa: _Profile
    bank: _Profile
    phases: list[Phase]
    end_s: float


@dataclass(frozen=True)
class _Pads:
    """Extra straight-and-level time in s on each leg."""

    upwind: float = _LEG_MIN_S
    crosswind: float = _LEG_MIN_S  # also the base leg, so the circuit closes sideways
    downwind: float = 0.0
    level: float = 0.0  # straight-out flights (turns == 0)


def _fit_schedule(plan: FlightPlan, duration_s: float) -> _Schedule | float:
    """The schedule lasting exactly duration_s, or the shortest duration the plan needs."""
    if plan.turns not in (0, 4):
        raise ValueError(f"FlightPlan.turns must be 0 or 4, not {plan.turns}")
    pads = _Pads()
    if plan.turns == 4:
        # Lengthen the downwind leg so the roll-out ends where the take-off started.
        trial = _schedule(plan, pads)
        coarse = _kinematics(trial, np.linspace(0.0, trial.end_s, int(trial.end_s * 100) + 1))
        heading = np.deg2rad(plan.runway_heading_deg)
        end_n, end_e = coarse["pos_ned"][-1, :2]
        end_along_m = end_n * np.cos(heading) + end_e * np.sin(heading)
        extra_s = end_along_m / plan.cruise_speed_mps
        pads = replace(pads, downwind=max(extra_s, 0.0), upwind=pads.upwind + max(-extra_s, 0.0))
    needed = _schedule(plan, pads).end_s
    slack = duration_s - needed
    if slack < -1e-9:
        return needed
    if plan.turns == 4:
        # Equal time added up- and downwind keeps the circuit closed along the runway.
        pads = replace(pads, upwind=pads.upwind + slack / 4, downwind=pads.downwind + slack / 4,
                       crosswind=pads.crosswind + slack / 4)
    else:
        pads = replace(pads, level=slack)
    schedule = _schedule(plan, pads)
    schedule.end_s = duration_s
    return schedule


def _schedule(plan: FlightPlan, pads: _Pads) -> _Schedule:
    """Lay the plan's manoeuvres end to end in time."""
    sch = _Schedule(plan, _Profile(), _Profile(), _Profile(), _Profile(), [], 0.0)
    rad = np.deg2rad
    v_c, v_a = plan.cruise_speed_mps, plan.approach_speed_mps
    now = 0.0

    def phase(name: str, duration: float) -> None:
        nonlocal now
        start = now
        if sch.phases and sch.phases[-1].name == name and name == "straight":
            start = sch.phases.pop().start_s
        now = float(now + duration)
        sch.phases.append(Phase(name, float(start), now))

    phase("rest", plan.rest_start_s)
    sch.speed.ramp(now, plan.takeoff_roll_s, v_c)
    phase("takeoff_roll", plan.takeoff_roll_s)

    climb = rad(plan.climb_deg)
    ramp_gain = v_c * _ROTATE_S * _ramp_mean(np.sin, climb)  # height gained in each pitch ramp
    climb_hold = max((plan.cruise_alt_m - 2 * ramp_gain) / (v_c * np.sin(climb)), 0.0)
    height_m = 2 * ramp_gain + climb_hold * v_c * np.sin(climb)
    sch.gamma.ramp(now, _ROTATE_S, climb)
    sch.aoa.ramp(now, _ROTATE_S, rad(plan.aoa_cruise_deg))
    sch.gamma.ramp(now + _ROTATE_S + climb_hold, _ROTATE_S, -climb)
    phase("climb", 2 * _ROTATE_S + climb_hold)

    turn_sign = -1.0 if plan.left_hand_circuit else 1.0
    lateral = [(+1.0 if k % 2 == 0 else -1.0) for k in range(plan.lateral_doublets)]
    doublets = [("lateral_doublet", s) for s in lateral]
    longitudinal = [("longitudinal_doublet", 1.0)] * plan.longitudinal_doublets
    # Alternate lateral and longitudinal; opposite-signed lateral pairs keep the track straight.
    mixed = []
    for k in range(max(len(doublets), len(longitudinal))):
        mixed += doublets[k:k + 1] + longitudinal[k:k + 1]

    def straight(duration: float) -> None:
        if duration > 0:
            phase("straight", duration)

    def maneuvers() -> None:
        for name, sign in mixed:
            straight(_MANEUVER_GAP_S)
            if name == "lateral_doublet":
                _doublet(sch.bank, now, sign * rad(plan.lateral_doublet_deg))
            else:
                _doublet(sch.gamma, now, sign * rad(plan.longitudinal_doublet_deg))
            phase(name, 3 * _DOUBLET_RAMP_S + 2 * _DOUBLET_HOLD_S)
        if mixed:
            straight(_MANEUVER_GAP_S)

    def turn() -> None:
        bank = rad(plan.turn_bank_deg)
        rate_per_tan = G0 / v_c
        in_out = 2 * _ROLL_IN_S * rate_per_tan * _ramp_mean(np.tan, bank)
        hold = (np.pi / 2 - in_out) / (rate_per_tan * np.tan(bank))
        sch.bank.ramp(now, _ROLL_IN_S, turn_sign * bank)
        sch.bank.ramp(now + _ROLL_IN_S + hold, _ROLL_IN_S, -turn_sign * bank)
        phase("turn", 2 * _ROLL_IN_S + hold)

    if plan.turns == 4:
        straight(pads.upwind)
        turn()
        straight(pads.crosswind)
        turn()
        maneuvers()
        straight(pads.downwind)
        turn()
        straight(pads.crosswind)
        turn()
        straight(_LEG_MIN_S)
    else:
        maneuvers()
        straight(pads.level)

    sch.speed.ramp(now, _APPROACH_DECEL_S, v_a - v_c)
    sch.aoa.ramp(now, _APPROACH_DECEL_S, rad(plan.aoa_approach_deg - plan.aoa_cruise_deg))
    phase("approach", _APPROACH_DECEL_S)

    descent = rad(plan.descent_deg)
    ramp_loss = v_a * _ROTATE_S * _ramp_mean(np.sin, descent)
    descent_hold = (height_m - 2 * ramp_loss) / (v_a * np.sin(descent))
    if descent_hold < 0:
        raise ValueError("cruise_alt_m is too low for the descent angle")
    sch.gamma.ramp(now, _ROTATE_S, -descent)
    sch.gamma.ramp(now + _ROTATE_S + descent_hold, _ROTATE_S, descent)  # flare to touchdown
    phase("descent", 2 * _ROTATE_S + descent_hold)

    sch.aoa.ramp(now, _ROTATE_S, -rad(plan.aoa_approach_deg))
    sch.speed.ramp(now, plan.rollout_s, -v_a)
    phase("rollout", plan.rollout_s)
    phase("rest", plan.rest_end_s)
    sch.end_s = now
    return sch


def _doublet(profile: _Profile, start_s: float, amplitude: float) -> None:
    """+amplitude, then -amplitude, then back to where it was (antisymmetric in time)."""
    r, h = _DOUBLET_RAMP_S, _DOUBLET_HOLD_S
    profile.ramp(start_s, r, amplitude)
    profile.ramp(start_s + r + h, r, -2 * amplitude)
    profile.ramp(start_s + 2 * r + 2 * h, r, amplitude)


def _kinematics(sch: _Schedule, t: np.ndarray) -> dict[str, np.ndarray]:
    """State and inertial signals on the uniform grid t (s, starting at 0)."""
    plan = sch.plan
    v, v_dot = sch.speed.value_and_rate(t)
    gamma, gamma_dot = sch.gamma.value_and_rate(t)
    aoa, aoa_dot = sch.aoa.value_and_rate(t)
    phi, phi_dot = sch.bank.value_and_rate(t)
    h = t[1] - t[0]

    psi_dot = G0 * np.tan(phi) / np.maximum(v, _MIN_AIRSPEED_MPS)
    psi = np.deg2rad(plan.runway_heading_deg) + cumulative_trapezoid(psi_dot, h)
    theta, theta_dot = gamma + aoa, gamma_dot + aoa_dot

    cg, sg, cp, sp = np.cos(gamma), np.sin(gamma), np.cos(psi), np.sin(psi)
    vel = np.column_stack([v * cg * cp, v * cg * sp, -v * sg])
    vel_dot = np.column_stack([
        v_dot * cg * cp - v * sg * gamma_dot * cp - v * cg * sp * psi_dot,
        v_dot * cg * sp - v * sg * gamma_dot * sp + v * cg * cp * psi_dot,
        -v_dot * sg - v * cg * gamma_dot,
    ])
    euler = np.column_stack([phi, theta, psi])
    c_nb = rotation_body_to_ned(euler)
    accel = np.einsum("nji,nj->ni", c_nb, vel_dot - GRAVITY_NED)  # C_nb^T (dV/dt - g)

    # omega_b = E^-1 (phi_dot, theta_dot, psi_dot)
    sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    gyro = np.column_stack([
        phi_dot - st * psi_dot,
        cf * theta_dot + sf * ct * psi_dot,
        -sf * theta_dot + cf * ct * psi_dot,
    ])
    pos = cumulative_trapezoid(vel, h)
    return {"euler": euler, "vel_ned": vel, "pos_ned": pos, "accel": accel, "gyro": gyro}


def _evaluate(sch: _Schedule, duration_s: float, rate_hz: float) -> Truth:
    plan = sch.plan
    n = int(round(duration_s * rate_hz)) + 1
    t = np.linspace(0.0, duration_s, n)
    k = _kinematics(sch, t)
    lat0 = np.deg2rad(plan.lat0_deg)
    w = np.sqrt(1.0 - _WGS84_E2 * np.sin(lat0) ** 2)
    r_meridian = _WGS84_A * (1.0 - _WGS84_E2) / w**3 + plan.alt0_m
    r_normal = _WGS84_A / w + plan.alt0_m
    pos = k["pos_ned"]
    lat = plan.lat0_deg + np.rad2deg(pos[:, 0] / r_meridian)
    lon = plan.lon0_deg + np.rad2deg(pos[:, 1] / (r_normal * np.cos(lat0)))
    alt = plan.alt0_m - pos[:, 2]
    yaw = k["euler"][:, 2]
    euler = np.column_stack([k["euler"][:, :2], wrap_angle(yaw)])
    phases = tuple(p for p in sch.phases if p.start_s < duration_s)
    return Truth(t, euler, yaw, k["vel_ned"], pos, lat, lon, alt, k["accel"], k["gyro"],
                 phases, plan)


def static_truth(duration_s: float, plan: FlightPlan | None = None) -> Truth:
    """The truth of a vehicle at rest for `duration_s` s: level, heading the plan's runway,
    at its start point (a static test, for `calibrate`). Every signal is constant, so a
    one-second grid is exact for window means and sampling."""
    plan = plan or FlightPlan()
    n = max(2, int(np.ceil(duration_s)) + 1)
    t = np.linspace(0.0, duration_s, n)
    zeros = np.zeros((n, 3))
    yaw = np.full(n, np.deg2rad(plan.runway_heading_deg))
    euler = np.column_stack([np.zeros(n), np.zeros(n), wrap_angle(yaw)])
    accel = np.tile(-GRAVITY_NED, (n, 1))
    return Truth(t, euler, yaw, zeros, zeros.copy(), np.full(n, plan.lat0_deg),
                 np.full(n, plan.lon0_deg), np.full(n, plan.alt0_m), accel, zeros.copy(),
                 (Phase("rest", 0.0, duration_s),), plan)
