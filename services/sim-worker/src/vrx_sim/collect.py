"""Single-machine collection: scripted operators drive sessions as fast as the CPU allows (no real-time wait)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vrx_sim.operators import SceneView, ScriptedOperator
from vrx_sim.session import SimSession
from vrx_sim.world import World, shared_world

LAPSE_SEED_OFFSET = 1_000_003  # the operator's randomness is seeded apart from the scene's


@dataclass(frozen=True)
class EpisodeRun:
    seed: int
    status: str
    reason: str
    duration_s: float
    success: bool
    grasped: bool
    path: Path | None


def scene_view(session: SimSession, rng: np.random.Generator) -> SceneView:
    task, data = session.task, session.data
    lapse_prob = 0.0

    def lapse() -> bool:
        return bool(rng.uniform() < lapse_prob)

    view = SceneView(
        tcp=lambda: data.site_xpos[session.world.index.ee_site].copy(),
        cube=lambda: task.cube_pos(data).copy(),
        target=lambda: task.target.copy(),
        grasped=lambda: task.is_grasped(session.model, data),
        lapse=lapse,
    )

    def set_lapse(p: float) -> None:
        nonlocal lapse_prob
        lapse_prob = p

    view.set_lapse_prob = set_lapse  # type: ignore[attr-defined]
    return view


def run_episode(session: SimSession, seed: int, operator_id: str | None = None) -> EpisodeRun:
    session.start_episode(seed)
    rng = np.random.default_rng(seed + LAPSE_SEED_OFFSET)
    view = scene_view(session, rng)
    operator = ScriptedOperator(
        session.world.task_name,
        session.mode,
        view,
        seed + LAPSE_SEED_OFFSET,
        first_seq=session.gate.last_seq + 1,
    )
    view.set_lapse_prob(operator.model.lapse_prob)  # type: ignore[attr-defined]
    dt = 1.0 / session.world.physics.tick_hz
    while True:
        t = session.tick_count * dt
        msg = operator.act(t)
        if msg is not None:
            session.offer_input(msg)
        if session.tick().done:
            break
    out = session.outcome
    assert out is not None
    return EpisodeRun(seed, out.status, out.reason, out.duration_s, out.success, out.grasped, session.path)


def collect(
    task: str,
    mode: str,
    episodes: int,
    seed: int,
    out_dir: Path | None,
    robot: str = "panda",
    world: World | None = None,
) -> Iterator[EpisodeRun]:
    """Run `episodes` episodes with seeds seed, seed+1, ...; yields each as it finishes."""
    world = world or shared_world(robot, task)
    session = SimSession(world, mode=mode, operator_id=f"scripted-{mode}", out_dir=out_dir)
    for i in range(episodes):
        yield run_episode(session, seed + i)


ProgressHook = Callable[[EpisodeRun], None]
