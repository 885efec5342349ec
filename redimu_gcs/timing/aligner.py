"""The aligner: every clock domain's local time mapped onto GPS time, one binding at a time.

Each domain (one sender clock) gets a `SlidingClockFit` of its ClockBinding records:
gps = a + (1 + d)(local - ref). A second fit, the "host" fit, relates the receiving
host's arrival time to GPS time through the (arrival_s, gps) pairs of every binding; a
domain with no binding of its own is mapped through its records' arrival times with it.

GPS time scale: seconds since the start of the reference week, the GPS week of the first
binding that names one (`reference_week`). Within that week this is the GPS time of week;
after a week rollover it goes on past 604800 s instead of wrapping, so times stay
monotonic. A binding with an unknown week (week < 0) is taken to be in the reference week.

Rule for live/replay identity: the Aligner is a deterministic function of the sequence of
`add` calls. A record is mapped with the fits made from exactly the bindings added before
it, so a replay that adds the same bindings in the same order, interleaved with the same
records, gets the same numbers bit for bit; `align_batch` does this for arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from redimu_gcs.records.stream import ClockBinding
from redimu_gcs.timing.clock import ClockModel, SlidingClockFit, WindowSettings

WEEK_S = 604800
HOST = "host"
"""Name of the fit of host arrival time against GPS time in `AlignerStatus.host`."""


@dataclass(frozen=True)
class BindingKind:
    """How much one kind of binding is trusted.

    sigma_s: 1-sigma error (s) of gps - local, which sets its weight (1/sigma^2);
    gate_s: a binding farther than this (s) from the robust fit is an outlier;
    gps_bias_s: added to gps_s: a GPS time truncated to a step is on average half a step
    early (for a sender that rounds instead, this is a bias of half a step).
    """

    sigma_s: float
    gate_s: float
    gps_bias_s: float = 0.0


DEFAULT_KINDS = {
    "pps": BindingKind(sigma_s=10e-6, gate_s=0.5e-3),
    "fix2": BindingKind(sigma_s=100e-6, gate_s=2e-3, gps_bias_s=0.5e-6),
    "gps_time": BindingKind(sigma_s=0.5e-3, gate_s=5e-3, gps_bias_s=0.5e-3),
}
KIND_PREFERENCE = ("pps", "fix2", "gps_time")
"""Most accurate first: a domain's status names the best kind its fit uses."""


@dataclass(frozen=True)
class AlignerSettings:
    """kinds: per binding kind; host: the arrival-time fit (arrival jitter and latency are
    ms, so its gate is wide); window: history of each fit."""

    kinds: dict[str, BindingKind] = field(default_factory=lambda: dict(DEFAULT_KINDS))
    host: BindingKind = BindingKind(sigma_s=1e-3, gate_s=20e-3)
    window: WindowSettings = WindowSettings()


@dataclass(frozen=True)
class DomainStatus:
    """A clock domain's relation to GPS time.

    bound: the domain has its own fit. basis: what its records are mapped through: the best
    binding kind the fit uses ("pps", "fix2", "gps_time"), else "host" (arrival time through
    the host fit) or "arrival" (raw host arrival time, not GPS time at all).
    offset_s: GPS time minus local time (s) at local_ref_s (s); drift: dimensionless;
    residual_s: median |residual| of the bindings used (s); NaN when unbound.
    bindings: bindings the fit uses now; received: all bindings added; rejected: bindings that
    were outliers (or not finite) when they arrived; resets: restarts after a clock jump.
    """

    domain: str
    bound: bool
    basis: str
    offset_s: float
    drift: float
    local_ref_s: float
    residual_s: float
    bindings: int
    received: int
    rejected: int
    resets: int


@dataclass(frozen=True)
class AlignerStatus:
    """domains: every domain that sent a binding or was mapped; host: the arrival-time fit."""

    reference_week: int | None
    domains: dict[str, DomainStatus]
    host: DomainStatus


class Aligner:
    """Streaming per-domain clock alignment onto GPS time (see the module docstring)."""

    def __init__(self, settings: AlignerSettings | None = None):
        self.settings = settings or AlignerSettings()
        self.reference_week: int | None = None
        self._fits: dict[str, SlidingClockFit] = {}
        self._host = SlidingClockFit(self.settings.window)
        self._unbound_seen: set[str] = set()

    def add(self, binding: ClockBinding) -> bool:
        """Add one binding; True when its domain's new fit uses it. Raises ValueError for an
        unknown kind."""
        kind = self.settings.kinds.get(binding.kind)
        if kind is None:
            raise ValueError(f"unknown clock binding kind {binding.kind!r}")
        gps = self._gps_on_scale(binding) + kind.gps_bias_s
        fit = self._fits.get(binding.domain)
        if fit is None:
            fit = self._fits[binding.domain] = SlidingClockFit(self.settings.window)
            self._unbound_seen.discard(binding.domain)
        host = self.settings.host
        self._host.add(binding.arrival_s, gps, host.sigma_s, host.gate_s, binding.kind)
        return fit.add(binding.local_s, gps, kind.sigma_s, kind.gate_s, binding.kind)

    def restart(self, domain: str) -> None:
        """The domain's sender restarted its clock: its fit starts again from the next
        binding (until then its records have no GPS time)."""
        fit = self._fits.get(domain)
        if fit is not None:
            fit.restart()

    def _gps_on_scale(self, binding: ClockBinding) -> float:
        if binding.week < 0:
            return float(binding.gps_s)
        if self.reference_week is None:
            self.reference_week = int(binding.week)
        return (int(binding.week) - self.reference_week) * WEEK_S + float(binding.gps_s)

    def model(self, domain: str) -> ClockModel:
        """The domain's current fit; unbound (ClockModel()) when it has none."""
        fit = self._fits.get(domain)
        return fit.model if fit is not None else ClockModel()

    def to_gps(self, domain: str, local_s, arrival_s=None):
        """Map local time(s) (s, scalar or array) of `domain` to GPS time (s, see module).

        Returns (gps_s, bound). bound is True when the domain's own fit was used. Otherwise
        the result is arrival_s through the host fit when one exists (GPS time, off by the
        difference between this record's and the bindings' transport latency: ms), else
        arrival_s itself (host time, not GPS time), else, without arrival_s, local_s
        unchanged; `status().domains[domain].basis` says which.
        """
        fit = self._fits.get(domain)
        if fit is not None and fit.model.bound:
            if isinstance(local_s, float):  # a live record: no array round trip
                return fit.model.to_gps(local_s), True
            return _as_given(fit.model.to_gps(local_s), local_s), True
        if fit is None:
            self._unbound_seen.add(domain)
        if arrival_s is None:
            return _as_given(np.asarray(local_s, dtype=float), local_s), False
        if self._host.model.bound:
            return _as_given(self._host.model.to_gps(arrival_s), arrival_s), False
        return _as_given(np.asarray(arrival_s, dtype=float), arrival_s), False

    def shown_at(self, domain: str, local_s: float, arrival_s: float) -> float | None:
        """GPS time (s) of a record that is shown and never estimated with (the autopilot's
        AHRS2 and status texts, which carry no time of their own): on its domain's fit,
        else its arrival through the host fit, else None. Unlike to_gps, it does not
        mark the domain as seen unbound."""
        fit = self._fits.get(domain)
        if fit is not None and fit.model.bound:
            return float(fit.model.to_gps(local_s))
        if self._host.model.bound:
            return float(self._host.model.to_gps(arrival_s))
        return None

    def status(self) -> AlignerStatus:
        domains = {name: _status(name, fit, self._fallback()) for name, fit in self._fits.items()}
        for name in self._unbound_seen:
            domains[name] = _unbound_status(name, self._fallback())
        return AlignerStatus(self.reference_week, dict(sorted(domains.items())),
                             _status(HOST, self._host, "arrival", basis=HOST))

    def _fallback(self) -> str:
        return HOST if self._host.model.bound else "arrival"


def _as_given(result: np.ndarray, like):
    """A Python float for a scalar input, the array otherwise."""
    return float(result) if np.ndim(like) == 0 else result


def _status(name: str, fit: SlidingClockFit, fallback: str, basis: str | None = None
            ) -> DomainStatus:
    m = fit.model
    if not m.bound:
        return _unbound_status(name, fallback, fit)
    if basis is None:
        tags = fit.inlier_tags
        basis = next((k for k in KIND_PREFERENCE if k in tags), min(tags, default=""))
    return DomainStatus(name, True, basis, m.offset_s - m.local_ref_s, m.drift, m.local_ref_s,
                        m.residual_s, fit.inliers, fit.received, fit.rejected, fit.resets)


def _unbound_status(name: str, fallback: str, fit: SlidingClockFit | None = None) -> DomainStatus:
    nan = float("nan")
    received, rejected, resets = (fit.received, fit.rejected, fit.resets) if fit else (0, 0, 0)
    return DomainStatus(name, False, fallback, nan, nan, nan, nan, 0, received, rejected, resets)


def align_batch(bindings: Sequence[ClockBinding], domain: str, local_s, arrival_s=None,
                bindings_before=None, settings: AlignerSettings | None = None):
    """Map the local times (s, array) of `domain` as a streaming Aligner would, bit for bit.

    bindings: in the order they were (or would be) added. bindings_before: per local time,
    how many of `bindings` were added before that record was mapped (a live run's
    interleaving); None means all of them (map afterwards). arrival_s: per local time, for
    the fallback of an unbound domain. Returns (gps_s array, bound bool array).
    """
    local_s = np.asarray(local_s, dtype=float)
    arrival = None if arrival_s is None else np.asarray(arrival_s, dtype=float)
    before = (np.full(len(local_s), len(bindings)) if bindings_before is None
              else np.clip(np.asarray(bindings_before, dtype=np.int64), 0, len(bindings)))
    order = np.argsort(before, kind="stable")
    edges = np.searchsorted(before[order], np.arange(len(bindings) + 2))
    gps = np.empty(len(local_s))
    bound = np.zeros(len(local_s), dtype=bool)
    aligner = Aligner(settings)
    for j in range(len(bindings) + 1):
        idx = order[edges[j]:edges[j + 1]]
        if len(idx):
            gps[idx], bound[idx] = aligner.to_gps(domain, local_s[idx],
                                                  None if arrival is None else arrival[idx])
        if j < len(bindings):
            aligner.add(bindings[j])
    return gps, bound
