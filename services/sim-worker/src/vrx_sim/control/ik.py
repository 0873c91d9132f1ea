"""Differential IK with mink: the end-effector follows a target pose, within joint and speed limits, and the
hand and fingers keep off the table (collision avoidance limit).

mink solves on a robot-only model (the robot plus the table), which is much smaller than the task scene: the
QP has the robot's degrees of freedom only and the collision check sees only robot and table geoms.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import daqp
import mink
import mujoco
import numpy as np

from vrx_sim import mjnative
from vrx_sim.control import kernels
from vrx_sim.robots.description import RobotDescription, load_description
from vrx_sim.robots.loader import robot_spec
from vrx_sim.scene import TABLE_CENTER, TABLE_GEOM, TABLE_HALF, TABLE_TOP_Z


def ik_model(desc: RobotDescription) -> mujoco.MjModel:
    """Robot plus table, collision geometry only, every geom named (mink addresses geoms by name).

    Visual geoms and meshes go (IK never looks at them; their BVHs are nearly all of a model's 25 MB), and
    the arena is small: each session's IK data then takes 1 MB instead of 14.
    """
    spec = robot_spec(desc)
    spec.worldbody.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(TABLE_HALF),
        pos=[TABLE_CENTER[0], TABLE_CENTER[1], TABLE_TOP_Z - TABLE_HALF[2]],
    )
    for geom in list(spec.geoms):
        if geom.contype == 0 and geom.conaffinity == 0:
            spec.delete(geom)
    used = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)
    for i, geom in enumerate(spec.geoms):
        if not geom.name:
            geom.name = f"_geom{i}"
    spec.memory = IK_ARENA_BYTES
    return spec.compile()


def kinematic_chain(model: mujoco.MjModel, site: int) -> tuple[np.ndarray, ...]:
    """The path of bodies from the world to the site's body, with its joints, as the arrays of
    `kernels.chain_frames` (qpos0 first): what the end-effector's pose and Jacobian depend on."""
    path: list[int] = []
    body = int(model.site_bodyid[site])
    while body != 0:
        path.append(body)
        body = int(model.body_parentid[body])
    path.reverse()
    joints: list[int] = []
    start = [0]
    for b in path:
        joints.extend(range(int(model.body_jntadr[b]), int(model.body_jntadr[b]) + int(model.body_jntnum[b])))
        start.append(len(joints))
    kinds = model.jnt_type[joints]
    if not np.isin(kinds, (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)).all():
        raise ValueError("the chain to the end-effector has a ball or free joint: only hinges and slides are solved")
    f64, i64 = np.float64, np.int64
    return (
        np.ascontiguousarray(model.qpos0, dtype=f64),
        np.ascontiguousarray(model.body_pos[path], dtype=f64),
        np.ascontiguousarray(model.body_quat[path], dtype=f64),
        np.array(start, dtype=i64),
        np.ascontiguousarray(kinds, dtype=i64),
        np.ascontiguousarray(model.jnt_axis[joints], dtype=f64),
        np.ascontiguousarray(model.jnt_pos[joints], dtype=f64),
        np.ascontiguousarray(model.jnt_qposadr[joints], dtype=i64),
        np.ascontiguousarray(model.jnt_dofadr[joints], dtype=i64),
        np.ascontiguousarray(model.site_pos[site], dtype=f64),
        np.ascontiguousarray(model.site_quat[site], dtype=f64),
    )


def _colliding_geoms_of(model: mujoco.MjModel, bodies: tuple[str, ...]) -> list[str]:
    return [
        model.geom(g).name
        for g in range(model.ngeom)
        if model.body(model.geom_bodyid[g]).name in bodies and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]


# The table limit only matters when the hand is near the table: with the fingertips 1.5 cm below the tcp
# and a detection distance of 4 cm, a tcp higher than this has every pair out of range, and computing
# their distances is most of the solve.

NEAR_TABLE_M = 0.08
# A solve is skipped when the target has not moved and the last step, which led to the current command, moved no
# joint by more than this: with the task gain the next step would be smaller still, and holding the command
# instead leaves the tcp within about this many metres of where the solver would take it (far below what the
# position servos or contacts resolve).
SETTLED_STEP_RAD = 1e-7
IK_ARENA_BYTES = 1 << 20
LIMIT_GAIN = 0.95  # fraction of the distance to a joint limit that one step may cover (as mink's default)
_NO_ROWS = {n: np.zeros((0, n)) for n in range(1, 64)}
_NO_LOWER = np.full(256, -1e30)  # the lower bounds of inequality rows (G dq <= h): none
_NO_VALUES, _NO_INDICES = np.zeros(0), np.zeros(0, dtype=np.int64)


class TableClearance(mink.CollisionAvoidanceLimit):
    """mink's collision avoidance limit with two corrections for a displacement QP at 100 Hz.

    mink bounds the normal motion by gain * (d - d_min) / dt: a velocity, on a QP whose variable is the
    displacement, so 100x too loose at dt = 0.01; and by 0 once d < d_min, so a geom that got inside (the limit
    is linearised at one witness point) is never pushed back out and creeps in. Here the bound is
    gain * (d - d_min) on either side of d_min: it slows the approach and pushes a penetrating geom out.

    Only pairs within the detection distance give rows (the others would be rows of zeros bounded by
    infinity). Each row is the normal n times the difference of the witness points' velocity Jacobians; a
    point p on body b moves with J_p(p) = J_p(b) - [p - x_b]x J_r(b), so n^T J_p(p) = n^T J_p(b) +
    ((p - x_b) x n)^T J_r(b), and one Jacobian per body serves all of the body's geoms (the Panda's hand and
    fingers are 29 boxes on 3 bodies).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        geom_pairs: list[tuple[list[str], list[str]]],
        minimum_distance_from_collisions: float,
        collision_detection_distance: float,
    ) -> None:
        super().__init__(
            model,
            geom_pairs,
            minimum_distance_from_collisions=minimum_distance_from_collisions,
            collision_detection_distance=collision_detection_distance,
        )
        pairs = np.array(self.geom_id_pairs, dtype=int).reshape(-1, 2)
        self._pair_list = [(int(g1), int(g2)) for g1, g2 in pairs]
        bodies, slots = np.unique(model.geom_bodyid[pairs], return_inverse=True)
        self._bodies = [int(b) for b in bodies]
        slots = slots.reshape(-1, 2)
        self._moving = [k for k, b in enumerate(self._bodies) if model.body_weldid[b] != 0]
        # Per side of the pairs: whether any of its bodies moves (the table's side does not).
        self._sides_moving = np.array([any(k in self._moving for k in slots[:, s].tolist()) for s in (0, 1)])
        # Broadphase against one box welded to the world (the table): the box lies in the half-space below its
        # top face, so a geom whose lowest point is farther above that face than the detection distance is out
        # of range. The lowest point of a geom's bounding box (MuJoCo's geom_aabb, in the geom's frame) bounds
        # the geom's own from below, for every geom type. mink's bounding-sphere test keeps every pair here (the
        # table's sphere holds the arm), and the hand's spheres reach a few cm below its boxes and capsules.
        boxes = {g1 if model.body_weldid[model.geom_bodyid[g1]] == 0 else g2 for g1, g2 in self._pair_list}
        self._box = boxes.pop() if len(boxes) == 1 else -1
        if self._box >= 0 and (
            model.geom_type[self._box] != mujoco.mjtGeom.mjGEOM_BOX or model.body_weldid[model.geom_bodyid[self._box]]
        ):
            self._box = -1
        self._box_other = np.array([g2 if g1 == self._box else g1 for g1, g2 in self._pair_list], dtype=int)
        self._aabb_center = model.geom_aabb[self._box_other, :3].copy()
        self._aabb_half = model.geom_aabb[self._box_other, 3:].copy()
        self._box_top: tuple[np.ndarray, float] | None = None  # the box's top face: its normal, its offset
        self._survivors = np.zeros(len(pairs), dtype=np.int64)
        self._slots = np.ascontiguousarray(slots, dtype=np.int64)
        self._bodies_arr = np.array(self._bodies, dtype=np.int64)
        # Per pair: the slots whose Jacobians its row needs (moving bodies, on a side that moves).
        self._needs = [
            {int(slots[p, s]) for s in (0, 1) if self._sides_moving[s] and int(slots[p, s]) in self._moving}
            for p in range(len(pairs))
        ]
        self._body_jac = np.zeros((len(bodies), 6, model.nv))  # per body: [J_p; J_r] at the body frame
        self._witness = np.zeros((len(pairs), 6))  # per pair: mj_geomDistance's fromto (point on g1, on g2)
        self._witness_rows = list(self._witness)
        self._dist = np.zeros(len(pairs))
        # The compiled path (`rows_at`, `kernels.table_rows`): the pairs' geoms, which body slots each pair's row
        # needs, and the rows' buffers. It serves where the broadphase box is known (the rule: the table).
        self.native = self._box >= 0
        self._pairs = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
        self._needs_mask = np.zeros((len(pairs), len(bodies)), dtype=np.bool_)
        for p, needed in enumerate(self._needs):
            self._needs_mask[p, sorted(needed)] = True
        self._active = np.zeros(len(pairs), dtype=np.int64)
        self.G, self.h = np.zeros((len(pairs), model.nv)), np.zeros(len(pairs))
        self._native_data: mujoco.MjData | None = None
        self._native: tuple[Any, ...] = ()

    def warm_up(self, data: mujoco.MjData) -> None:
        """Run the compiled kernels once, at a configuration whose kinematics are computed, on arrays of the
        very types a tick passes: compiling them (or loading them from numba's cache) then happens when the IK
        solver is created, not in its first tick near the table. The compiled path (`native`) is one kernel;
        the other one calls the broadphase and the rows' kernels itself."""
        if self.native:
            self.rows_at(data)
            return
        self._broadphase_survivors(data)
        G, h = np.empty((1, self.model.nv)), np.empty(1)
        kernels.clearance_rows(
            np.zeros(1, dtype=np.int64), self._witness, self._dist, self._slots, self._sides_moving, data.xpos,
            self._bodies_arr, self._body_jac, self.gain, self.minimum_distance_from_collisions, G, h,
        )  # fmt: skip

    def _broadphase_survivors(self, data: mujoco.MjData) -> np.ndarray:
        if self._box < 0:
            return super()._broadphase_survivors(data)  # type: ignore[no-any-return]
        up, reach = self._box_top if self._box_top is not None else self._find_box_top(data)
        out = self._survivors
        count = kernels.lowest_below(
            data.geom_xpos, data.geom_xmat, self._box_other, up, self._aabb_center, self._aabb_half, reach, out
        )
        return out[:count]

    def _find_box_top(self, data: mujoco.MjData) -> tuple[np.ndarray, float]:
        """The box's top face from a data whose kinematics are computed: its normal, and the height along it
        that a geom's lowest point must be under to be in range. The box is static: its pose is the same in
        every configuration."""
        up = data.geom_xmat[self._box][2::3].copy()  # its local z axis in the world frame
        top = float(up @ data.geom_xpos[self._box]) + self.model.geom_size[self._box, 2]
        self._box_top = (up, top + self.collision_detection_distance)
        return self._box_top

    def _bind(self, data: mujoco.MjData) -> tuple[Any, ...]:
        """The arguments of `kernels.table_rows` for one data (a solver's own: bound once)."""
        if self._box_top is None:
            mujoco.mj_kinematics(self.model, data)
            self._find_box_top(data)
        assert self._box_top is not None
        up, reach = self._box_top
        broadphase = (data.geom_xpos, data.geom_xmat, self._box_other, up, self._aabb_center, self._aabb_half, reach,
                      self._survivors)  # fmt: skip
        self._native_data = data
        self._native = (
            mjnative.ADDRESSES, mjnative.address(self.model), mjnative.address(data), data.qpos, broadphase,
            self._pairs, self.collision_detection_distance, self._witness, self._dist, self._needs_mask, self._slots,
            self._sides_moving, data.xpos, self._bodies_arr, self._body_jac, self.gain,
            self.minimum_distance_from_collisions, self._active, self.G, self.h,
        )  # fmt: skip
        return self._native

    def rows_at(
        self,
        data: mujoco.MjData,
        sync: tuple[np.ndarray, np.ndarray] | None = None,
        step: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[int, bool]:
        """The rows at data's configuration, into G[:m] and h[:m], in one compiled call (`kernels.table_rows`:
        the rows of `compute_qp_inequalities`, to the bit); only where `native`. sync: (q_arm, its qpos
        addresses) set first and the kinematics computed; step: (a step of the arm dofs, their dof addresses)
        checked against the rows. Returns m and whether the step satisfies them (true without a step)."""
        native = self._native if data is self._native_data else self._bind(data)
        calls, model, data_at, qpos, *rest = native
        q_arm, qadr = sync if sync is not None else (_NO_VALUES, _NO_INDICES)
        dq, arm_v = step if step is not None else (_NO_VALUES, _NO_INDICES)
        return kernels.table_rows(calls, model, data_at, sync is not None, qpos, qadr, q_arm, *rest, dq, arm_v)  # type: ignore[call-arg, no-any-return]

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        model, data = self.model, configuration.data
        if self.native:
            m, _ = self.rows_at(data)
            if not m:
                return mink.Constraint(G=_NO_ROWS[model.nv], h=np.zeros(0))
            return mink.Constraint(G=self.G[:m].copy(), h=self.h[:m].copy())
        far = self.collision_detection_distance
        pairs, witness_rows, dist = self._pair_list, self._witness_rows, self._dist
        active = []
        for idx in self._broadphase_survivors(data).tolist():
            g1, g2 = pairs[idx]
            d = mujoco.mj_geomDistance(model, data, g1, g2, far, witness_rows[idx])
            if abs(d - far) >= 1e-12:
                dist[idx] = d
                active.append(idx)
        if not active:
            return mink.Constraint(G=_NO_ROWS[model.nv], h=np.zeros(0))
        jac, bodies, needs = self._body_jac, self._bodies, self._needs
        for k in set().union(*(needs[idx] for idx in active)):
            mujoco.mj_jacBody(model, data, jac[k, :3], jac[k, 3:], bodies[k])
        rows = np.array(active)  # in pair order (the survivors come in it), as mink's rows
        G, h = np.empty((len(active), model.nv)), np.empty(len(active))
        kernels.clearance_rows(
            rows,
            self._witness,
            dist,
            self._slots,
            self._sides_moving,
            data.xpos,
            self._bodies_arr,
            jac,
            self.gain,
            self.minimum_distance_from_collisions,
            G,
            h,
        )
        return mink.Constraint(G=G, h=h)


@dataclass(frozen=True)
class IKWeights:
    position: float = 1.0
    orientation: float = 0.5
    posture: float = 0.02
    damping: float = 1e-3
    # Fraction of the pose error corrected per tick. 1 chases every millimetre of tracking noise in one
    # 10 ms step (RMS joint accelerations of 3-4 rad/s^2); 0.5 (a 15 ms time constant) gives about the paper's
    # 1 rad/s^2; 0.25 smooths a little more but its lag costs stacking operators 20 % more time.
    frame_gain: float = 0.5


_WEIGHT_KEYS: dict[IKWeights, int] = {}  # each distinct IKWeights, numbered


class IKSolver:
    """One per session: holds the robot-only configuration that mink linearises around."""

    def __init__(
        self,
        desc: RobotDescription,
        model: mujoco.MjModel | None = None,
        weights: IKWeights | None = None,
        collision_avoidance: bool = True,
    ) -> None:
        self.desc = desc
        self.model = model if model is not None else ik_model(desc)
        self.weights = weights or IKWeights()
        # Solvers that solve_many stacks together: one IK model, the same weights. The weights go in as a number
        # (a frozen dataclass hashes all its fields on every lookup: 3 us a problem).
        self._group = (id(self.model), _WEIGHT_KEYS.setdefault(self.weights, len(_WEIGHT_KEYS)))
        self.configuration = mink.Configuration(self.model)
        self.arm_q = np.array([self.model.jnt_qposadr[self.model.joint(n).id] for n in desc.arm_joints])
        self.site = int(self.model.site(desc.ee_site).id)
        self.ee = mink.FrameTask(
            desc.ee_site,
            "site",
            position_cost=self.weights.position,
            orientation_cost=self.weights.orientation,
            gain=self.weights.frame_gain,
            lm_damping=1.0,
        )
        # The same gain on both tasks keeps their balance (the steady state) and only slows the approach.
        self.posture = mink.PostureTask(self.model, cost=self.weights.posture, gain=self.weights.frame_gain)
        q_home = self.model.qpos0.copy()
        q_home[self.arm_q] = desc.home
        self.posture.set_target(q_home)
        # Joint position and speed limits become simple variable bounds of the QP (cheaper than mink's general
        # inequalities, same constraint); the table is mink's collision avoidance limit, active near the table.
        nv = self.model.nv
        arm_v = np.array([self.model.jnt_dofadr[self.model.joint(n).id] for n in desc.arm_joints])
        self._qmin = np.zeros(nv)
        self._qmax = np.zeros(nv)
        self._vmax = np.zeros(nv)  # non-arm dofs (fingers) are not IK's to move
        self._qmin[arm_v] = self.model.jnt_range[[self.model.joint(n).id for n in desc.arm_joints], 0]
        self._qmax[arm_v] = self.model.jnt_range[[self.model.joint(n).id for n in desc.arm_joints], 1]
        self._vmax[arm_v] = desc.max_joint_speed
        self._arm_v = arm_v
        self.far_limits: list[mink.Limit] = []
        self.near_limits: list[mink.Limit] = []
        hand = _colliding_geoms_of(self.model, desc.ik_collision_geoms)
        if collision_avoidance and hand:
            self.near_limits.append(
                TableClearance(
                    self.model,
                    [(hand, [TABLE_GEOM])],
                    minimum_distance_from_collisions=0.004,
                    collision_detection_distance=0.04,
                )
            )
        self.infeasible = 0  # QPs without a solution (the arm then holds its command)
        self.stacked_solves = 0  # steps that the stacked solve of solve_many answered (no bound binding)
        self.qp_solves = 0  # steps daqp answered: a clearance row in range (near the table) or a bound binding
        self.tasks = [self.ee, self.posture]
        # Preallocated work arrays of the frame task and of daqp's bounds.
        self._q_home = q_home
        data = self.configuration.data
        self._site_xpos, self._site_xmat = data.site_xpos[self.site], data.site_xmat[self.site]  # views
        frame_cost = np.asarray(self.ee.cost, dtype=float)
        posture_cost = np.asarray(self.posture.cost, dtype=float)
        self._frame_err_coef = -self.ee.gain * frame_cost
        self._frame_jac_coef = -frame_cost
        self._posture_coef = self.posture.gain * posture_cost * posture_cost
        self._diag_const = posture_cost * posture_cost + self.weights.damping
        self._lower = np.zeros(nv)
        self._upper = np.zeros(nv)
        self._arm_qmin = self._qmin[arm_v]
        self._arm_qmax = self._qmax[arm_v]
        self._step_dt = -1.0
        # Hinge and slide joints only (a robot alone): qpos and qvel line up, and a step integrates as q + dq.
        self._linear = bool(
            np.isin(self.model.jnt_type, (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)).all()
        )
        self._arm_step = np.zeros(len(arm_v))
        self._bounds: tuple[np.ndarray, np.ndarray, np.ndarray, float] = (
            self._arm_qmin, self._arm_qmax, self._arm_step, LIMIT_GAIN
        )  # fmt: skip
        # The compiled step (kernels.ik_steps): the chain's arrays, the objective's coefficients, the height of
        # the site below which the clearance rows may join the QP.
        self._chain = kinematic_chain(self.model, self.site) if self._linear else ()
        self._objective_terms = (
            self._frame_err_coef, self._frame_jac_coef, float(self.ee.lm_damping), self._posture_coef,
            self._diag_const,
        )  # fmt: skip
        self._arm_qadr = np.ascontiguousarray(self.arm_q, dtype=np.int64)
        self._arm_dof = np.ascontiguousarray(arm_v, dtype=np.int64)
        # The table alone near the table (the rule): its rows come from its compiled path (`TableClearance.rows_at`).
        table = self.near_limits[0] if len(self.near_limits) == 1 else None
        self._table = table if isinstance(table, TableClearance) and table.native else None
        self._near_z = TABLE_TOP_Z + NEAR_TABLE_M if self.near_limits else -math.inf
        # The last solve: target position and rotation, q in, q out, the step's largest joint motion.
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None = None
        # The compiled kernels (vrx_sim.control.kernels) compiled or loaded now, at the home configuration.
        home = np.asarray(desc.home, dtype=float)
        self.objective(*self.ee_pose(home))
        if self._linear:
            _solve_group([(self, home, *self.ee_pose(home), 0.01)])
            self._last = None
        for limit in self.near_limits:
            if isinstance(limit, TableClearance):
                limit.warm_up(self.configuration.data)

    def _sync(self, q_arm: np.ndarray) -> None:
        """Forward kinematics at q_arm (the fingers stay at qpos0): what mink's Configuration.update does, minus
        the equality constraints, which no task or limit here reads."""
        data = self.configuration.data
        data.qpos[self.arm_q] = q_arm
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)

    def ee_pose(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics of the end-effector site: (position, rotation matrix)."""
        self._sync(q_arm)
        data = self.configuration.data
        return data.site_xpos[self.site].copy(), data.site_xmat[self.site].reshape(3, 3).copy()

    def objective(self, target_pos: np.ndarray, target_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The QP objective (H, c) of the frame and posture tasks at the synced configuration: `_objectives`
        on this one problem (what solve_many computes for a stack of them)."""
        nv = self.model.nv
        site_pos, site_mat, jac = np.empty((1, 3)), np.empty((1, 9)), np.empty((1, 6, nv))
        self._frame_terms(jac[0], site_pos[0], site_mat[0])
        posture_err = np.empty((1, nv))
        mujoco.mj_differentiatePos(self.model, posture_err[0], 1.0, self._q_home, self.configuration.data.qpos)
        target = (np.array([target_pos], dtype=float), np.array([target_rot], dtype=float).reshape(1, 9))
        H, c = _objectives(self, site_pos, site_mat, *target, jac, posture_err)
        return H[0], c[0]

    def _frame_terms(self, jac: np.ndarray, site_pos: np.ndarray, site_mat: np.ndarray) -> None:
        """The frame task's inputs at the synced configuration, written into the given arrays: the site's world
        Jacobian ([J_p; J_r]) and its pose (position, row-major rotation matrix)."""
        mujoco.mj_jacSite(self.model, self.configuration.data, jac[:3], jac[3:], self.site)
        site_pos[:] = self._site_xpos
        site_mat[:] = self._site_xmat

    def _near_table(self) -> bool:
        """At the synced configuration: whether the table clearance rows join the QP."""
        return bool(self.near_limits) and self._site_xpos[2] - TABLE_TOP_Z < NEAR_TABLE_M

    def solve(self, q_arm: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray, dt: float) -> np.ndarray:
        """Arm joint targets one step of dt towards the target pose, from the current arm joint angles."""
        return solve_many([(self, q_arm, target_pos, target_rot, dt)])[0]

    def _cached(self, q_arm: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray) -> np.ndarray | None:
        """The last answer where it still holds: the same problem, or a converged arm on an unmoved target."""
        last = self._last
        if (  # bytes compares are 5x faster than np.array_equal here
            last is not None and last[0].tobytes() == target_pos.tobytes() and last[1].tobytes() == target_rot.tobytes()
        ):
            q_bytes = q_arm.tobytes()
            if q_bytes == last[2].tobytes():
                return last[3]  # the same problem as last time: the same answer
            if q_bytes == last[3].tobytes() and last[4] < SETTLED_STEP_RAD:
                return last[3]  # converged on an unmoved target: the step would be below SETTLED_STEP_RAD again
        return None

    def _step_bounds(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The arm's joint limits, its joints' step limits (speed times dt) and LIMIT_GAIN."""
        if dt != self._step_dt:
            self._step_dt = dt
            self._arm_step = self._vmax[self._arm_v] * dt
            self._bounds = (self._arm_qmin, self._arm_qmax, self._arm_step, LIMIT_GAIN)
        return self._bounds

    def _arm_bounds(self, q_arm: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the arm dofs' step, for one configuration or a stack of them: LIMIT_GAIN of the way to each
        joint limit, and each joint's speed times dt."""
        self._step_bounds(dt)
        lower = np.maximum(LIMIT_GAIN * (self._arm_qmin - q_arm), -self._arm_step)
        upper = np.minimum(LIMIT_GAIN * (self._arm_qmax - q_arm), self._arm_step)
        return lower, upper

    def _clearance_rows(self, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """At the synced configuration: the table clearance rows (G dq <= h) of the QP, None if no pair is in
        range (the QP then has the bounds alone)."""
        G_rows: list[np.ndarray] = []
        h_rows: list[np.ndarray] = []
        for limit in self.near_limits:
            cons = limit.compute_qp_inequalities(self.configuration, dt)
            if cons.G is not None and cons.h is not None and len(cons.h):
                G_rows.append(cons.G)
                h_rows.append(cons.h)
        if not G_rows:
            return None
        if len(G_rows) == 1:  # one limit (the table) as a rule: its arrays as they are (np.vstack alone costs 5 us)
            return G_rows[0], np.minimum(h_rows[0], 1e30)
        return np.vstack(G_rows), np.minimum(np.concatenate(h_rows), 1e30)

    def _solve_qp(
        self,
        H: np.ndarray,
        c: np.ndarray,
        arm_lower: np.ndarray,
        arm_upper: np.ndarray,
        rows: tuple[np.ndarray, np.ndarray] | None,
    ) -> np.ndarray:
        """The step with daqp: the arm's bounds (the other dofs stay) and the clearance rows, if any."""
        lower, upper = self._lower, self._upper
        lower[self._arm_v] = arm_lower
        upper[self._arm_v] = arm_upper
        if rows is not None:
            A, h = rows
            m = h.shape[0]
            bupper = np.concatenate((upper, h))
            blower = np.concatenate((lower, _NO_LOWER[:m] if m <= len(_NO_LOWER) else np.full(m, -1e30)))
        else:
            A, bupper, blower = _NO_ROWS[self.model.nv], upper, lower
        dq, _, exitflag, _ = daqp.solve(H, c, A, bupper, blower)
        if exitflag < 0:
            self.infeasible += 1
            return np.zeros(self.model.nv)
        return np.asarray(dq)


def compile_kernels(robot: str = "panda") -> None:
    """Compile the IK kernels into numba's cache on disk (or load them from it): an IK solver does this when it
    is created, and the first one in a fresh checkout waits 20-30 s for it. The install scripts and the image
    build call this, so that no worker or test pays it later."""
    IKSolver(load_description(robot))


IKProblem = tuple[IKSolver, np.ndarray, np.ndarray, np.ndarray, float]  # solver, q_arm, target pos, rot, dt


def solve_many(problems: Sequence[IKProblem]) -> list[np.ndarray]:
    """One IK step for each problem, the arithmetic shared across problems (e.g. every session of a worker).

    Each problem is what `IKSolver.solve` takes, and each answer is what it returns: `solve` is this function
    on one problem. Problems of solvers on the same IK model, with the same weights and dt, go through the
    objective as one stack of arrays: one compiled call (`kernels.ik_steps`) serves them all.
    The step of each is the minimiser of its QP: the stacked solve of the free arm dofs where that lies within
    the bounds and keeps the clearance rows in range near the table (the QP's optimum then, as its objective
    is strictly convex), daqp where a bound or a clearance row binds.
    """
    out: list[np.ndarray | None] = [None] * len(problems)
    groups: dict[tuple[tuple[int, int], float], list[int]] = {}
    for i, (solver, q_arm, pos, rot, dt) in enumerate(problems):
        cached = solver._cached(q_arm, pos, rot)
        if cached is not None:
            out[i] = cached
        else:
            groups.setdefault((solver._group, dt), []).append(i)
    for members in groups.values():
        for i, q_out in zip(members, _solve_group([problems[i] for i in members]), strict=True):
            out[i] = q_out
    return out  # type: ignore[return-value]


def _objectives(
    first: IKSolver,
    site_pos: np.ndarray,
    site_mat: np.ndarray,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    jac: np.ndarray,
    posture_err: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The QP objectives (H, c) of a stack of problems on first's model and weights, from their frame terms
    (`IKSolver._frame_terms`), targets (n, 3) and (n, 9) row-major, and posture errors q - q*.

    The same math as `mink.build_ik` on mink's FrameTask and PostureTask with these costs, gains and damping,
    written out (`kernels.frame_objectives`, one compiled call for the stack): the weighted frame error
    cost * (-gain * e) with e = log(T_bt), and Jacobian cost * (-Jlog(T_tb) J_body); the posture task (identity
    Jacobian) adds cost^2 to the diagonal and gain * cost^2 * (q - q*) to c; then H = W^T W + (damping + lm) I
    and c = -W^T e. mink's task and problem objects cost more than the math.
    """
    n, nv = jac.shape[0], jac.shape[2]
    H, c = np.empty((n, nv, nv)), np.empty((n, nv))
    kernels.frame_objectives(
        site_pos, site_mat, target_pos, target_rot, jac, posture_err, first._frame_err_coef,
        first._frame_jac_coef, first.ee.lm_damping, first._posture_coef, first._diag_const, H, c,
    )  # fmt: skip
    return H, c


def _solve_group(problems: list[IKProblem]) -> list[np.ndarray]:
    """The steps of problems on one model with the same weights and dt: `kernels.ik_steps` for the stack (the
    chain's kinematics, the objectives, the free steps), then, for those it flags, the clearance rows near the
    table (if a pair is in range) and daqp where the free step breaks a bound or a row."""
    first, dt = problems[0][0], problems[0][4]
    if not first._linear:  # pragma: no cover - a robot with ball or free joints
        return [_solve_one(*p) for p in problems]
    n, na, nv = len(problems), len(first._arm_v), first.model.nv
    q_arms, target_pos, target_rot = np.empty((n, na)), np.empty((n, 3)), np.empty((n, 9))
    for k, (_, q_arm, pos, rot, _) in enumerate(problems):  # copies: the last solve keeps them (`_cached`)
        q_arms[k] = q_arm
        target_pos[k] = pos
        target_rot[k] = rot.reshape(9)
    H, c = np.empty((n, nv, nv)), np.empty((n, nv))
    lower, upper, q_out, flags = np.empty((n, na)), np.empty((n, na)), np.empty((n, na)), np.empty(n, dtype=np.int64)
    steps = np.empty(n)
    flagged = kernels.ik_steps(
        q_arms, target_pos, target_rot, first._chain, first._arm_qadr, first._arm_dof, first._q_home,
        first._objective_terms, first._step_bounds(dt), first._near_z, H, c, lower, upper, q_out, steps, flags,
    )  # fmt: skip
    solved_by_qp = [False] * n
    for k in np.flatnonzero(flags).tolist() if flagged else ():
        solver, q_arm = problems[k][0], problems[k][1]
        rows, holds = None, True
        if flags[k] & kernels.NEAR:
            table = solver._table
            if table is not None:  # the kinematics, the rows and their check in one compiled call
                sync, step = (q_arm, solver._arm_qadr), (q_out[k] - q_arms[k], solver._arm_dof)
                m, holds = table.rows_at(solver.configuration.data, sync, step)
                rows = (table.G[:m], table.h[:m]) if m else None
            else:
                solver._sync(q_arm)  # mj_geomDistance reads the geoms' poses from the solver's MjData
                rows = solver._clearance_rows(dt)
                holds = rows is None or _satisfies(rows, q_out[k] - q_arms[k], first._arm_v)
        if flags[k] & kernels.BOUND or not holds:
            q_out[k] = q_arm + solver._solve_qp(H[k], c[k], lower[k], upper[k], rows)[first._arm_v]
            steps[k] = np.abs(q_out[k] - q_arms[k]).max()
            solved_by_qp[k] = True
    step_sizes = steps.tolist()
    results = []
    for k, (solver, *_rest) in enumerate(problems):
        if solved_by_qp[k]:
            solver.qp_solves += 1
        else:  # no bound binds and the clearance rows, if any, hold: the free step is the QP's optimum
            solver.stacked_solves += 1
        q = q_out[k]
        results.append(q)
        solver._last = (target_pos[k], target_rot[k], q_arms[k], q, step_sizes[k])
    return results


def _satisfies(rows: tuple[np.ndarray, np.ndarray], dq_arm: np.ndarray, arm_v: np.ndarray) -> bool:
    """Whether the step (the arm's dofs; the others are 0) satisfies the clearance rows G dq <= h. A free step
    within the bounds that does is the QP's optimum (its objective is strictly convex): no daqp needed. Near
    the table this is the rule (the rows bind only while the hand closes in on the table)."""
    G, h = rows
    return bool((G[:, arm_v] @ dq_arm <= h).all())


def _solve_one(
    solver: IKSolver, q_arm: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray, dt: float
) -> np.ndarray:  # pragma: no cover - a robot with ball or free joints
    solver._sync(q_arm)
    q = solver.configuration.data.qpos
    H, c = solver.objective(target_pos, target_rot)
    rows = solver._clearance_rows(dt) if solver._near_table() else None
    dq = solver._solve_qp(H, c, *solver._arm_bounds(q_arm, dt), rows)
    q_next = q.copy()
    mujoco.mj_integratePos(solver.model, q_next, dq / dt, dt)
    q_out = q_next[solver.arm_q]
    solver._last = (target_pos.copy(), target_rot.copy(), q_arm.copy(), q_out, float(np.abs(q_out - q_arm).max()))
    return q_out
