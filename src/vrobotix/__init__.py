"""VRobotix: crowd teleoperation of simulated robots, turned into datasets and policies."""
