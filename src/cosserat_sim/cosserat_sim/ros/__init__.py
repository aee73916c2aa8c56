"""ROS 2 nodes of the simulator package: simulator node, bag recorder, rosbag2/MCAP writer."""
