"""LeRobot robots of lerobot-normals (``--robot.type=xarm``)."""
