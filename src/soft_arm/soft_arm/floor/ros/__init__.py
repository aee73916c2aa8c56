"""The floor's twin nodes (the ROS side of soft_arm.floor): driver, controller, recorder, the
messages they send and how each process starts and ends."""
