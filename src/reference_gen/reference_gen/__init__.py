"""Reference scenarios of the paper (pure library; the ROS node lives in reference_gen.ros).

The names below load reference_gen.scenarios on first use, so a process that runs only the node
imports numpy after it has set up its start-up signal handling (arm_interface.early_stop)."""

__all__ = ["SCENARIOS", "Scenario", "SegmentReference", "arm_reference",
           "default_amplitude_scale", "get_scenario"]


def __getattr__(name: str):
    if name in __all__:
        from reference_gen import scenarios

        return getattr(scenarios, name)
    raise AttributeError(f"module 'reference_gen' has no attribute {name!r}")
