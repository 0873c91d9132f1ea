"""Menagerie-style model tests: every task scene is stepped under noisy control with zero warnings, and a
physics failure ends the episode as failed with its reason instead of MuJoCo's silent reset."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from pydantic import ValidationError

from vrx.v1 import episode_pb2
from vrx_sim.errors import PhysicsError
from vrx_sim.physics import step_checked, warning_counts
from vrx_sim.recording import read_trajectory
from vrx_sim.scene import PhysicsOptions
from vrx_sim.session import SimSession
from vrx_sim.settings import SimWorkerSettings
from vrx_sim.tasks import TASKS
from vrx_sim.world import shared_world

SECONDS = 5.0


@pytest.mark.parametrize("task", sorted(TASKS))
def test_scene_steps_under_noisy_control_without_warnings(task: str) -> None:
    world = shared_world("panda", task)
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = world.home_qpos()
    world.new_task().reset(m, d, seed=11)
    mujoco.mj_forward(m, d)
    rng = np.random.default_rng(0)
    low, high = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    ctrl = world.home_ctrl()
    for tick in range(int(SECONDS * world.physics.tick_hz)):
        # A random walk over the whole control range: fast, jerky, hitting joint limits and the table.
        ctrl = np.clip(ctrl + rng.normal(0.0, 0.05, m.nu) * (high - low), low, high)
        d.ctrl[:] = ctrl
        step_checked(m, d, world.physics.substeps, tick)
    assert not warning_counts(d).any()
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()


def test_nan_control_raises_physics_error_naming_the_warning() -> None:
    world = shared_world("panda", "place")
    d = mujoco.MjData(world.model)
    d.ctrl[0] = np.nan
    with pytest.raises(PhysicsError, match="bad ctrl"):
        step_checked(world.model, d, world.physics.substeps, tick=7)


@pytest.mark.parametrize("field", ["qpos", "qvel"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e11])
def test_a_bad_state_after_the_step_raises_physics_error(field: str, bad: float) -> None:
    """What the last substep's integration leaves is checked too (MuJoCo checks qpos and qvel at a step's
    start): non-finite values, and values beyond mjMAXVAL."""
    world = shared_world("panda", "place")
    d = mujoco.MjData(world.model)
    step_checked(world.model, d, 0, tick=4)  # zero substeps: only the checks run
    getattr(d, field)[3] = bad
    with pytest.raises(PhysicsError, match=f"bad {field}"):
        step_checked(world.model, d, 0, tick=5)


def test_a_physics_failure_ends_the_episode_as_failed_and_never_records_the_reset(tmp_path: Path) -> None:
    session = SimSession(shared_world("panda", "place"), out_dir=tmp_path)
    session.start_episode(seed=1)
    for _ in range(20):
        session.tick()
    session.data.qvel[:] = 1e12  # an exploding state: MuJoCo would warn and silently reset it
    result = session.tick()
    assert result.done and session.outcome is not None
    assert session.outcome.status == "failed" and session.outcome.reason.startswith("physics:")
    assert session.path is not None
    traj = read_trajectory(session.path)
    assert traj.outcome is not None and traj.outcome.reason.startswith("physics:")
    assert len(traj.tick) == 21  # the initial state and 20 good ticks; no reset state after them
    assert not np.array_equal(traj.qpos[-1], session.model.qpos0)  # MuJoCo's reset state never got in
    assert traj.events[-1].kind == episode_pb2.EVENT_KIND_FAILED


def test_substeps_come_from_the_environment_and_a_bad_value_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VRX_SIM_SUBSTEPS", "5")
    physics = SimWorkerSettings().physics
    assert physics.substeps == 5 and physics.timestep == pytest.approx(0.002)
    monkeypatch.setenv("VRX_SIM_SUBSTEPS", "0")
    with pytest.raises(ValidationError, match="substeps"):
        SimWorkerSettings()


def test_each_physics_setting_compiles_its_own_shared_world_and_records_it(tmp_path: Path) -> None:
    fine = shared_world("panda", "push", PhysicsOptions(substeps=5))
    default = shared_world("panda", "push")
    assert fine is shared_world("panda", "push", PhysicsOptions(substeps=5))  # compiled once
    assert default is shared_world("panda", "push", PhysicsOptions())
    assert fine.model.opt.timestep == pytest.approx(0.002)
    assert default.model.opt.timestep == pytest.approx(1 / (100 * PhysicsOptions().substeps))
    session = SimSession(fine, mode="controller", out_dir=tmp_path)
    session.start_episode(seed=2)
    for _ in range(5):
        session.tick()
    assert session.data.time == pytest.approx(5 * 0.01)  # five 10 ms ticks of five 2 ms steps
    session.end_episode("ended", "test over")
    assert session.path is not None
    header = read_trajectory(session.path).header
    assert (header.substeps, header.timestep) == (5, pytest.approx(0.002))


def _pairs_tested(model: mujoco.MjModel, data: mujoco.MjData) -> set[tuple[str, str]]:
    """The body pairs that reach the narrowphase in one collision pass (MuJoCo's contact filter callback)."""
    seen: set[tuple[str, str]] = set()

    def note(m: mujoco.MjModel, _d: mujoco.MjData, g1: int, g2: int) -> int:
        names = sorted((m.body(m.geom_bodyid[g1]).name, m.body(m.geom_bodyid[g2]).name))
        seen.add((names[0], names[1]))
        return 0  # the pair goes on to the narrowphase as it would without the callback

    mujoco.set_mjcb_contactfilter(note)
    try:
        mujoco.mj_collision(model, data)
    finally:
        mujoco.set_mjcb_contactfilter(None)
    return seen


@pytest.mark.parametrize("robot", ["panda", "vrx_arm6"])
def test_the_welded_base_is_not_collided_with_the_links_it_carries(robot: str) -> None:
    """MuJoCo's parent-child filter spares no pair whose parent is welded to the world, so the base and its
    child links are excluded by the scene: the pair never reaches the narrowphase. Exact, not an approximation:
    over the whole range of their joints, no geoms of the two come within contact distance (the Panda's
    stay 1 mm apart, the 6-axis arm's cylinders meet face to face at the joint)."""
    world = shared_world(robot, "push")
    m = world.model
    d = mujoco.MjData(m)
    root = int(m.body_rootid[m.site_bodyid[world.index.ee_site]])
    children = [b for b in range(m.nbody) if m.body_parentid[b] == root and m.body_jntnum[b]]
    assert children, "the robot's base carries a jointed link"
    d.qpos[:] = world.home_qpos()
    mujoco.mj_forward(m, d)
    tested = _pairs_tested(m, d)
    assert ("cube", "world") in tested  # the filter sees the pairs that are tested: the cube on the table
    base = m.body(root).name

    def geoms(b: int) -> list[int]:
        return [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and (m.geom_contype[g] or m.geom_conaffinity[g])]

    base_geoms = geoms(root)
    for child in children:
        assert tuple(sorted((base, m.body(child).name))) not in tested
        assert m.body_jntnum[child] == 1, "the sweep covers the link's one joint"
        jnt = m.body_jntadr[child]
        low, high = m.jnt_range[jnt] if m.jnt_limited[jnt] else (-np.pi, np.pi)
        child_geoms = geoms(child)
        for q in np.linspace(low, high, 60):
            d.qpos[m.jnt_qposadr[jnt]] = q
            mujoco.mj_kinematics(m, d)
            for g1 in base_geoms:
                for g2 in child_geoms:
                    # a contact is made below the pair's margin; the two meet at their joint, at most
                    dist = mujoco.mj_geomDistance(m, d, g1, g2, 0.05, None)
                    assert dist >= max(m.geom_margin[g1], m.geom_margin[g2]) - 1e-9, (base, m.body(child).name, q)
