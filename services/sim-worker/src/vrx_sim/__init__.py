"""Sim-worker: MuJoCo sessions, control mappings, tasks, scripted operators and the trajectory recorder."""
