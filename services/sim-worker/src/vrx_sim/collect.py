"""Single-machine collection: scripted operators drive sessions as fast as the CPU allows (no real-time wait)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from vrx_sim.operators import SceneView, ScriptedOperator
from vrx_sim.session import SimSession
from vrx_sim.world import World, shared_world

OPERATOR_SEED_OFFSET = 1_000_003  # the operator's randomness is seeded apart from the scene's


@dataclass(frozen=True)
class EpisodeRun:
    seed: int
    status: str
    reason: str
    duration_s: float
    success: bool
    grasped: bool
    path: Path | None


def scene_view(session: SimSession) -> SceneView:
    """The scene as the operator of this session sees it, read live from its simulation."""
    task, data = session.task, session.data
    site = session.world.index.ee_site
    return SceneView(
        tcp=lambda: data.site_xpos[site].copy(),
        cube=lambda: task.cube_pos(data).copy(),
        target=lambda: task.target.copy(),
        grasped=lambda: task.is_grasped(session.model, data),
    )


def scripted_operator(session: SimSession, seed: int) -> ScriptedOperator:
    """The scripted operator of an episode with this seed, continuing the session's input sequence."""
    return ScriptedOperator(
        session.world.task_name,
        session.mode,
        scene_view(session),
        seed + OPERATOR_SEED_OFFSET,
        first_seq=session.gate.last_seq + 1,
    )


def run_episode(session: SimSession, seed: int) -> EpisodeRun:
    session.start_episode(seed)
    operator = scripted_operator(session, seed)
    dt = 1.0 / session.world.physics.tick_hz
    while True:
        msg = operator.act(session.tick_count * dt)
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
