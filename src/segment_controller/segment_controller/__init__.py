"""Decentralized segment controller (pure law; the ROS node lives in segment_controller.ros)."""
from segment_controller.law import ControlGains, LawMatrices, SegmentController

__all__ = ["ControlGains", "LawMatrices", "SegmentController"]
