"""Task 2, grasp and place: grasp a cube, carry it and put it down at a target location."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from vrx_sim.scene import CUBE_HALF, TABLE_TOP_Z, add_cube, add_target_marker
from vrx_sim.tasks.base import RANDOMISATION_RADIUS, SETTLED_SPEED, Task, place_cube, sample_in_disc

CUBE_START = (0.5, -0.15)
TARGET_CENTER = (0.5, 0.15)
PLACE_TOLERANCE = 0.03  # m between the cube's resting centre and the target


class PlaceTask(Task):
    """Phases: reach the cube, grasp it, transport it, place it (release at the target), done."""

    name = "place"
    phases = ("reach", "grasp", "transport", "place", "done")
    time_limit_s = 40.0

    def build(self, spec: mujoco.MjSpec) -> None:
        add_cube(spec, self.cube_name, [0.2, 0.35, 0.85, 1])
        add_target_marker(spec, "target", 0.03, [0.2, 0.8, 0.3, 0.6])

    def _bind_extra(self, model: mujoco.MjModel) -> None:
        self._target_mocap = int(model.body("target").mocapid[0])

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "cube_xy": sample_in_disc(rng, CUBE_START, RANDOMISATION_RADIUS).tolist(),
            "target_xy": sample_in_disc(rng, TARGET_CENTER, RANDOMISATION_RADIUS).tolist(),
        }

    def place(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict[str, Any]) -> None:
        assert self.cube is not None
        place_cube(data, self.cube, np.asarray(params["cube_xy"]))
        tx, ty = params["target_xy"]
        data.mocap_pos[self._target_mocap] = [tx, ty, TABLE_TOP_Z]
        self.target = np.array([tx, ty, TABLE_TOP_Z + CUBE_HALF])

    def check_success(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool) -> bool:
        close = math.dist(self.cube_pos(data).tolist(), self.target.tolist()) <= PLACE_TOLERANCE
        return close and not grasped and self.cube_speed(data) < SETTLED_SPEED

    def next_phase(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool, success: bool) -> int:
        if success:
            return 4
        pos = self.cube_pos(data).tolist()
        if grasped:
            tx, ty, _ = self.target.tolist()
            return 3 if math.hypot(pos[0] - tx, pos[1] - ty) < 0.04 else 2  # near the target
        near = math.dist(self.ee_pos(data).tolist(), pos) < 0.05
        return 1 if near else 0
