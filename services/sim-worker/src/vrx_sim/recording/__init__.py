"""Trajectory recording: one crash-tolerant MCAP file per episode (layout in vrx_schemas.trajectory)."""

from vrx_sim.recording.reader import Trajectory, TrajectoryError, read_outline, read_summary, read_trajectory
from vrx_sim.recording.writer import TrajectoryWriter

__all__ = ["Trajectory", "TrajectoryError", "TrajectoryWriter", "read_outline", "read_summary", "read_trajectory"]
