"""ROS 2 node of the segment controller (one process per segment), and the gain parameters the
nodes share (the controllers, and the simulator for its initial hold at the reference of t_0)."""
from __future__ import annotations

from dataclasses import asdict, fields


def declare_gain_parameters(node):
    """Declare ``gains`` (a preset of segment_controller.law.GAIN_PRESETS, default DEFAULT_GAINS)
    and one parameter per ControlGains field (default: the preset's value); returns ControlGains.
    Raises ValueError for an unknown preset or an invalid gain."""
    from segment_controller.law import DEFAULT_GAINS, GAIN_PRESETS, ControlGains

    preset = str(node.declare_parameter("gains", DEFAULT_GAINS).value)
    if preset not in GAIN_PRESETS:
        raise ValueError(f"parameter 'gains' must be one of {sorted(GAIN_PRESETS)}, got {preset!r}")
    base = asdict(GAIN_PRESETS[preset])
    values = {f.name: float(node.declare_parameter(f.name, float(base[f.name])).value)
              for f in fields(ControlGains)}
    return ControlGains.from_mapping(values)
