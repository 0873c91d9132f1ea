"""VRobotix shared contracts: the one place for wire messages, key expressions and the trajectory layout."""
