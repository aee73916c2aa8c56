"""Rod simulator of soft-arm (pure library; the ROS nodes live in cosserat_sim.ros)."""
