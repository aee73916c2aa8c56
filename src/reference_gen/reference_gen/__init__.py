"""Reference scenarios of the paper (pure library; the ROS node lives in reference_gen.ros)."""
from reference_gen.scenarios import (
    SCENARIOS,
    Scenario,
    SegmentReference,
    arm_reference,
    default_amplitude_scale,
    get_scenario,
)

__all__ = ["SCENARIOS", "Scenario", "SegmentReference", "arm_reference",
           "default_amplitude_scale", "get_scenario"]
