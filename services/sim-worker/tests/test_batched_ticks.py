"""Sessions ticked together (their IK steps solved as one stack) do exactly what they do ticked one by one."""

from __future__ import annotations

import numpy as np

from vrx_sim.collect import OPERATOR_SEED_OFFSET, scene_view
from vrx_sim.control.ik import IKSolver, ik_model, solve_many
from vrx_sim.operators import ScriptedOperator
from vrx_sim.robots.description import load_description
from vrx_sim.session import SimSession, control_many, tick_many
from vrx_sim.world import shared_world

DT = 0.01


def _sessions(n: int) -> list[tuple[SimSession, ScriptedOperator]]:
    """Mixed tasks (two scenes, one IK model), modes (IK, posture, handle, hybrid) and seeds."""
    out = []
    for i in range(n):
        task = ("push", "stack", "place")[i % 3]
        mode = ("controller", "posture", "controller", "hybrid", "handle")[i % 5]
        s = SimSession(shared_world("panda", task), mode=mode)
        s.start_episode(10 + i)
        # Handle and hybrid sessions get a controller operator's stream: thumbsticks and buttons mapped their way.
        modality = "posture" if mode == "posture" else "controller"
        out.append((s, ScriptedOperator(task, modality, scene_view(s), 10 + i + OPERATOR_SEED_OFFSET)))
    return out


def test_ticking_sessions_together_equals_ticking_each_alone() -> None:
    together, alone = _sessions(10), _sessions(10)
    for _ in range(350):
        for s, op in together + alone:
            if s.active and (msg := op.act(s.tick_count * DT)) is not None:
                s.offer_input(msg)
        ticking = [s for s, _ in together if s.active]
        results = tick_many(ticking)
        expected = [s.tick() for s, _ in alone if s.active]
        assert results == expected
    for (a, _), (b, _) in zip(together, alone, strict=True):
        assert a.tick_count == b.tick_count > 100
        assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.ctrl, b.data.ctrl)
    # The operators' steps are nearly all free steps (daqp only where a bound or a clearance row binds: both
    # ways are compared in the next test).
    solvers = [s.mapping.ik for s, _ in together if s.mapping.ik is not None]
    assert sum(ik.stacked_solves for ik in solvers) > 1000


def test_solve_many_answers_each_problem_as_solve_alone_does() -> None:
    rng = np.random.default_rng(3)
    problems, fresh = [], []
    for name in ("panda", "vrx_arm6", "panda"):
        desc = load_description(name)
        model = ik_model(desc)
        for _ in range(4):
            a, b = IKSolver(desc, model), IKSolver(desc, model)
            lo, hi = a._qmin[a._arm_v], a._qmax[a._arm_v]
            q = lo + (hi - lo) * rng.uniform(0.2, 0.8, size=lo.shape)
            pos, rot = a.ee_pose(q)
            pos = pos + rng.uniform(-0.05, 0.05, size=3)
            pos[2] = max(pos[2], 0.43) if rng.uniform() < 0.5 else pos[2]
            problems.append((a, q, pos, rot, DT))
            fresh.append((b, q, pos, rot, DT))
    got = solve_many(problems)
    want = [b.solve(q, pos, rot, dt) for b, q, pos, rot, dt in fresh]
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)
    # Both ways of solving a step were taken: the free step of the stack, and daqp where a bound binds.
    solvers = [p[0] for p in problems]
    assert sum(ik.qp_solves for ik in solvers) > 0 and sum(ik.stacked_solves for ik in solvers) > 0
    # A problem asked again (the same solver, the same arguments) is answered from its last solve.
    assert solve_many([problems[1], problems[0]]) == [got[1], got[0]]
    assert solve_many([problems[0]])[0] is got[0]


def test_a_session_whose_part_of_the_stack_raises_gets_its_error_and_the_others_their_steps() -> None:
    """A failing plan, and a failing step inside the stacked solve (then each step is solved alone)."""
    sessions, twins = _sessions(4), _sessions(4)
    for (s, op), (t, _) in zip(sessions, twins, strict=True):
        msg = op.act(0.0)
        assert msg is not None
        s.offer_input(msg)
        t.offer_input(msg)
    broken_plan, broken_step = sessions[1][0], sessions[2][0]

    def plan(_inp: object) -> None:
        raise RuntimeError("plan bug")

    broken_plan.mapping.plan = plan  # type: ignore[method-assign]
    broken_step.mapping.q_cmd = np.zeros(3)  # a bug's arm configuration: 3 joints of the arm's 7
    arm_qs, _ = control_many([s for s, _ in sessions])
    assert isinstance(arm_qs[1], RuntimeError) and str(arm_qs[1]) == "plan bug"
    assert isinstance(arm_qs[2], ValueError) and "broadcast" in str(arm_qs[2])
    for k in (0, 3):
        twin = twins[k][0]
        expected, _ = control_many([twin])
        assert np.array_equal(arm_qs[k], expected[0])  # type: ignore[arg-type]
