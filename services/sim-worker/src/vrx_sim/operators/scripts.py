"""What a person does to solve each task, as a sequence of intentions (move the gripper there, close, wait).

Scripts are generators: they look at the scene (as the operator sees it through the headset) between actions,
so they retry a grasp that slipped or re-push a cube that stopped short, as people do. Goals are positions of
the robot's tool centre point in the world frame.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from vrx_sim.scene import CUBE_HALF

Vec = np.ndarray


@dataclass(frozen=True)
class Move:
    goal: Vec
    tolerance: float
    careful: bool = False  # fine placement: slower, more corrections


@dataclass(frozen=True)
class Grip:
    closed: bool


@dataclass(frozen=True)
class Wait:
    seconds: float


Action = Move | Grip | Wait


@dataclass
class SceneView:
    """What the operator sees: read live from the simulation."""

    tcp: Callable[[], Vec]
    cube: Callable[[], Vec]
    target: Callable[[], Vec]
    grasped: Callable[[], bool]
    lapse: Callable[[], bool]  # draws whether the person slips at this critical moment

    def cube_lifted(self) -> bool:
        return bool(self.grasped() and self.cube()[2] > CUBE_HALF + 0.02)


UP = np.array([0.0, 0.0, 1.0])
SAFE_Z = 0.12  # carry height above the table for grasp-and-place
GRASP_DZ = 0.008  # tool centre slightly above the cube centre: fingertips clear the table
MAX_ATTEMPTS = 4


def _xy(v: Vec, z: float) -> Vec:
    return np.array([v[0], v[1], z])


def pick(view: SceneView, carry_z: float) -> Iterator[Action]:
    """Open, hover, descend, close, lift; retried while the cube does not come up with the gripper."""
    for _attempt in range(MAX_ATTEMPTS):
        yield Grip(closed=False)
        yield Move(_xy(view.cube(), view.cube()[2] + 0.09), tolerance=0.02)
        yield Move(view.cube() + GRASP_DZ * UP, tolerance=0.009, careful=True)
        yield Grip(closed=True)
        yield Wait(0.25)
        yield Move(_xy(view.tcp(), carry_z), tolerance=0.03)
        if view.cube_lifted():
            return
        yield Move(view.tcp() + 0.05 * UP, tolerance=0.03)


def put_down(view: SceneView, carry_z: float, release_dz: float) -> Iterator[Action]:
    goal = view.target()
    yield Move(_xy(goal, carry_z), tolerance=0.02)
    yield Move(_xy(goal, max(goal[2] + 0.05, carry_z - 0.06)), tolerance=0.012)
    drop = 0.012 + 0.02 * float(view.lapse())  # a lapse: letting go too high
    yield Move(goal + (GRASP_DZ + release_dz + drop) * UP, tolerance=0.007, careful=True)
    yield Grip(closed=False)
    yield Wait(0.3)
    yield Move(view.tcp() + 0.08 * UP, tolerance=0.03)


def place_script(view: SceneView) -> Iterator[Action]:
    for _ in range(MAX_ATTEMPTS):
        yield from pick(view, SAFE_Z)
        yield from put_down(view, SAFE_Z, release_dz=0.0)
        yield Wait(0.6)  # success is judged once the cube rests
        if np.linalg.norm(view.cube() - view.target()) < 0.02:
            return


def stack_script(view: SceneView) -> Iterator[Action]:
    carry = view.target()[2] + 0.1
    for _ in range(MAX_ATTEMPTS):
        yield from pick(view, carry)
        yield from put_down(view, carry, release_dz=0.0)
        yield Wait(0.6)
        if np.linalg.norm(view.cube() - view.target()) < 0.015:
            return


def push_script(view: SceneView) -> Iterator[Action]:
    """Closed gripper as a paddle: line up behind the cube, push through, look, re-align if it veered."""
    yield Grip(closed=True)
    paddle_z = CUBE_HALF + 0.012  # fingertips just below the cube's centre: it slides, it does not tip
    for _ in range(MAX_ATTEMPTS + 2):
        cube, target = view.cube(), view.target()
        d = target[:2] - cube[:2]
        dist = float(np.linalg.norm(d))
        if dist < 0.015:
            return
        u = np.append(d / dist, 0.0)
        behind = _xy(cube - (CUBE_HALF + 0.035) * u, paddle_z)
        yield Move(behind + 0.07 * UP, tolerance=0.015)
        yield Move(behind, tolerance=0.008, careful=True)
        overshoot = 0.015 if view.lapse() else 0.0
        end = _xy(target - (CUBE_HALF + 0.012 - overshoot) * u, paddle_z)
        yield Move(end, tolerance=0.015)
        yield Wait(0.3)
        yield Move(view.tcp() - 0.03 * u + 0.06 * UP, tolerance=0.03)


SCRIPTS: dict[str, Callable[[SceneView], Iterator[Action]]] = {
    "push": push_script,
    "place": place_script,
    "stack": stack_script,
}
