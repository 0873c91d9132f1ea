"""Task 3, precision stacking: put a cube on top of a tower of five cubes without toppling it."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from vrx_sim.scene import CUBE_HALF, TABLE_TOP_Z, add_cube
from vrx_sim.tasks.base import (
    RANDOMISATION_RADIUS,
    SETTLED_SPEED,
    CubeBinding,
    Task,
    bind_cube,
    place_cube,
    sample_in_disc,
)

CUBE_START = (0.45, -0.15)
TOWER_CENTER = (0.55, 0.12)
TOWER_HEIGHT = 5
XY_TOLERANCE = 0.02  # the cube's centre over the tower's top centre
TOWER_SHIFT_TOLERANCE = 0.01  # every tower cube stays where it was


class StackTask(Task):
    name = "stack"
    phases = ("reach", "grasp", "transport", "place", "done")
    time_limit_s = 45.0

    def build(self, spec: mujoco.MjSpec) -> None:
        add_cube(spec, self.cube_name, [0.9, 0.75, 0.2, 1])
        for i in range(TOWER_HEIGHT):
            shade = 0.35 + 0.08 * i
            add_cube(spec, f"tower{i}", [shade, shade, shade + 0.1, 1])

    def _bind_extra(self, model: mujoco.MjModel) -> None:
        self.tower: list[CubeBinding] = [bind_cube(model, f"tower{i}") for i in range(TOWER_HEIGHT)]

    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        return {
            "cube_xy": sample_in_disc(rng, CUBE_START, RANDOMISATION_RADIUS).tolist(),
            "tower_xy": sample_in_disc(rng, TOWER_CENTER, RANDOMISATION_RADIUS).tolist(),
        }

    def place(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict[str, Any]) -> None:
        assert self.cube is not None
        place_cube(data, self.cube, np.asarray(params["cube_xy"]))
        txy = np.asarray(params["tower_xy"])
        for i, cube in enumerate(self.tower):
            place_cube(data, cube, txy, TABLE_TOP_Z + CUBE_HALF * (2 * i + 1))
        self.target = np.array([txy[0], txy[1], TABLE_TOP_Z + CUBE_HALF * (2 * TOWER_HEIGHT + 1)])
        self._tower_xy = txy

    def _views(self, data: mujoco.MjData) -> None:
        super()._views(data)
        top = self.tower[-1]
        self._top_z = data.qpos[top.qpos + 2 : top.qpos + 3]

    def rest_height(self) -> float:
        return TABLE_TOP_Z + CUBE_HALF

    def tower_intact(self, data: mujoco.MjData) -> bool:
        for i, cube in enumerate(self.tower):
            p = data.qpos[cube.qpos : cube.qpos + 3]
            if math.dist(p[:2], self._tower_xy) > TOWER_SHIFT_TOLERANCE:
                return False
            if abs(p[2] - (TABLE_TOP_Z + CUBE_HALF * (2 * i + 1))) > 0.005:
                return False
        return True

    def check_failure(self, data: mujoco.MjData) -> str | None:
        lost = super().check_failure(data)
        if lost is not None:
            return lost
        if data is not self._viewed:
            self._views(data)
        if self._top_z[0] < TABLE_TOP_Z + CUBE_HALF * (2 * TOWER_HEIGHT - 1) - 0.02:
            return "the tower toppled"
        return None

    def check_success(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool) -> bool:
        (x, y, z), (tx, ty, tz) = self.cube_pos(data).tolist(), self.target.tolist()
        on_top = math.hypot(x - tx, y - ty) <= XY_TOLERANCE
        level = abs(z - tz) < 0.006
        return on_top and level and not grasped and self.cube_speed(data) < SETTLED_SPEED and self.tower_intact(data)

    def next_phase(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool, success: bool) -> int:
        if success:
            return 4
        pos = self.cube_pos(data).tolist()
        if grasped:
            tx, ty, _ = self.target.tolist()
            return 3 if math.hypot(pos[0] - tx, pos[1] - ty) < 0.04 else 2  # above the tower
        return 1 if math.dist(self.ee_pos(data).tolist(), pos) < 0.05 else 0
