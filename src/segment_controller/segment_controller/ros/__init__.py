"""ROS 2 node of the segment controller (one process per segment)."""
