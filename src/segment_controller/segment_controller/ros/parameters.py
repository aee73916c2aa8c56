"""The segment controller node's parameters beyond the gains: the law's options and the
estimator, declared at start-up (read-only), and the live retune of the gains (pure checks).
"""
from __future__ import annotations

import math
from dataclasses import asdict, replace

from arm_interface.config import ParameterError
from arm_interface.ros_params import declare_typed, has_kind
from segment_controller.estimation import EstimatorSettings, SegmentEstimator
from segment_controller.law import ControlGains, LawOptions


def declare_law_options(node) -> LawOptions | None:
    """What the controller knows of its actuators and whether it adapts its feedforward
    (segment_controller.law.LawOptions): ``actuator_lag`` s, ``lag_inversion``,
    ``max_force`` N, ``max_moment`` N m, ``adaptation_time`` s; all 0 (the default): no
    options, the law as before."""
    values = {"actuator_lag": declare_typed(node, "actuator_lag", 0.0, "a number >= 0 (s)"),
              "lag_inversion": declare_typed(node, "lag_inversion", "full",
                                             "full or feedforward: what inverts actuator_lag"),
              "max_force": declare_typed(node, "max_force", 0.0, "a number >= 0 (N)"),
              "max_moment": declare_typed(node, "max_moment", 0.0, "a number >= 0 (N m)"),
              "adaptation_time": declare_typed(node, "adaptation_time", 0.0,
                                               "a number >= 0 (s)")}
    try:
        options = LawOptions(**values)
    except ValueError as exc:
        # LawOptions names the field at fault ("LawOptions.<name> must ..."): name that key
        key = next((k for k in values if f"LawOptions.{k} " in str(exc)), "/".join(values))
        raise ParameterError(key, str(exc)) from None
    return None if options == LawOptions(lag_inversion=options.lag_inversion) else options


def declare_estimator(node, segment) -> SegmentEstimator | None:
    """``estimator`` (default false: the state is used as it comes, full sensing with rates
    only) and its EstimatorSettings fields (defaults: EstimatorSettings()). With it the node
    takes sparse channels, states without rates and gaps (a dropped sample: empty names)."""
    on = declare_typed(node, "estimator", False,
                      "a boolean: estimate every node's strain from sparse channels")
    base = EstimatorSettings()
    values = {name: declare_typed(node, name, getattr(base, name), expected)
              for name, expected in (("filter_time_constant", "a number >= 0 (s)"),
                                     ("curvature_filter_time_constant", "a number >= 0 (s)"),
                                     ("bandwidth_memory", "a number >= 0 (s)"),
                                     ("spatial_terms", "an integer >= 0"),
                                     ("use_measured_rates", ""),
                                     ("noise_memory", "a number >= 0 (s)"),
                                     ("curvature_noise_share", "a number >= 0"),
                                     ("filter_noise_share", "a number >= 0"))}
    try:
        settings = EstimatorSettings(**values)
    except ValueError as exc:
        raise ParameterError("estimator parameters", str(exc)) from None
    return SegmentEstimator(segment, settings) if on else None


def retune(gains: ControlGains, changes) -> tuple[ControlGains, str]:
    """``gains`` with ``changes`` ((name, value) pairs of a parameter request) applied to the
    gain parameters; others are left to rclpy (which refuses read-only ones). Returns (gains,
    "") or (the unchanged gains, the reason) when a value is not a finite number >= 0: all of
    one request or none."""
    names = asdict(gains)
    new = {}
    for name, value in changes:
        if name not in names:
            continue
        ok = has_kind(value, float) and math.isfinite(float(value)) and float(value) >= 0.0
        if not ok:
            return gains, f"{name}: expected a gain >= 0 (finite), got {value!r}"
        new[name] = float(value)
    return (replace(gains, **new) if new else gains), ""
