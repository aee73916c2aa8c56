"""ROS 2 node of the segment controller (one process per segment), and its gain parameters
(checked here without ROS too: `soft-arm launch` validates them before starting anything)."""
from __future__ import annotations

from dataclasses import asdict, fields


def declare_gain_parameters(node):
    """Declare ``gains`` (a preset of segment_controller.law.GAIN_PRESETS, default DEFAULT_GAINS)
    and one parameter per ControlGains field (default: the preset's value); returns ControlGains.
    Raises ValueError for an unknown preset or an invalid gain."""
    from arm_interface.ros_params import declare_typed
    from segment_controller.law import DEFAULT_GAINS, ControlGains

    preset = declare_typed(node, "gains", DEFAULT_GAINS,
                           "a gain preset (integral, paper) that p1..i2 start from")
    base = asdict(check_gains(preset))
    values = {f.name: declare_typed(node, f.name, float(base[f.name]),
                                    "a gain >= 0 (finite); takes effect at the next state",
                                    tunable=True)
              for f in fields(ControlGains)}
    return check_gains(preset, values)


def check_gains(preset: str, overrides=None):
    """ControlGains of a GAIN_PRESETS name with ``overrides`` (gain name -> value) applied.
    Raises ParameterError (one line naming the preset or the gain) for an unknown preset, an
    unknown gain name or a gain that is negative or not finite. Imports no ROS."""
    import math

    from arm_interface.config import ParameterError
    from segment_controller.law import GAIN_PRESETS, ControlGains

    if preset not in GAIN_PRESETS:
        raise ParameterError("gains", f"unknown gain preset {preset!r}; expected one of "
                                      f"{', '.join(sorted(GAIN_PRESETS))}")
    values = asdict(GAIN_PRESETS[preset])
    names = [f.name for f in fields(ControlGains)]
    for name, value in (overrides or {}).items():
        if name not in names:
            raise ParameterError(name, f"unknown gain; expected one of {', '.join(names)}")
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not math.isfinite(value) or value < 0.0):
            raise ParameterError(name, f"expected a gain >= 0 (finite), got {value}")
        values[name] = float(value)
    return ControlGains.from_mapping(values)
