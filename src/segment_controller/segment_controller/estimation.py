"""Local state estimation of one segment: its own measurements in, its nodes' strains and rates
out (no ROS; nothing from any other segment).

The estimator works on the *tracking error* e = xbar - x at the segment's nodes, not on the
strain itself: the controller knows its own reference xbar (published ahead), so the part of the
strain that the reference explains needs no filtering and suffers no filter lag; only the error,
which is small and slow when the law tracks, is filtered. Per sample t_i:

1. *Sparse sensing*: a channel measures the mean strain over a span of the segment's nodes
   (cosserat_sim.sensors). Its error is z_c = mean over the span of xbar - y_c; the error at the
   nodes is interpolated linearly in s between the spans' centroids (extrapolated linearly
   beyond the outer ones; one channel: the same error at every node). The reference supplies
   the shape within the segment; only the error is interpolated, never across a segment boundary.
   The node errors are then projected onto a line in s within the segment (``spatial_terms``):
   the sensors' noise is independent per node, the error field is smooth.
2. *Noise filter*: per node and component a fading-memory (critically damped) alpha-beta filter
   over (e, e_t) with the known dt: theta = exp(-dt / T_f), alpha = 1 - theta^2,
   beta = (1 - theta)^2 (the steady-state Kalman filter of a constant-rate model; T_f = 0: no
   filtering, e_t a backward difference).
3. *Dropped sample* (``None``): predict only, e += dt e_t.
4. *Rates*: the filter's e_t gives x_t = xbar_t - e_t whether or not the driver sends rates
   (``use_measured_rates`` takes the driver's rates instead when they come). The adaptive
   feedforward, which averages over time by itself, learns from
   :attr:`SegmentEstimator.adaptation_error`: on v the unfiltered z (the v filter is not
   bandwidth-limited, and at a fast reference its lag misleads the adaptation: shear
   all_at_once 2.95 % with a 0.05 s v filter and the filtered error, 1.87 % with 0.2 s and z),
   on u the filtered e (the u filter is switched off where the reference is fast; where it is
   on, z made the clean rows worse: bending nominal 0.272 -> 1.32 %, torsion E x0.7 0.0016 ->
   1.24 %).
5. *Noise level*: a second difference of the measured error, whose mean square is 6 sigma^2
   for white noise of sigma and nearly nothing for a smooth error: along s when every node is
   sensed on its own and evenly spaced (e_ss^2 ds^4; scaled by trace(P)/n to the projected
   error's noise), else over three consecutive samples, z_i - 2 z_(i-1) + z_(i-2) (e_tt^2 dt^4,
   which a fast reference makes large: shear's error at omega dt = 2.2 read as noise). RMS over
   the nodes, in a fading mean over ``noise_memory``, as a share of the segment's own reference
   range per component (the running max - min of xbar over its nodes, widened by the trajectory
   known ahead; a component without range takes the largest of its kind).
   It sets :attr:`SegmentEstimator.feedback_scale`, g = 1 / (1 + (share / s_0)^2) on u with
   s_0 = ``curvature_noise_share`` (0.012: torsion noise_3pct tip over seeds 1-6 and 9
   0.59-0.88 deg; 0.008 0.68-0.95, 0.005 1.04 at seed 3: too soft a loop leaves the sag). The
   curvature feedback passes the low-frequency part of the noise into the strain (torsion
   with 3 % noise: tip 1.55 deg at g = 1), so it is softened by as much as the sensors are
   noisy and not at all with clean sensors. The same level sets the strength r / (1 + r),
   r = (share / ``filter_noise_share``)^2, of the filters of steps 1 and 2 (the projection
   along s is blended with the unprojected error, the memories scaled): clean sensors are not
   filtered (the filters cost the paper's start: bending nominal 0.272 %
   filtered, 0.205 % not; shear 0.050 and 0.026 %). A kind (v or u) without any reference range
   has no share (NaN): its filters and gains stay as set.

Returns x = xbar - e (n, 6) and x_t = xbar_t - e_t (n, 6) for the law.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arm_interface.description import SegmentDescription


@dataclass(frozen=True)
class EstimatorSettings:
    """Defaults meet the robustness targets (docs/robustness.md)."""

    #: memory T_f (s) of the fading-memory alpha-beta filter on the tracking error of the
    #: shear/extension strains v (0: none)
    filter_time_constant: float = 0.2
    #: the same for the bending/torsion strains u
    curvature_filter_time_constant: float = 2.0
    #: memory (s) of the running estimate of the segment's reference frequency omega_ref
    #: (0: no bandwidth limit). The memory on u is shortened to T_f / (1 + (omega_ref T_f)^4): a
    #: filter slower than the reference it tracks lags the tracking error the reference drives
    #: (shear, omega dt = 2.2: a 0.05-0.5 s filter on u let the structural curvature error grow
    #: until the rod solver failed, docs/robustness.md); for the slow scenarios (omega T_f ~ 0.1)
    #: it changes nothing. The memory on v is not: the adaptive feedforward, which corrects v in
    #: shear, learns from the unfiltered error there (:attr:`SegmentEstimator.adaptation_error`),
    #: and the feedback gains from the filtered one
    bandwidth_memory: float = 20.0
    #: project the error at the nodes onto a polynomial in s of this many terms within the
    #: segment (2: a line; 0: off): sensor noise is independent per node, the error is smooth
    spatial_terms: int = 2
    #: use the driver's strain rates when it sends them (else the filter's own rate)
    use_measured_rates: bool = False
    #: memory (s) of the running noise level (module docstring, 5.)
    noise_memory: float = 10.0
    #: the noise level s_0 (noise RMS as a share of the segment's own reference range) at
    #: which the curvature feedback gains p2, v2, i2 are halved: g = 1 / (1 + (share / s_0)^2)
    #: (0: never softened)
    curvature_noise_share: float = 0.012
    #: the noise level s_f at which the estimator's filters are at half strength: each memory
    #: above is T_f r / (1 + r), and the error is r / (1 + r) projected along the segment
    #: (``spatial_terms``) and 1 / (1 + r) as measured, r = (share / s_f)^2 with the largest
    #: share of its kind (v or u): clean sensors are not filtered at all (0: the filters as
    #: set, whatever the noise)
    filter_noise_share: float = 0.002

    def __post_init__(self) -> None:
        for name in ("filter_time_constant", "curvature_filter_time_constant",
                     "bandwidth_memory", "noise_memory", "curvature_noise_share",
                     "filter_noise_share"):
            tf = float(getattr(self, name))
            if not (math.isfinite(tf) and tf >= 0.0):
                raise ValueError(f"EstimatorSettings.{name} must be finite and >= 0, got {tf}")
            object.__setattr__(self, name, tf)
        if isinstance(self.spatial_terms, bool) or int(self.spatial_terms) != self.spatial_terms \
                or self.spatial_terms < 0:
            raise ValueError(f"EstimatorSettings.spatial_terms must be an integer >= 0, got "
                             f"{self.spatial_terms!r}")

    def gains(self, dt: float, omega: float = 0.0, noise_share=None
              ) -> tuple[np.ndarray, np.ndarray]:
        """(alpha (6,), beta (6,)) of the filter per component at step dt (s), with the
        memory on u shortened for a reference of frequency omega (rad/s; 0: none) and every
        memory scaled by the noise level noise_share (6,) (None: as set)."""
        alpha, beta = np.ones(6), np.ones(6)
        for cols, tf, limited in ((slice(0, 3), self.filter_time_constant, False),
                                  (slice(3, 6), self.curvature_filter_time_constant, True)):
            if limited:
                tf = tf / (1.0 + (omega * tf) ** 4)
            if noise_share is not None:
                tf = tf * filter_strengths(noise_share, self.filter_noise_share)[cols.start]
            if tf > 0.0:
                theta = math.exp(-dt / tf)
                alpha[cols], beta[cols] = 1.0 - theta**2, (1.0 - theta) ** 2
        return alpha, beta


def filter_strengths(share: np.ndarray, filter_share: float) -> np.ndarray:
    """(6,) r / (1 + r) per component, r = (largest share of its kind (v or u) / filter_share)^2,
    from the noise shares (6,) (1: the filters as set, where the noise cannot be judged (NaN)
    or filter_share is 0)."""
    out = np.ones(6)
    if filter_share > 0.0:
        for cols in (slice(0, 3), slice(3, 6)):
            top = float(np.max(share[cols]))
            if not math.isnan(top):
                r = (top / filter_share) ** 2
                out[cols] = r / (1.0 + r)
    return out


def reconstruction_matrix(arc_length, spans_local) -> tuple[np.ndarray, np.ndarray]:
    """(A (k, n), W (n, k)) for spans given as (first, last) local row indices: A averages node
    rows over each span, W interpolates span values to the nodes linearly in s between span
    centroids (linear extrapolation beyond; constant for one span)."""
    s = np.asarray(arc_length, dtype=float)
    n, k = s.size, len(spans_local)
    a = np.zeros((k, n))
    for c, (first, last) in enumerate(spans_local):
        a[c, first:last + 1] = 1.0 / (last - first + 1)
    if k == 1:
        return a, np.ones((n, 1))
    centroid = a @ s
    w = np.zeros((n, k))
    for j, sj in enumerate(s):
        i = int(np.clip(np.searchsorted(centroid, sj) - 1, 0, k - 2))
        f = (sj - centroid[i]) / (centroid[i + 1] - centroid[i])
        w[j, i], w[j, i + 1] = 1.0 - f, f
    return a, w


class SegmentEstimator:
    """Estimator of one segment, from its own SegmentDescription (module docstring)."""

    def __init__(self, segment: SegmentDescription, settings: EstimatorSettings | None = None):
        self._segment = segment
        self.settings = settings or EstimatorSettings()
        self._alpha, self._beta = self.settings.gains(segment.dt)
        self._dt = segment.dt
        n = len(segment.nodes)
        self._index = {j: i for i, j in enumerate(segment.nodes)}
        self._spans: tuple | None = None
        self._avg = self._interp = self._unprojected = None
        self._uniform_nodes, self._projected_share = False, 1.0
        self._e = np.zeros((n, 6))
        self._e_t = np.zeros((n, 6))
        self._started = False
        self._bandwidth = np.zeros(2)  # running sums of w log(|d xbar_t/dt| / |xbar_t|), w
        self._previous_rate: np.ndarray | None = None
        self.predicted_only = 0  #: samples bridged by prediction (dropped)
        self._noise = np.zeros(7)  # fading means of the noise's mean square (6,), weight
        self._last_errors: list[np.ndarray] = []  # the measured errors z of the last samples
        self._reference_low = np.full(6, np.inf)
        self._reference_high = np.full(6, -np.inf)
        #: (6,) the factor g on the law's feedback gains per component (module docstring, 5.)
        self.feedback_scale = np.ones(6)
        #: (n, 6) the error the adaptive feedforward learns from (module docstring, 4.), None
        #: before the first sample and on a dropped one
        self.adaptation_error: np.ndarray | None = None

    @property
    def error(self) -> np.ndarray:
        """(n, 6) estimated tracking error xbar - x."""
        return self._e.copy()

    def reset(self) -> None:
        """Forget the filter state (after a gap in the samples); the noise level and the
        reference range stay."""
        self._e[:] = 0.0
        self._e_t[:] = 0.0
        self._started = False
        self._bandwidth[:] = 0.0
        self._previous_rate = None
        self._alpha, self._beta = self.settings.gains(self._dt)
        # the noise level (the sensors') and the reference range (the trajectory's) are kept
        self._last_errors = []

    def _matrices(self, spans) -> tuple[np.ndarray, np.ndarray]:
        spans = tuple((int(a), int(b)) for a, b in spans)
        if spans != self._spans:
            local = []
            for first, last in spans:
                if first not in self._index or last not in self._index or last < first:
                    raise ValueError(
                        f"segment {self._segment.segment}: measurement span {first}-{last} is "
                        f"not within its own nodes {self._segment.nodes[0]}.."
                        f"{self._segment.nodes[-1]}")
                local.append((self._index[first], self._index[last]))
            self._avg, self._interp = reconstruction_matrix(self._segment.arc_length, local)
            self._unprojected = self._interp
            n = len(self._segment.nodes)
            steps = np.diff(np.asarray(self._segment.arc_length, dtype=float))
            # every node sensed on its own, evenly spaced: the noise is measured along s
            self._uniform_nodes = (len(local) == n and all(a == b == i for i, (a, b) in
                                                             enumerate(local))
                                   and n >= 5 and np.ptp(steps) <= 1e-9 * steps.mean())
            terms = self.settings.spatial_terms
            if 0 < terms < len(self._segment.nodes):
                s = np.asarray(self._segment.arc_length)
                basis = np.vander((s - s.mean()) / (np.ptp(s) or 1.0), terms, increasing=True)
                self._interp = basis @ np.linalg.pinv(basis) @ self._interp
            # the projected error's noise variance per node over the unprojected one's
            self._projected_share = float(np.trace(self._interp)) / n if self._uniform_nodes \
                else 1.0
            self._spans = spans
        return self._avg, self._interp

    @property
    def reference_frequency(self) -> float:
        """Running estimate (rad/s) of the segment's reference frequency: the geometric mean
        over the memory of |d xbar_t/dt| / |xbar_t| (0 before the reference moves). For a
        sinusoid this is its omega (the mean of log|tan| over a period is 0), and a one-sample
        start transient barely moves it."""
        log_ratio, weight = self._bandwidth
        return math.exp(log_ratio / weight) if weight > 0.0 else 0.0

    def widen_reference_range(self, strain) -> None:
        """Take the segment's reference strains known ahead, (..., n, 6) (e.g. the whole
        published trajectory), into the reference range; every sample's own xbar is taken as it
        comes. Without it the range, and with it the noise share, is only the part seen so far
        (during a ramp-in a small range makes the noise look large)."""
        x = np.asarray(strain, dtype=float).reshape(-1, 6)
        if x.size:
            np.minimum(self._reference_low, x.min(axis=0), out=self._reference_low)
            np.maximum(self._reference_high, x.max(axis=0), out=self._reference_high)

    @property
    def noise_share(self) -> np.ndarray:
        """(6,) running noise RMS (module docstring, 5.) as a share of the segment's own
        reference range per component (0 before three consecutive measured samples; NaN for a
        kind, v or u, without any range: its noise cannot be judged, and its filters and gains
        stay as set)."""
        span = self._reference_high - self._reference_low
        for group in (slice(0, 3), slice(3, 6)):
            g = span[group]
            g[~(g > 1e-12)] = g.max() if g.max() > 1e-12 else np.nan
        weight = self._noise[6]
        if weight <= 0.0:
            return np.where(np.isnan(span), np.nan, 0.0)
        return np.sqrt(self._noise[:6] / weight) / span

    def _track_noise(self, z: np.ndarray | None, channel_error: np.ndarray | None = None
                     ) -> None:
        """z: the measured error (n, 6) of this sample, None for a gap (which restarts the
        difference); channel_error: (n, 6) the unprojected error when every node is sensed (the
        second difference is then taken along s, scaled to the projected error)."""
        memory = self.settings.noise_memory
        if memory <= 0.0 or (self.settings.curvature_noise_share <= 0.0
                             and self.settings.filter_noise_share <= 0.0):
            return
        if z is None:
            self._last_errors = []
            return
        if channel_error is not None:
            second = channel_error[2:] - 2.0 * channel_error[1:-1] + channel_error[:-2]
            second = second * math.sqrt(self._projected_share)
        else:
            last = self._last_errors
            last.append(z)
            if len(last) < 3:
                return
            second = last[2] - 2.0 * last[1] + last[0]
            del last[0]
        w = 1.0 - math.exp(-self._dt / memory)
        self._noise *= 1.0 - w
        self._noise[:6] += w * np.mean(second * second, axis=0) / 6.0
        self._noise[6] += w

    def _track_bandwidth(self, xbar_t: np.ndarray) -> None:
        memory = self.settings.bandwidth_memory
        if memory <= 0.0:
            return
        previous, self._previous_rate = self._previous_rate, xbar_t.copy()
        if previous is None:
            return
        acc = float(np.sqrt(np.mean(((xbar_t - previous) / self._dt) ** 2)))
        vel = float(np.sqrt(np.mean(xbar_t ** 2)))
        if not (acc > 0.0 and vel > 0.0):
            return
        w = 1.0 - math.exp(-self._dt / memory)
        self._bandwidth *= 1.0 - w
        self._bandwidth += w * np.array([math.log(acc / vel), 1.0])

    def _follow_noise(self, z: np.ndarray, channel_error: np.ndarray, interp: np.ndarray
                      ) -> np.ndarray:
        """Set this sample's feedback scale and filter gains from the noise level; returns the
        error z (n, 6) with the projection along s blended in by the filter strength."""
        settings = self.settings
        share = self.noise_share
        share0 = settings.curvature_noise_share
        if share0 > 0.0 and self._noise[6] > 0.0:
            scale = np.ones(6)
            scale[3:] = np.nan_to_num(1.0 / (1.0 + (share[3:] / share0) ** 2), nan=1.0)
            self.feedback_scale = scale
        filtered = settings.filter_noise_share > 0.0
        self._alpha, self._beta = settings.gains(self._dt, self.reference_frequency,
                                                 share if filtered else None)
        if filtered and self._noise[6] > 0.0 and self._unprojected is not interp:
            # the projection along s by as much as the noise asks (before any noise is
            # measured: fully, as the first samples' raw noise would linger in the filters)
            weight = filter_strengths(share, settings.filter_noise_share)
            z = weight * z + (1.0 - weight) * (self._unprojected @ channel_error)
        return z

    def update(self, measurement, reference_strain, reference_rate
               ) -> tuple[np.ndarray, np.ndarray]:
        """One sample: measurement (a SegmentMeasurement of this segment, or None when dropped),
        the reference strain and the law's reference rate at its time (n, 6). Returns the
        estimated strain and strain rate (n, 6)."""
        xbar = np.asarray(reference_strain, dtype=float)
        xbar_t = np.asarray(reference_rate, dtype=float)
        if measurement is not None and measurement.segment != self._segment.segment:
            raise ValueError(f"segment {self._segment.segment} was handed segment "
                             f"{measurement.segment}'s measurement")
        self._track_bandwidth(xbar_t)
        self.widen_reference_range(xbar)
        if measurement is None:
            self._track_noise(None)
            self.adaptation_error = None
            self._e = self._e + self._dt * self._e_t
            self.predicted_only += 1
            return xbar - self._e, xbar_t - self._e_t
        avg, interp = self._matrices(measurement.spans)
        channel_error = avg @ xbar - np.asarray(measurement.strain, dtype=float)
        z = interp @ channel_error
        self._track_noise(z, channel_error if self._uniform_nodes else None)
        z = self._follow_noise(z, channel_error, interp)
        if not self._started:
            self._e, self._e_t = z, np.zeros_like(z)
            self._started = True
        else:
            predicted = self._e + self._dt * self._e_t
            residual = z - predicted
            self._e = predicted + self._alpha * residual
            self._e_t = self._e_t + (self._beta / self._dt) * residual
        self.adaptation_error = np.concatenate((z[:, :3], self._e[:, 3:]), axis=1)
        rate = xbar_t - self._e_t
        if self.settings.use_measured_rates and measurement.rate is not None:
            rate = xbar_t - interp @ (avg @ xbar_t - np.asarray(measurement.rate, dtype=float))
        return xbar - self._e, rate
