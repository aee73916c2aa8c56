"""Sensor model: what a strain-sensing driver publishes from the plant's true state (no ROS).

Everything is off by default (:class:`SensorSettings` ``()`` publishes the true strains and rates
at every node). Per sample t_i and per segment, in this order:

1. *Sparse sensing* (``sensed_nodes_per_segment = k``, 1 <= k <= nodes per segment): the segment's
   n nodes are split into k consecutive sub-intervals of (nearly) equal size, boundaries at
   round(i n / k), i = 0..k; each channel measures the **mean** strain over its sub-interval's
   nodes (k = 1: the segment's mean, as a pair of IMUs at its ends gives; k = n: every node).
   A channel is named by its span of global node indices (first, last); see :func:`sensed_spans`.
2. *Bias* (constant, per component) and *white noise* (per component, sigma in the component's
   own units: 1 for v, 1/m for u; rates: 1/s, 1/(m s)) are added; then *quantization* to a step
   per component (0: none) rounds to the nearest multiple.
3. *Dropped samples*: with probability ``drop_probability`` a segment's whole sample is lost
   (independent per segment and sample); the controller sees a gap (``None``). In lockstep a
   dropped sample still counts as a step.
4. ``publish_rates=False``: no rates (``rate is None``), as most strain hardware sends none.

Randomness comes from one ``numpy.random.Generator`` seeded with ``seed``, drawn in a fixed
order per call to :meth:`SensorModel.measure` (drops for segments 1..S, then strain noise for
segments 1..S, then rate noise), so the same seed and the same sequence of calls give the same
samples in-process and in a simulator node.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _six(name: str, value, nonneg: bool) -> tuple[float, ...]:
    a = np.broadcast_to(np.asarray(value, dtype=float), (6,))
    if not np.all(np.isfinite(a)) or (nonneg and np.any(a < 0.0)):
        raise ValueError(f"SensorSettings.{name} must be 6 finite numbers"
                         f"{' >= 0' if nonneg else ''} ([vx vy vz ux uy uz]), got {value!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class SensorSettings:
    """Per-component arrays are [vx, vy, vz, ux, uy, uz] (a scalar applies to all six)."""

    noise_sigma: tuple[float, ...] = ZERO6  #: strain noise std, 1 and 1/m
    rate_noise_sigma: tuple[float, ...] = ZERO6  #: strain-rate noise std, 1/s and 1/(m s)
    bias: tuple[float, ...] = ZERO6  #: constant strain offset, 1 and 1/m
    quantization: tuple[float, ...] = ZERO6  #: strain step, 1 and 1/m (0: none)
    drop_probability: float = 0.0  #: probability that a segment's sample is lost, [0, 1)
    publish_rates: bool = True  #: False: no strain rates, as most strain sensors
    sensed_nodes_per_segment: int | None = None  #: None: every node; k: k sub-interval means
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("noise_sigma", "rate_noise_sigma", "quantization"):
            object.__setattr__(self, name, _six(name, getattr(self, name), True))
        object.__setattr__(self, "bias", _six("bias", self.bias, False))
        p = float(self.drop_probability)
        if not (math.isfinite(p) and 0.0 <= p < 1.0):
            raise ValueError(f"SensorSettings.drop_probability must be in [0, 1), got {p}")
        object.__setattr__(self, "drop_probability", p)
        k = self.sensed_nodes_per_segment
        if k is not None and (isinstance(k, bool) or int(k) != k or k < 1):
            raise ValueError(f"SensorSettings.sensed_nodes_per_segment must be None or an "
                             f"integer >= 1, got {k!r}")

    @property
    def ideal(self) -> bool:
        """True when the sensor publishes the true state at every node (everything off)."""
        return self == SensorSettings(seed=self.seed)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class SegmentMeasurement:
    """One segment's sample at time t (s). k channels: spans (k,) of (first, last) global node
    indices (a point sensor has first == last); strain (k, 6); rate (k, 6) or None."""

    t: float
    segment: int
    spans: tuple[tuple[int, int], ...]
    strain: np.ndarray
    rate: np.ndarray | None


def sensed_spans(nodes, k: int | None) -> tuple[tuple[int, int], ...]:
    """The (first, last) global node spans of k sub-interval means over a segment's nodes
    (sorted, consecutive); k = None or k = len(nodes): one span per node."""
    nodes = [int(j) for j in nodes]
    n = len(nodes)
    if k is None:
        k = n
    if not 1 <= k <= n:
        raise ValueError(f"sensed_nodes_per_segment must be in 1..{n} (the segment's nodes), "
                         f"got {k}")
    bounds = [int(round(i * n / k)) for i in range(k + 1)]
    return tuple((nodes[a], nodes[b - 1]) for a, b in zip(bounds[:-1], bounds[1:]))


def span_channel_name(span: tuple[int, int], component: str) -> str:
    """Wire name of a channel: ``"<j>/vx"`` for a point, ``"<first>-<last>/vx"`` for a mean."""
    first, last = span
    return f"{first}/{component}" if first == last else f"{first}-{last}/{component}"


class SensorModel:
    """Turns the plant's true node state into per-segment measurements (module docstring).

    segment_nodes: one sequence of global node indices per segment (1..S in order).
    """

    def __init__(self, settings: SensorSettings, segment_nodes) -> None:
        self.settings = settings
        self._rng = np.random.default_rng(settings.seed)
        self._segments = [tuple(int(j) for j in nodes) for nodes in segment_nodes]
        self._spans = [sensed_spans(nodes, settings.sensed_nodes_per_segment)
                       for nodes in self._segments]
        self._averaging = [self._average_matrix(nodes, spans)
                           for nodes, spans in zip(self._segments, self._spans)]
        s = settings
        self._sigma = np.asarray(s.noise_sigma)
        self._rate_sigma = np.asarray(s.rate_noise_sigma)
        self._bias = np.asarray(s.bias)
        self._step = np.asarray(s.quantization)
        self.dropped = 0  #: segment samples dropped so far

    @staticmethod
    def _average_matrix(nodes, spans) -> np.ndarray:
        """(k, n) rows averaging the segment's node rows over each span."""
        index = {j: i for i, j in enumerate(nodes)}
        a = np.zeros((len(spans), len(nodes)))
        for c, (first, last) in enumerate(spans):
            cols = range(index[first], index[last] + 1)
            a[c, list(cols)] = 1.0 / len(cols)
        return a

    def spans(self, segment: int) -> tuple[tuple[int, int], ...]:
        """The sensed spans of segment 1..S."""
        return self._spans[segment - 1]

    def measure(self, t: float, strains, rates) -> list[SegmentMeasurement | None]:
        """Sample at time t (s) from the true strains and rates (N+1, 6) of nodes 0..N; one
        entry per segment, None for a dropped sample."""
        strains = np.asarray(strains, dtype=float)
        rates = np.asarray(rates, dtype=float)
        s = self.settings
        n_seg = len(self._segments)
        dropped = (self._rng.random(n_seg) < s.drop_probability if s.drop_probability > 0
                   else np.zeros(n_seg, dtype=bool))
        out: list[SegmentMeasurement | None] = []
        clean = [(a @ strains[list(nodes)], a @ rates[list(nodes)])
                 for a, nodes in zip(self._averaging, self._segments)]
        noisy_strain = []
        for x, _ in clean:
            if np.any(self._sigma > 0):
                x = x + self._rng.standard_normal(x.shape) * self._sigma
            x = x + self._bias
            step = self._step
            if np.any(step > 0):
                safe = np.where(step > 0, step, 1.0)
                x = np.where(step > 0, np.round(x / safe) * safe, x)
            noisy_strain.append(x)
        noisy_rate = []
        for _, xt in clean:
            if s.publish_rates and np.any(self._rate_sigma > 0):
                xt = xt + self._rng.standard_normal(xt.shape) * self._rate_sigma
            noisy_rate.append(xt if s.publish_rates else None)
        for k in range(n_seg):
            if dropped[k]:
                self.dropped += 1
                out.append(None)
                continue
            out.append(SegmentMeasurement(float(t), k + 1, self._spans[k], noisy_strain[k],
                                          noisy_rate[k]))
        return out
