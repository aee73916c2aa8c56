"""Checks and conversions of what a segment's law is given (segment_controller.law): states
(n, 6), one row per node of the segment, and references (reference_gen's SegmentReference or
any object with its attributes)."""
from __future__ import annotations

import math

import numpy as np

from arm_interface.description import ACTUATION_MODELS, SegmentDescription

from .law_settings import (
    LAW_BACKENDS,
    NO_OPTIONS,
    REFERENCE_RATES,
    TIMINGS,
    ControlGains,
    LawOptions,
)


def contiguous(a) -> np.ndarray:
    """A C-contiguous, aligned float64 array of ``a`` (itself when it is one: the compiled
    backend's inputs; views on received bytes are often unaligned)."""
    if (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
            and a.flags.aligned):
        return a
    return np.array(a, dtype=np.float64, order="C")


def is_segment_reference(value) -> bool:
    """A reference_gen SegmentReference (checked by name: the law does not import reference_gen)."""
    cls = type(value)
    return cls.__name__ == "SegmentReference" and cls.__module__ == "reference_gen.scenarios"


def as_state(name: str, value, n: int) -> np.ndarray:
    """``value`` as a float array, checked to be (n, 6) and finite."""
    a = np.asarray(value, dtype=float)
    if a.shape != (n, 6):
        raise ValueError(f"{name} must be ({n}, 6) for this segment's {n} nodes, got {a.shape}")
    # one reduction: the sum is finite iff every element is (barring an overflow of the sum,
    # which only values near 1e308 can cause: no strain or rate is that)
    if not math.isfinite(a.sum()):
        raise ValueError(f"{name} has non-finite values")
    return a


def check_reference(name: str, reference, nodes: tuple[int, ...], segment: int) -> None:
    """Raise unless ``reference`` is a reference for ``nodes`` (segment ``segment``'s), with a
    finite time t (s), finite strain, strain_rate, strain_accel (n, 6) and area_scale (n,) > 0."""
    if is_segment_reference(reference):
        # validated when it was made (reference_gen builds it from its own finite formulas)
        if reference.nodes != nodes:
            raise ValueError(f"{name} is for nodes {tuple(reference.nodes)}, but segment "
                             f"{segment} owns nodes {nodes}")
        return
    for attr in ("t", "nodes", "strain", "strain_rate", "strain_accel", "area_scale"):
        if not hasattr(reference, attr):
            raise TypeError(f"{name} must be a SegmentReference (missing .{attr})")
    if tuple(int(k) for k in reference.nodes) != nodes:
        raise ValueError(f"{name} is for nodes {tuple(reference.nodes)}, but segment "
                         f"{segment} owns nodes {nodes}")
    if not math.isfinite(float(reference.t)):
        raise ValueError(f"{name}.t must be finite")
    n = len(nodes)
    for attr in ("strain", "strain_rate", "strain_accel"):
        as_state(f"{name}.{attr}", getattr(reference, attr), n)
    area = np.asarray(reference.area_scale, dtype=float)
    if area.shape != (n,) or not np.all(np.isfinite(area)) or np.any(area <= 0.0):
        raise ValueError(f"{name}.area_scale must be ({n},), finite and > 0")


def check_law_arguments(segment: SegmentDescription, gains: ControlGains, timing: str,
                        reference_rate: str, options: LawOptions | None,
                        law_backend: str) -> LawOptions:
    """Raise unless SegmentController's arguments make a law (its docstring); returns the
    options (LawOptions() for None)."""
    if not isinstance(segment, SegmentDescription):
        raise TypeError(f"segment must be a SegmentDescription, got {type(segment).__name__}")
    if not isinstance(gains, ControlGains):
        raise TypeError(f"gains must be ControlGains, got {type(gains).__name__}")
    if timing not in TIMINGS:
        raise ValueError(f"timing must be one of {TIMINGS}, got {timing!r}")
    if law_backend not in LAW_BACKENDS:
        raise ValueError(f"law_backend must be one of {LAW_BACKENDS}, got {law_backend!r}")
    if reference_rate not in REFERENCE_RATES:
        raise ValueError(f"reference_rate must be one of {REFERENCE_RATES}, got "
                         f"{reference_rate!r}")
    if segment.actuation_model not in ACTUATION_MODELS:
        raise ValueError(f"segment {segment.segment}: actuation_model must be one of "
                         f"{ACTUATION_MODELS}, got {segment.actuation_model!r}")
    n = len(segment.nodes)
    if n == 0 or len(segment.radius) != n:
        raise ValueError(f"segment {segment.segment}: needs one radius per node, got "
                         f"{len(segment.radius)} radii for {n} nodes")
    radius = np.asarray(segment.radius, dtype=float)
    if not np.all(np.isfinite(radius)) or np.any(radius <= 0.0):
        raise ValueError(f"segment {segment.segment}: radii must be finite and > 0")
    if not (math.isfinite(segment.damping_time) and segment.damping_time >= 0.0):
        raise ValueError(f"segment {segment.segment}: damping_time must be finite and >= 0, "
                         f"got {segment.damping_time}")
    options = options if options is not None else NO_OPTIONS
    if not isinstance(options, LawOptions):
        raise TypeError(f"options must be LawOptions, got {type(options).__name__}")
    if options.actuator_lag > 0.0 and timing != "sampled":
        raise ValueError("the lag-aware feedforward (actuator_lag > 0) needs sampled timing")
    if options.adaptation_time > 0.0 and (timing != "sampled"
                                          or segment.actuation_model != "active_stress"):
        raise ValueError("the adaptive feedforward (adaptation_time > 0) needs sampled "
                         "timing and the active_stress actuation model")
    return options
