"""Task 1, cube pushing: push a single cube from its start into a target zone on the table."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from vrx_sim.scene import CUBE_HALF, TABLE_TOP_Z, add_cube, add_target_marker
from vrx_sim.tasks.base import RANDOMISATION_RADIUS, SETTLED_SPEED, Task, place_cube, sample_in_disc

# Pushed away from the robot, so the closed fingers meet the cube with their broad side.
CUBE_START = (0.40, 0.0)
ZONE_CENTER = (0.60, 0.0)
ZONE_RADIUS = 0.05


class PushTask(Task):
    name = "push"
    phases = ("reach", "push", "done")
    uses_grasp = False
    time_limit_s = 40.0

    def build(self, spec: mujoco.MjSpec) -> None:
        add_cube(spec, self.cube_name, [0.85, 0.2, 0.2, 1])
        add_target_marker(spec, "target", ZONE_RADIUS, [0.2, 0.8, 0.3, 0.6])

    def _bind_extra(self, model: mujoco.MjModel) -> None:
        self._target_mocap = int(model.body("target").mocapid[0])

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "cube_xy": sample_in_disc(rng, CUBE_START, RANDOMISATION_RADIUS).tolist(),
            "target_xy": sample_in_disc(rng, ZONE_CENTER, RANDOMISATION_RADIUS).tolist(),
            "zone_radius": ZONE_RADIUS,
        }

    def place(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict[str, Any]) -> None:
        assert self.cube is not None
        place_cube(data, self.cube, np.asarray(params["cube_xy"]))
        tx, ty = params["target_xy"]
        data.mocap_pos[self._target_mocap] = [tx, ty, TABLE_TOP_Z]
        self.target = np.array([tx, ty, TABLE_TOP_Z + CUBE_HALF])

    def check_success(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool) -> bool:
        (x, y, z), (tx, ty, _) = self.cube_pos(data).tolist(), self.target.tolist()
        in_zone = math.hypot(x - tx, y - ty) <= ZONE_RADIUS
        on_table = abs(z - self.rest_height()) < 0.01
        return in_zone and on_table and self.cube_speed(data) < SETTLED_SPEED

    def next_phase(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool, success: bool) -> int:
        if success:
            return 2
        assert self.cube is not None
        start = self.params["cube_xy"]
        pos = self.cube_pos(data).tolist()
        moved = math.dist(pos[:2], start) > 0.005
        near = math.dist(self.ee_pos(data).tolist(), pos) < 0.08
        return 1 if (moved or near) else 0
