"""The IK objective written out on arrays equals mink's FrameTask + PostureTask objective, and the solver's
steps equal the ones mink's problem gives, on random configurations and targets."""

from __future__ import annotations

import daqp
import mink
import mujoco
import numpy as np
import pytest
from mink.limits.collision_avoidance_limit import compute_contact_normal_jacobian

from vrx_sim.control import kernels
from vrx_sim.control.ik import LIMIT_GAIN, SETTLED_STEP_RAD, IKSolver, TableClearance, ik_model, kinematic_chain
from vrx_sim.robots.description import load_description
from vrx_sim.scene import TABLE_TOP_Z

DT = 0.01


@pytest.fixture(scope="module", params=["panda", "vrx_arm6"])
def solver(request: pytest.FixtureRequest) -> IKSolver:
    desc = load_description(request.param)
    return IKSolver(desc, ik_model(desc))


def _random_case(ik: IKSolver, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An arm configuration within its ranges and a target within ~10 cm and ~0.5 rad of its tcp pose."""
    lo, hi = ik._qmin[ik._arm_v], ik._qmax[ik._arm_v]
    q = lo + (hi - lo) * rng.uniform(0.1, 0.9, size=lo.shape)
    pos, rot = ik.ee_pose(q)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0.0, 0.5)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    turn = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
    return q, pos + rng.uniform(-0.1, 0.1, size=3), turn @ rot


def _mink_objective(ik: IKSolver, q_arm: np.ndarray, pos: np.ndarray, rot: np.ndarray) -> mink.Objective:
    config = mink.Configuration(ik.model)
    q = ik.model.qpos0.copy()
    q[ik.arm_q] = q_arm
    config.update(q)
    ik.ee.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot), pos))
    problem = mink.build_ik(config, ik.tasks, DT, damping=ik.weights.damping, limits=[])
    return mink.Objective(problem.P, problem.q)


def test_objective_equals_minks_build_ik(solver: IKSolver) -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        q, pos, rot = _random_case(solver, rng)
        H_ref, c_ref = _mink_objective(solver, q, pos, rot)
        solver._sync(q)
        H, c = solver.objective(pos, rot)
        scale = max(1.0, float(np.abs(H_ref).max()), float(np.abs(c_ref).max()))
        assert np.abs(H - H_ref).max() <= 1e-9 * scale
        assert np.abs(c - c_ref).max() <= 1e-9 * scale


def test_chain_kinematics_equal_mujocos_site_pose_and_jacobian(solver: IKSolver) -> None:
    """The compiled kinematics of the chain to the end-effector (the stacked IK step's) against mj_kinematics
    and mj_jacSite, at random configurations."""
    rng = np.random.default_rng(3)
    model, data = solver.model, solver.configuration.data
    lo, hi = solver._qmin[solver._arm_v], solver._qmax[solver._arm_v]
    xpos, xmat, jac = np.zeros(3), np.zeros(9), np.zeros((6, model.nv))
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    work, frames = np.zeros(kernels.CHAIN_WORK), np.zeros((2, len(solver._chain[4]), 3))  # jnt_type's joints
    for _ in range(100):
        q_arm = lo + (hi - lo) * rng.uniform(size=lo.shape)
        solver._sync(q_arm)
        mujoco.mj_jacSite(model, data, jacp, jacr, solver.site)
        kernels.chain_frames(data.qpos.copy(), *solver._chain, xpos, xmat, jac, work, frames)
        assert np.abs(xpos - data.site_xpos[solver.site]).max() <= 1e-12
        assert np.abs(xmat - data.site_xmat[solver.site]).max() <= 1e-12
        assert np.abs(jac - np.vstack([jacp, jacr])).max() <= 1e-12


def test_a_chain_with_a_ball_joint_is_refused_by_name() -> None:
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='ball'/><geom size='0.1'/><site name='tip'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="ball or free joint"):
        kinematic_chain(model, 0)


def test_solve_steps_equal_the_steps_of_minks_problem(solver: IKSolver) -> None:
    """Far from the table (no clearance rows): one solve equals daqp on mink's objective with the same bounds."""
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(60):
        q, pos, rot = _random_case(solver, rng)
        solver._last = None
        tcp, _ = solver.ee_pose(q)
        if tcp[2] < 0.2:  # near the table the clearance rows join in; compared in the behaviour tests
            continue
        H_ref, c_ref = _mink_objective(solver, q, pos, rot)
        arm = solver._arm_v
        lower, upper = np.zeros(solver.model.nv), np.zeros(solver.model.nv)
        lower[arm] = np.maximum(LIMIT_GAIN * (solver._qmin[arm] - q), -solver._vmax[arm] * DT)
        upper[arm] = np.minimum(LIMIT_GAIN * (solver._qmax[arm] - q), solver._vmax[arm] * DT)
        dq, _, flag, _ = daqp.solve(H_ref, c_ref, np.zeros((0, solver.model.nv)), upper, lower)
        assert flag >= 0
        expected = q + np.asarray(dq)[arm]
        got = solver.solve(q, pos, rot, DT)
        assert np.abs(got - expected).max() <= 1e-9
        checked += 1
    assert checked >= 20


def test_a_converged_arm_on_an_unmoved_target_skips_the_solve_and_the_solve_would_not_move_it(
    solver: IKSolver,
) -> None:
    desc = solver.desc
    fresh = IKSolver(desc, solver.model)
    q = np.asarray(desc.home, dtype=float)
    pos, rot = solver.ee_pose(q)
    target = pos + np.array([0.03, -0.02, 0.02])
    solver._last = None
    skipped_at = None
    for i in range(400):
        before = solver._last
        q_next = solver.solve(q, target, rot, DT)
        if before is not None and solver._last is before:  # nothing was solved this call
            skipped_at = i
            break
        q = q_next
    assert skipped_at is not None, "the arm never settled on a fixed target"
    assert np.array_equal(q_next, q)
    # What the solver would have done from here: a step below the threshold.
    fresh._last = None
    step = np.abs(fresh.solve(q, target, rot, DT) - q).max()
    assert step < SETTLED_STEP_RAD
    # A target that moves is solved again.
    moved = solver.solve(q, target + np.array([0.0, 0.0, 0.01]), rot, DT)
    assert np.abs(moved - q).max() > 1e-4


def _reference_clearance_rows(limit: TableClearance, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the table clearance pair by pair with mink's witness-point Jacobians (the bound as documented)."""
    model, far = limit.model, limit.collision_detection_distance
    fromto, normal = np.zeros(6), np.zeros(3)
    jac1, jac2 = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    G, h = [], []
    for g1, g2 in limit.geom_id_pairs:
        dist = mujoco.mj_geomDistance(model, data, g1, g2, far, fromto)
        if abs(dist - far) < 1e-12:
            continue
        row = compute_contact_normal_jacobian(model, data, g1, g2, fromto, normal, jac1, jac2)
        G.append((-1.0 if dist >= 0 else 1.0) * row)
        h.append(limit.gain * (dist - limit.minimum_distance_from_collisions))
    return np.array(G).reshape(-1, model.nv), np.array(h)


def test_table_clearance_rows_equal_minks_witness_point_jacobians(solver: IKSolver) -> None:
    rng = np.random.default_rng(5)
    limit = solver.near_limits[0]
    assert isinstance(limit, TableClearance)
    q = np.asarray(solver.desc.home, dtype=float)
    pos, rot = solver.ee_pose(q)
    seen = 0
    for _ in range(400):  # down to the table and along it: pairs come in and out of range, some penetrate
        goal = np.array([pos[0] + rng.uniform(-0.1, 0.1), pos[1] + rng.uniform(-0.1, 0.1), TABLE_TOP_Z - 0.05])
        q = solver.solve(q, goal, rot, DT)
        solver._sync(q)
        data = solver.configuration.data
        G_ref, h_ref = _reference_clearance_rows(limit, data)
        got = limit.compute_qp_inequalities(solver.configuration, DT)
        assert got.G is not None and got.h is not None
        assert got.G.shape == G_ref.shape
        assert np.abs(got.G - G_ref).max(initial=0.0) <= 1e-9
        assert np.abs(got.h - h_ref).max(initial=0.0) <= 1e-12
        seen += len(h_ref)
    assert seen > 100


def test_table_broadphase_keeps_every_pair_in_range_and_little_more(solver: IKSolver) -> None:
    limit = solver.near_limits[0]
    assert isinstance(limit, TableClearance)
    model, far = limit.model, limit.collision_detection_distance
    q = np.asarray(solver.desc.home, dtype=float)
    pos, rot = solver.ee_pose(q)
    rng = np.random.default_rng(2)
    dropped = kept_total = in_range_total = 0
    for _ in range(300):
        goal = np.array([pos[0] + rng.uniform(-0.1, 0.1), pos[1] + rng.uniform(-0.1, 0.1), TABLE_TOP_Z + 0.06])
        goal[2] += rng.uniform(-0.08, 0.0)
        q = solver.solve(q, goal, rot, DT)
        solver._sync(q)
        data = solver.configuration.data
        kept = set(limit._broadphase_survivors(data).tolist())
        in_range = {
            i
            for i, (g1, g2) in enumerate(limit.geom_id_pairs)
            if mujoco.mj_geomDistance(model, data, g1, g2, far, None) < far
        }
        assert in_range <= kept
        dropped += len(limit.geom_id_pairs) - len(kept)
        kept_total += len(kept)
        in_range_total += len(in_range)
    assert dropped > 300  # the hand's upper geoms are out of range most of the time
    # Each geom's lowest point bounds it tightly (bounding spheres kept 1.4x the pairs in range here).
    assert kept_total <= 1.15 * in_range_total


def test_near_the_table_each_step_is_daqps_on_the_qp_with_the_clearance_rows(solver: IKSolver) -> None:
    """Over the table and slowly into it: a step whose free solution (within its bounds) keeps the rows in range
    skips daqp, one that breaks a row does not; every step equals daqp's on the whole QP (objective, bounds,
    rows), and both kinds occur."""
    rng = np.random.default_rng(9)
    q = np.asarray(solver.desc.home, dtype=float)
    pos, rot = solver.ee_pose(q)
    arm = solver._arm_v
    rows_held = rows_broken = 0
    goal = pos.copy()
    for i in range(800):
        # A hand that drifts over the table (the rows in range hold), then presses into it at 10 cm/s: slow enough
        # for the free step to stay within the speed bounds, so that only the rows stop it.
        goal[:2] += rng.uniform(-0.002, 0.002, size=2)
        goal[2] = TABLE_TOP_Z + 0.03 - (0.001 * (i % 100 - 40) if i % 100 >= 40 else 0.0)
        solver._sync(q)
        H, c = solver.objective(goal, rot)
        rows = solver._clearance_rows(DT) if solver._near_table() else None
        lower, upper = solver._arm_bounds(q, DT)
        expected = q + solver._solve_qp(H, c, lower, upper, rows)[arm]
        solver._last = None
        got = solver.solve(q, goal, rot, DT)
        assert np.abs(got - expected).max() <= 1e-8
        free = np.linalg.solve(H[np.ix_(arm, arm)], -c[arm])
        if rows is not None and np.all((free >= lower) & (free <= upper)):
            G, h = rows
            if np.all(G[:, arm] @ free <= h):
                rows_held += 1
            else:
                rows_broken += 1
        q = got
    assert rows_held > 20 and rows_broken > 5, (rows_held, rows_broken)
