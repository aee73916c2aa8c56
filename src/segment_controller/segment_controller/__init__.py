"""Decentralized segment controller (pure law; the ROS node lives in segment_controller.ros).

The names below load segment_controller.law on first use, so a process that runs only the node
imports numpy after it has set up its start-up signal handling (arm_interface.early_stop)."""

__all__ = ["ControlGains", "LawMatrices", "SegmentController"]


def __getattr__(name: str):
    if name in __all__:
        from segment_controller import law

        return getattr(law, name)
    raise AttributeError(f"module 'segment_controller' has no attribute {name!r}")
