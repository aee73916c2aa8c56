"""The paper's four reference scenarios (Doroudchi & Berman, eqs. 23-28) as pure functions.

Every reference is a function of time t (s) and global node index k (1..N, s = k ds, ds = L/N),
for a given :class:`~arm_interface.description.ArmDescription`. Strain vectors have 6 columns
``[vx, vy, vz, ux, uy, uz]`` in the local frame: v dimensionless, u in 1/m. Rates are per second,
accelerations per second squared; all three are analytic (exact derivatives of the strain in t).
A controller that needs the rate its plant's BDF stepper sees forms it itself
(segment_controller.law).

Scenarios (DESIGN.md section 5):

- ``bending`` (the arm's own taper, 120 s), eqs. 23-24, omega = 2 pi / 120:
  ux = 30 (s/L) sin(omega t), uy = 40 (s/L) cos(omega t) for k <= N/2;
  (s - L)/L instead of s/L for k > N/2; uz = 0, v = (0, 0, 1).
- ``torsion`` (the arm's own taper, 120 s), eq. 25: uz = 60 (s/L) cos(omega t),
  omega = 2 pi / 120.
- ``shear`` (uniform arm: tip_radius = base_radius, 12 s), eq. 26:
  vx = vy = 4 sin(omega (t - 1 + s/L)), omega = 2 pi c / lambda, c = 1/(2 pi) m/s, lambda = L.
  Our readings: the paper's "vz = 0" means no extension, vz = 1 (vz = 0 is a rod of zero length);
  its area update A = A0 / sqrt(vx^2 + vy^2) (eq. 27) is singular where vx = vy = 0, so we use the
  same volume rule as extension, A = A0 / |v| including vz. (The paper quotes omega ~ 22 "Hz" for
  the hydrogel arm; eq. 26 gives 1/L = 22.2 rad/s.)
- ``extension`` (the arm's own taper, 120 s), eq. 28: vz = 0.75 + 0.25 cos(omega t),
  omega = 2 pi / 120, vx = vy = 0, A = A0 / vz.

In every scenario the area scale is A/A0 = 1/|v_bar| (1 where v_bar = (0, 0, 1)).

Ramp-in. A run starts as hardware starts, at rest; the published reference then blends from the
undeformed strain into the scenario's over ``ramp_time`` (s): x = x* + r(t) (x_paper - x*) with
the quintic smoothstep r = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = t / ramp_time (r, r', r'' are 0
at t = 0 and r = 1, r' = r'' = 0 at ramp_time, so rate and acceleration stay continuous; the
rates and accelerations below include the ramp's terms). ``ramp_time = 0`` is the paper's
reference (``Scenario.without_ramp()``), against which every run is scored.

Silicone scaling. The paper (section IV) says: the silicone arm's L, r_p, r_d are 10x the
hydrogel arm's, and "the reference control inputs for the silicone arm were the same as the
inputs defined for the hydrogel-based arm, except with amplitudes 10 times larger and, in the case
of controlled shear deformations, a frequency 10 times smaller" (omega ~ 2 instead of ~ 22).
What we do:

- Shear frequency: omega = 2 pi c / lambda with lambda = L already gives 1/10 for the 10x arm, so
  no extra factor is applied (``frequency_scale`` = 1 by default; an explicit override multiplies
  the shear omega).
- Amplitudes: by default we follow the paper literally (DESIGN.md section 3): the amplitude
  scale is L / L_hydrogel (1 for the hydrogel arm, 10 for the 10x silicone arms) for bending,
  torsion and shear. Be aware of what that means: the curvature references are in 1/m, so on an
  arm 10x longer the same curvature already bends it 10x further (the mid-arm bending angle of
  eq. 23 is 30 L / 8 rad: 0.17 rad at L = 45 mm, 1.7 rad at 450 mm), and x10 on top coils it
  (17 rad); shear x10 asks for vx = vy = 40. A stiff arm (silicone_paper, E = 188 GPa) follows
  this; a real silicone arm may not (reproduce reports the largest shear amplitude it follows).
  Extension is the exception: x10 on the deviation vz - 1 would make vz negative (a rod of
  negative length), so its default scale stays 1. Geometric similarity (the same *shape* on
  both arms) is ``amplitude_scale = L_hydrogel / L`` for the curvature scenarios
  (``similar_shape_amplitude_scale``); any value can be forced with ``amplitude_scale=``.
- ``amplitude_scale`` multiplies each reference's deviation from the undeformed strain
  (v* = (0, 0, 1), u* = 0): the curvatures and vx, vy directly; in extension the deviation
  vz - 1 = 0.25 (cos(omega t) - 1), so vz stays 1 at t = 0 and must stay > 0 (scale < 2).

Node 0 (the clamped base) is not a controlled node; whole-arm arrays (N+1 rows) give it the
formula's value at s = 0 (the k <= N/2 branch continued to k = 0), which the simulator's area
rule ignores (interval j uses node j's values).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from arm_interface.description import ArmDescription

SCENARIOS: tuple[str, ...] = ("bending", "torsion", "shear", "extension")

#: L of the paper's hydrogel arm (Table I), m: the reference length of the amplitude scaling.
HYDROGEL_LENGTH = 0.045
#: Shear wave speed c of eq. 26, m/s.
SHEAR_WAVE_SPEED = 1.0 / (2.0 * math.pi)
#: Scenario durations, s (paper section IV).
DURATIONS: dict[str, float] = {"bending": 120.0, "torsion": 120.0, "shear": 12.0,
                               "extension": 120.0}
#: Undeformed strain x* = (v*, u*).
UNDEFORMED_STRAIN = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])

_OVERRIDES = ("amplitude_scale", "frequency_scale", "duration", "ramp_time")
#: Default ramp-in of the published reference, s (module docstring).
DEFAULT_RAMP_TIME = 2.0


@dataclass(frozen=True, eq=False)
class SegmentReference:
    """The reference at time t for a set of nodes (one segment's, or the whole arm's).

    strain, strain_rate, strain_accel: (n, 6) ``[vx, vy, vz, ux, uy, uz]`` (1, 1/m), per s, per s^2;
    area_scale: (n,) A/A0 = 1/|v_bar|; nodes: (n,) global node indices; t: s.
    """

    t: float
    nodes: tuple[int, ...]
    strain: np.ndarray
    strain_rate: np.ndarray
    strain_accel: np.ndarray
    area_scale: np.ndarray

    def __post_init__(self) -> None:
        t = float(self.t)
        if not math.isfinite(t):
            raise ValueError(f"SegmentReference.t must be finite, got {self.t}")
        nodes = tuple(int(k) for k in np.atleast_1d(np.asarray(self.nodes)))
        n = len(nodes)
        if n == 0:
            raise ValueError("SegmentReference needs at least one node")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "nodes", nodes)
        for name in ("strain", "strain_rate", "strain_accel"):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != (n, 6):
                raise ValueError(f"SegmentReference.{name} must be ({n}, 6) for {n} nodes, "
                                 f"got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"SegmentReference.{name} has non-finite values")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        area = np.array(self.area_scale, dtype=float)
        if area.shape != (n,):
            raise ValueError(f"SegmentReference.area_scale must be ({n},), got {area.shape}")
        if not np.all(np.isfinite(area)) or np.any(area <= 0.0):
            raise ValueError("SegmentReference.area_scale must be finite and > 0")
        area.setflags(write=False)
        object.__setattr__(self, "area_scale", area)

    @classmethod
    def _trusted(cls, t: float, nodes: tuple[int, ...], strain, strain_rate, strain_accel,
                 area_scale) -> "SegmentReference":
        """A reference from arrays this module computed itself (shapes and finiteness hold by
        construction): the per-step hot path skips __post_init__'s checks and copies."""
        ref = object.__new__(cls)
        for name, value in (("t", float(t)), ("nodes", nodes), ("strain", strain),
                            ("strain_rate", strain_rate), ("strain_accel", strain_accel),
                            ("area_scale", area_scale)):
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value.setflags(write=False)
            object.__setattr__(ref, name, value)
        return ref

    def select(self, nodes) -> "SegmentReference":
        """The same reference restricted to ``nodes`` (global indices, all present here)."""
        wanted = tuple(int(k) for k in np.atleast_1d(np.asarray(nodes)))
        first = self.nodes[0] if self.nodes else 0
        if (wanted and self.nodes[-1] - first + 1 == len(self.nodes)
                and wanted == tuple(range(wanted[0], wanted[-1] + 1))
                and first <= wanted[0] and wanted[-1] <= self.nodes[-1]):
            rows = slice(wanted[0] - first, wanted[-1] - first + 1)  # contiguous: views
            return SegmentReference._trusted(self.t, wanted, self.strain[rows],
                                             self.strain_rate[rows], self.strain_accel[rows],
                                             self.area_scale[rows])
        index = {k: i for i, k in enumerate(self.nodes)}
        wanted = [int(k) for k in np.atleast_1d(np.asarray(nodes))]
        missing = [k for k in wanted if k not in index]
        if missing:
            raise ValueError(f"nodes {missing} are not in this reference (has {self.nodes[0]}.."
                             f"{self.nodes[-1]})")
        rows = np.array([index[k] for k in wanted])
        return SegmentReference(self.t, tuple(wanted), self.strain[rows], self.strain_rate[rows],
                                self.strain_accel[rows], self.area_scale[rows])


Profile = Callable[[np.ndarray, np.ndarray, "Scenario"], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _empty(t: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    shape = np.broadcast_shapes(t.shape, k.shape) + (6,)
    x = np.zeros(shape)
    x[..., 2] = 1.0
    return x, np.zeros(shape), np.zeros(shape)


def _bending(t, k, sc):
    arm, w, a = sc.arm, sc.frequency, sc.amplitude_scale
    s = k * arm.ds
    shape = np.where(k <= arm.n_nodes / 2.0, s / arm.length, (s - arm.length) / arm.length)
    x, xt, xtt = _empty(t, k)
    sin, cos = np.sin(w * t), np.cos(w * t)
    x[..., 3] = a * 30.0 * shape * sin
    xt[..., 3] = a * 30.0 * shape * w * cos
    xtt[..., 3] = -a * 30.0 * shape * w**2 * sin
    x[..., 4] = a * 40.0 * shape * cos
    xt[..., 4] = -a * 40.0 * shape * w * sin
    xtt[..., 4] = -a * 40.0 * shape * w**2 * cos
    return x, xt, xtt


def _torsion(t, k, sc):
    arm, w, a = sc.arm, sc.frequency, sc.amplitude_scale
    shape = k * arm.ds / arm.length
    x, xt, xtt = _empty(t, k)
    x[..., 5] = a * 60.0 * shape * np.cos(w * t)
    xt[..., 5] = -a * 60.0 * shape * w * np.sin(w * t)
    xtt[..., 5] = -a * 60.0 * shape * w**2 * np.cos(w * t)
    return x, xt, xtt


def _shear(t, k, sc):
    arm, w, a = sc.arm, sc.frequency, sc.amplitude_scale
    phase = w * (t - 1.0 + k * arm.ds / arm.length)
    x, xt, xtt = _empty(t, k)
    for c in (0, 1):
        x[..., c] = a * 4.0 * np.sin(phase)
        xt[..., c] = a * 4.0 * w * np.cos(phase)
        xtt[..., c] = -a * 4.0 * w**2 * np.sin(phase)
    return x, xt, xtt


def _extension(t, k, sc):
    w, a = sc.frequency, sc.amplitude_scale
    x, xt, xtt = _empty(t, k)
    x[..., 2] = 1.0 + a * 0.25 * (np.cos(w * t) - 1.0)
    xt[..., 2] = -a * 0.25 * w * np.sin(w * t)
    xtt[..., 2] = -a * 0.25 * w**2 * np.cos(w * t)
    return x, xt, xtt


_PROFILES: dict[str, Profile] = {"bending": _bending, "torsion": _torsion, "shear": _shear,
                                 "extension": _extension}


@dataclass(frozen=True)
class Scenario:
    """One reference scenario on one arm.

    name: one of SCENARIOS; duration: s; arm: the ArmDescription with the scenario's taper
    (uniform for shear); frequency: omega, rad/s; amplitude_scale: multiplier of the reference's
    deviation from the undeformed strain; ramp_time: s of the ramp-in from the undeformed strain
    (0: none; module docstring).
    """

    name: str
    duration: float
    arm: ArmDescription
    frequency: float
    amplitude_scale: float
    _profile: Profile = field(repr=False, compare=False, default=None)
    ramp_time: float = 0.0

    def __post_init__(self) -> None:
        _check_name(self.name)
        if self._profile is None:
            object.__setattr__(self, "_profile", _PROFILES[self.name])

    def _nodes(self, nodes) -> np.ndarray:
        k = np.atleast_1d(np.asarray(nodes))
        if k.ndim != 1 or k.size == 0:
            raise ValueError(f"nodes must be a non-empty 1-D array of node indices, got shape "
                             f"{k.shape}")
        if not np.issubdtype(k.dtype, np.integer):
            if not np.all(np.isfinite(k)) or np.any(k != np.round(k)):
                raise ValueError(f"node indices must be integers, got {k}")
            k = k.astype(int)
        if np.any(k < 0) or np.any(k > self.arm.n_nodes):
            raise ValueError(f"node indices must be in 0..{self.arm.n_nodes}, got {k.min()}.."
                             f"{k.max()}")
        return k

    def evaluate(self, times, nodes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Strain, rate, acceleration at ``times`` (s, shape (T,) or scalar) and ``nodes`` (n,).

        Returns three arrays of shape (T, n, 6) (or (n, 6) for a scalar time).
        """
        k = self._nodes(nodes).astype(float)
        t = np.asarray(times, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ValueError("times must be finite")
        if t.ndim > 1:
            raise ValueError(f"times must be a scalar or 1-D, got shape {t.shape}")
        tt = t[:, None] if t.ndim == 1 else t
        return self._ramped(tt, *self._profile(tt, k, self))

    def _ramped(self, t, x, xt, xtt):
        """Apply the ramp-in (module docstring) to strain, rate, acceleration at times t."""
        if self.ramp_time <= 0.0:
            return x, xt, xtt
        tr = self.ramp_time
        tau = np.clip(np.asarray(t, dtype=float) / tr, 0.0, 1.0)
        inside = tau < 1.0
        r = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        r1 = np.where(inside, 30.0 * tau**2 * (1.0 - tau) ** 2 / tr, 0.0)
        r2 = np.where(inside, 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / tr**2, 0.0)
        r, r1, r2 = (np.asarray(a)[..., None] for a in (r, r1, r2))
        d = x - UNDEFORMED_STRAIN
        return (UNDEFORMED_STRAIN + r * d, r * xt + r1 * d, r * xtt + 2.0 * r1 * xt + r2 * d)

    def without_ramp(self) -> "Scenario":
        """The paper's reference (no ramp-in): what runs are scored against."""
        return self if self.ramp_time == 0.0 else dataclasses.replace(self, ramp_time=0.0)

    def strain_field(self, t, s) -> np.ndarray:
        """The reference strain [vx, vy, vz, ux, uy, uz] (1, 1/m) as a continuous function of arc
        length ``s`` (m, shape (M,), each in [0, L]) at time ``t`` (s, scalar or shape (T,)).

        Returns (M, 6), or (T, M, 6) for times (T,). The same formulas as :meth:`evaluate` with a
        fractional node index k = s/ds; equal to evaluate() at the nodes s = j ds (k within 1e-12
        of an integer is taken as that integer, so the node values are bit-identical). Bending
        jumps at s = L/2: s <= L/2 takes the k <= N/2 branch, as node N/2 (the last node of the
        arm's first half) does; an integrator must treat [0, L/2] and [L/2, L] separately.
        """
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if s.ndim != 1 or s.size == 0:
            raise ValueError(f"s must be a non-empty 1-D array of arc lengths, got shape {s.shape}")
        length = self.arm.length
        if not np.all(np.isfinite(s)) or np.any(s < -1e-12 * length) or np.any(
                s > length * (1.0 + 1e-12)):
            raise ValueError(f"s must be in [0, L = {length}] m, got {s.min()}..{s.max()}")
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ValueError("t must be finite")
        if t.ndim > 1:
            raise ValueError(f"t must be a scalar or 1-D, got shape {t.shape}")
        k = s / self.arm.ds
        nearest = np.round(k)
        k = np.where(np.abs(k - nearest) <= 1e-12 * np.maximum(1.0, nearest), nearest, k)
        tt = t[:, None] if t.ndim == 1 else t
        strain, _, _ = self._ramped(tt, *self._profile(tt, k, self))
        return strain

    def area_scale(self, t, nodes) -> np.ndarray:
        """A/A0 = 1/|v_bar| at time t (s) for nodes (n,): shape (n,) (or (T, n) for times (T,))."""
        strain, _, _ = self.evaluate(t, nodes)
        return 1.0 / np.linalg.norm(strain[..., :3], axis=-1)

    def reference(self, t: float, nodes) -> SegmentReference:
        """The reference at time t (s, scalar) for global node indices ``nodes`` (n,)."""
        if np.ndim(t) != 0:
            raise ValueError("reference() takes a scalar time; use evaluate() for a series")
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"reference time must be finite, got {t}")
        k = self._nodes(nodes)
        strain, rate, accel = self._ramped(t, *self._profile(np.asarray(t), k.astype(float), self))
        area = 1.0 / np.sqrt(np.einsum("ij,ij->i", strain[:, :3], strain[:, :3]))
        return SegmentReference._trusted(t, tuple(k.tolist()), strain, rate, accel, area)

    def segment_reference(self, segment: int, t: float) -> SegmentReference:
        """The reference of segment 1..n_segments at time t (s)."""
        return self.reference(t, self.arm.segment_nodes(segment))

    def arm_reference(self, t: float) -> SegmentReference:
        """Whole-arm reference at time t: N+1 rows, nodes 0..N (node 0 by continuity, s = 0)."""
        return self.reference(t, np.arange(self.arm.n_nodes + 1))

    def replace(self, **changes) -> "Scenario":
        return dataclasses.replace(self, **changes)

    def description(self) -> dict:
        """JSON-able: reference_gen.sources.build_source rebuilds this scenario from it."""
        return {"kind": self.name, "duration": self.duration,
                "amplitude_scale": self.amplitude_scale, "frequency": self.frequency,
                "ramp_time": self.ramp_time}


def arm_reference(scenario: Scenario, t: float) -> SegmentReference:
    """Whole-arm reference (N+1 rows, nodes 0..N) at time t (s); its area_scale feeds
    RodSimulator.set_area_scale."""
    return scenario.arm_reference(t)


def default_amplitude_scale(name: str, arm: ArmDescription) -> float:
    """The paper's literal amplitude scale (module docstring): L/L_hydrogel for bending, torsion
    and shear (x10 on the 10x silicone arms), 1 for extension."""
    _check_name(name)
    if name in ("bending", "torsion", "shear"):
        return arm.length / HYDROGEL_LENGTH
    return 1.0


def similar_shape_amplitude_scale(name: str, arm: ArmDescription) -> float:
    """Geometric similarity: the same arm shape at any size (L_hydrogel/L for the curvature
    scenarios, 1 for the dimensionless strain scenarios)."""
    _check_name(name)
    if name in ("bending", "torsion"):
        return HYDROGEL_LENGTH / arm.length
    return 1.0


def _check_name(name: str) -> None:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIOS)}")


def get_scenario(name: str, arm: ArmDescription, **overrides) -> Scenario:
    """The scenario ``name`` (one of SCENARIOS) on ``arm``.

    overrides: amplitude_scale (dimensionless; default from default_amplitude_scale),
    frequency_scale (multiplies the paper's omega; default 1), duration (s), ramp_time (s of the
    ramp-in; default 0, the paper's reference: the nodes and the in-process loop pass
    DEFAULT_RAMP_TIME for a run that starts at rest).
    """
    _check_name(name)
    unknown = sorted(set(overrides) - set(_OVERRIDES))
    if unknown:
        raise ValueError(f"unknown scenario override(s) {unknown}; valid: {', '.join(_OVERRIDES)}")
    amplitude = overrides.get("amplitude_scale")
    amplitude = default_amplitude_scale(name, arm) if amplitude is None else float(amplitude)
    frequency_scale = float(overrides.get("frequency_scale", 1.0))
    duration = float(overrides.get("duration", DURATIONS[name]))
    ramp_time = float(overrides.get("ramp_time", 0.0))
    for key, value in (("amplitude_scale", amplitude), ("frequency_scale", frequency_scale),
                       ("duration", duration)):
        if not math.isfinite(value) or value <= 0.0:
            raise ValueError(f"{key} must be finite and > 0, got {value}")
    if not (math.isfinite(ramp_time) and ramp_time >= 0.0):
        raise ValueError(f"ramp_time must be finite and >= 0 s, got {ramp_time}")
    if name == "extension" and amplitude >= 2.0:
        raise ValueError(f"extension amplitude_scale must be < 2 (vz = 1 - 0.5 scale at its "
                         f"minimum must stay > 0), got {amplitude}")
    if name == "shear":
        scenario_arm = arm.replace(tip_radius=arm.base_radius)
        omega = 2.0 * math.pi * SHEAR_WAVE_SPEED / arm.length
    else:
        scenario_arm = arm
        omega = 2.0 * math.pi / 120.0
    return Scenario(name=name, duration=duration, arm=scenario_arm,
                    frequency=omega * frequency_scale, amplitude_scale=amplitude,
                    _profile=_PROFILES[name], ramp_time=ramp_time)
