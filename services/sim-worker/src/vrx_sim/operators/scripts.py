"""What a person does to solve each task, as a sequence of intentions (move the gripper there, close, wait).

Scripts are generators: they look at the scene (as the operator sees it through the headset) between actions,
so they retry a grasp that slipped or re-push a cube that stopped short, as people do. Goals are positions of
the robot's tool centre point in the world frame.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from vrx_sim.scene import CUBE_HALF

Vec = np.ndarray


@dataclass(frozen=True)
class Move:
    """Bring the tool centre to goal. A callable goal is looked at again before each correction; judge is the
    error the person watches (default: how far the tool is from the goal)."""

    goal: Vec | Callable[[], Vec]
    tolerance: float
    careful: bool = False  # fine placement: slower, more corrections
    judge: Callable[[], float] | None = None
    abort: Callable[[], bool] | None = None  # seen going wrong: the person stops and rethinks

    def current_goal(self) -> Vec:
        return self.goal() if callable(self.goal) else self.goal


@dataclass(frozen=True)
class Grip:
    closure: float  # 0 open .. 1 closed (an analog trigger; a pinch can only be open or closed)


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
    # Whether the person slips at this critical moment; the operator that looks through this view sets it.
    lapse: Callable[[], bool] = field(default=lambda: False)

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
        yield Grip(0.0)
        yield Move(_xy(view.cube(), view.cube()[2] + 0.09), tolerance=0.02)
        yield Move(view.cube() + GRASP_DZ * UP, tolerance=0.009, careful=True)
        yield Grip(1.0)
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
    yield Grip(0.0)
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
    carry = view.target()[2] + 0.06  # the held cube clears the tower top by 4 cm
    for _ in range(MAX_ATTEMPTS):
        yield from pick(view, carry)
        yield from put_down(view, carry, release_dz=0.0)
        yield Wait(0.6)
        if np.linalg.norm(view.cube() - view.target()) < 0.015:
            return


def push_script(view: SceneView) -> Iterator[Action]:
    """Closed fingers as a paddle: line up behind the cube, push through, look, re-align if it veered."""
    yield Grip(1.0)
    paddle_z = CUBE_HALF + 0.02  # fingertips 5 mm above the cube centre: low enough not to tip it (mu 0.6)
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
        overshoot = 0.02 * u if view.lapse() else 0.0 * u

        def through(u: Vec = u, overshoot: Vec = overshoot) -> Vec:
            # The person watches the cube, not the gripper: move on by what the cube still lacks.
            return _xy(view.tcp() + (view.target() - view.cube()) + overshoot, paddle_z)

        def cube_miss() -> float:
            return float(np.linalg.norm((view.target() - view.cube())[:2]))

        def slipping(u: Vec = u) -> bool:
            rel = (view.cube() - view.tcp())[:2]
            lateral = abs(float(u[0] * rel[1] - u[1] * rel[0]))
            return lateral > 0.02 or float(rel @ u[:2]) < 0.0

        yield Move(through, tolerance=0.015, careful=True, judge=cube_miss, abort=slipping)
        yield Wait(0.3)
        yield Move(view.tcp() - 0.03 * u + 0.06 * UP, tolerance=0.03)


SCRIPTS: dict[str, Callable[[SceneView], Iterator[Action]]] = {
    "push": push_script,
    "place": place_script,
    "stack": stack_script,
}
