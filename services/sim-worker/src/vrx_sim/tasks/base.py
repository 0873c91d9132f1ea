"""The task contract: each task owns its scene objects, randomisation, success check, grasp detection and phase."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import mujoco
import numpy as np

from vrx_sim.scene import CUBE_HALF, TABLE_CENTER, TABLE_HALF, TABLE_TOP_Z, RobotIndex

RANDOMISATION_RADIUS = 0.03  # the paper: initial and target positions vary within 3 cm
SETTLED_SPEED = 0.02  # m/s: a cube slower than this is at rest


def sample_in_disc(rng: np.random.Generator, center: tuple[float, float], radius: float) -> np.ndarray:
    """Uniform sample in a disc (sqrt of the radius fraction keeps the density uniform in area)."""
    r = radius * np.sqrt(rng.uniform())
    a = rng.uniform(0.0, 2.0 * np.pi)
    return np.array([center[0] + r * np.cos(a), center[1] + r * np.sin(a)])


class TaskStep(NamedTuple):
    """What a task reports each tick. failure: why the episode can no longer succeed (None while it can).
    A named tuple: one is made every tick of every session, in a third of a frozen dataclass's time."""

    phase: int
    grasped: bool
    success: bool
    failure: str | None = None


@dataclass(frozen=True)
class CubeBinding:
    body: int
    geom: int
    qpos: int  # address of the free joint's 7 qpos (x, y, z, qw, qx, qy, qz)
    dof: int  # address of its 6 dofs


def bind_cube(model: mujoco.MjModel, name: str) -> CubeBinding:
    body = model.body(name)
    joint = model.jnt_bodyid.tolist().index(body.id)
    return CubeBinding(
        body=int(body.id),
        geom=int(model.geom(f"{name}_geom").id),
        qpos=int(model.jnt_qposadr[joint]),
        dof=int(model.jnt_dofadr[joint]),
    )


def place_cube(data: mujoco.MjData, cube: CubeBinding, xy: np.ndarray, z: float = TABLE_TOP_Z + CUBE_HALF) -> None:
    data.qpos[cube.qpos : cube.qpos + 7] = [xy[0], xy[1], z, 1.0, 0.0, 0.0, 0.0]
    data.qvel[cube.dof : cube.dof + 6] = 0.0


def grasp_sensor(cube: str, side: int) -> str:
    return f"{cube}_touch_finger{side}"


def add_grasp_sensors(spec: mujoco.MjSpec, cube: str, finger_bodies: tuple[str, str]) -> None:
    """Two contact sensors: how many contacts each finger has with the cube, counted by MuJoCo with the
    collisions of every step. A pinch is a contact with both; the grasp check reads two numbers instead of
    scanning the contact list in Python (5 us a tick of every session)."""
    found, no_reduction, one_slot = 1, 0, 1  # mjtConDataField bit of "found"; data="found" reduce="none" num="1"
    for side, finger in enumerate(finger_bodies):
        spec.add_sensor(
            name=grasp_sensor(cube, side),
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=finger,
            reftype=mujoco.mjtObj.mjOBJ_BODY,
            refname=cube,
            intprm=[found, no_reduction, one_slot],
        )


def _on_table(x: float, y: float) -> bool:
    return abs(x - TABLE_CENTER[0]) <= TABLE_HALF[0] and abs(y - TABLE_CENTER[1]) <= TABLE_HALF[1]


class Task(ABC):
    """One manipulation task. Instances hold per-scene bindings; per-episode values come from reset(seed)."""

    name: ClassVar[str]
    phases: ClassVar[tuple[str, ...]]
    uses_grasp: ClassVar[bool] = True
    time_limit_s: ClassVar[float] = 40.0
    cube_name: ClassVar[str] = "cube"

    def __init__(self) -> None:
        self.cube: CubeBinding | None = None
        self.robot: RobotIndex | None = None
        self.target = np.zeros(3)
        self.params: dict[str, Any] = {}
        self._phase = 0
        self._lifted = False
        self._viewed: mujoco.MjData | None = None  # the MjData whose views below are kept (`_views`)

    # --- scene -------------------------------------------------------------------------------------------
    @abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add this task's objects to the scene spec."""

    def build_sensors(self, spec: mujoco.MjSpec, finger_bodies: tuple[str, str]) -> None:
        """Add the sensors the checks read (`add_grasp_sensors`: `is_grasped` answers for every task, whether
        or not its step asks), once the scene holds the robot and this task's objects."""
        add_grasp_sensors(spec, self.cube_name, finger_bodies)

    def bind(self, model: mujoco.MjModel, robot: RobotIndex) -> None:
        self.robot = robot
        self.cube = bind_cube(model, self.cube_name)
        self._touch = tuple(int(model.sensor(grasp_sensor(self.cube_name, side)).adr[0]) for side in (0, 1))
        self._bind_extra(model)

    def _bind_extra(self, model: mujoco.MjModel) -> None:
        return None

    # --- episode ------------------------------------------------------------------------------------------
    @abstractmethod
    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw the episode's randomised positions from the seed's generator (JSON-serialisable values)."""

    @abstractmethod
    def place(self, model: mujoco.MjModel, data: mujoco.MjData, params: dict[str, Any]) -> None:
        """Put objects and targets where params say; sets self.target (the cube's goal position)."""

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, seed: int) -> dict[str, Any]:
        self.params = self.sample(np.random.default_rng(seed))
        self.place(model, data, self.params)
        self._phase = 0
        self._lifted = False
        return self.params

    # --- per tick -----------------------------------------------------------------------------------------
    def _views(self, data: mujoco.MjData) -> None:
        """Keep views of what the checks read of data: each MjData field access makes a new numpy array, and a
        tick's checks read the cube's position four times. A session's task sees one MjData; any other is
        viewed afresh."""
        assert self.cube is not None and self.robot is not None
        self._viewed = data
        self._cube_pos = data.qpos[self.cube.qpos : self.cube.qpos + 3]
        self._cube_vel = data.qvel[self.cube.dof : self.cube.dof + 3]
        self._ee_pos = data.site_xpos[self.robot.ee_site]
        self._sensordata = data.sensordata

    def cube_pos(self, data: mujoco.MjData) -> np.ndarray:
        if data is not self._viewed:
            self._views(data)
        return self._cube_pos

    def cube_speed(self, data: mujoco.MjData) -> float:
        if data is not self._viewed:
            self._views(data)
        return math.hypot(*self._cube_vel.tolist())

    def is_grasped(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        """The cube touches both fingers at once (a pinch between the finger pads): both grasp sensors count a
        contact (`add_grasp_sensors`; MuJoCo computes them with the contacts, in mj_step and mj_forward)."""
        if data is not self._viewed:
            self._views(data)
        touch, (left, right) = self._sensordata, self._touch
        return bool(touch[left] > 0.0 and touch[right] > 0.0)

    def step(self, model: mujoco.MjModel, data: mujoco.MjData) -> TaskStep:
        grasped = self.is_grasped(model, data) if self.uses_grasp else False
        if grasped and self.cube_pos(data)[2] > self.rest_height() + 0.01:
            self._lifted = True
        success = self.check_success(model, data, grasped)
        self._phase = self.next_phase(model, data, grasped, success)
        return TaskStep(self._phase, grasped, success, self.check_failure(data))

    def check_failure(self, data: mujoco.MjData) -> str | None:
        """Irrecoverable states end the episode early: a cube that left the table cannot be brought back."""
        x, y, z = self.cube_pos(data).tolist()
        if z < TABLE_TOP_Z - CUBE_HALF or not _on_table(x, y):
            return "cube fell off the table"
        return None

    def rest_height(self) -> float:
        return TABLE_TOP_Z + CUBE_HALF

    @property
    def grasp_succeeded(self) -> bool:
        """Episode-level grasp success: the cube was held by both fingers and lifted off its support."""
        return self._lifted

    @abstractmethod
    def check_success(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool) -> bool: ...

    @abstractmethod
    def next_phase(self, model: mujoco.MjModel, data: mujoco.MjData, grasped: bool, success: bool) -> int: ...

    def ee_pos(self, data: mujoco.MjData) -> np.ndarray:
        if data is not self._viewed:
            self._views(data)
        return self._ee_pos
