"""Compiled loops (numba) for the per-tick arithmetic of the control mappings and IK on a few small arrays.

On arrays of 3 to 30 values each numpy call costs 1-5 us, far more than its arithmetic: a session's IK step
was a dozen such calls for its objective, and some twenty more for the clearance rows near the table; its
pose filters and target some thirty Python float operations. These kernels do the same arithmetic in one
compiled call each. They take plain arrays (views of MjData fields, the solvers' and mappings' own buffers);
the one that calls MuJoCo (`table_rows`) gets the C functions' addresses and the mjModel* and mjData* as
arguments (`mjnative`), so numba caches them all on disk: a process loads them in milliseconds once compiled.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import mujoco
import numpy as np
from numba import njit

from vrx_sim import mjnative

MJ_MINVAL = float(mujoco.mjMINVAL)  # below this a normal is degenerate (mju_normalize3 gives the x axis)

_F = TypeVar("_F", bound=Callable[..., Any])


def _kernel(fn: _F) -> _F:
    """Compiled on first call, cached on disk; strict IEEE arithmetic (no fastmath): numpy's values. The GIL
    stays held: a kernel takes a microsecond, and releasing the GIL would invite a thread switch."""
    return cast(_F, njit(cache=True)(fn))


@_kernel
def lowest_below(
    geom_xpos: np.ndarray,
    geom_xmat: np.ndarray,
    geoms: np.ndarray,
    up: np.ndarray,
    aabb_center: np.ndarray,
    aabb_half: np.ndarray,
    reach: float,
    out: np.ndarray,
) -> int:
    """Writes into `out` the indices k of the geoms[k] whose bounding box (geom_aabb: centre and half sizes in
    the geom's frame) has its lowest point along `up` below `reach`; returns how many."""
    count = 0
    for k in range(geoms.shape[0]):
        g = geoms[k]
        low = geom_xpos[g, 0] * up[0] + geom_xpos[g, 1] * up[1] + geom_xpos[g, 2] * up[2]
        for i in range(3):  # up . (axis i of the geom), from the row-major rotation matrix
            along = up[0] * geom_xmat[g, i] + up[1] * geom_xmat[g, 3 + i] + up[2] * geom_xmat[g, 6 + i]
            low += along * aabb_center[k, i] - abs(along) * aabb_half[k, i]
        if low < reach:
            out[count] = k
            count += 1
    return count


@_kernel
def clearance_rows(
    rows: np.ndarray,
    witness: np.ndarray,
    dist: np.ndarray,
    slots: np.ndarray,
    moving: np.ndarray,
    xpos: np.ndarray,
    bodies: np.ndarray,
    body_jac: np.ndarray,
    gain: float,
    minimum_distance: float,
    G: np.ndarray,
    h: np.ndarray,
) -> None:
    """The collision limit's rows for the pairs `rows`, into G (len(rows), nv) and h.

    Pair p has witness points witness[p, :3] on its first geom and witness[p, 3:] on its second (mj_geomDistance's
    fromto) at distance dist[p]; slots[p, s] is the body slot of side s, whose Jacobian [J_p; J_r] at the body
    frame is body_jac[slot] and whose frame is at xpos[bodies[slot]]; a side s with moving[s] false is welded
    to the world. The row is n^T (J(p2) - J(p1)) with n the unit normal from p1 to p2 (the x axis where the
    points coincide, as mju_normalize3), negated unless the pair penetrates, and a point p on body b moves with
    n^T J_p(p) = n^T J_p(b) + ((p - x_b) x n)^T J_r(b). h is gain * (d - minimum_distance).
    """
    nv = G.shape[1]
    for j in range(rows.shape[0]):
        p = rows[j]
        n0 = witness[p, 3] - witness[p, 0]
        n1 = witness[p, 4] - witness[p, 1]
        n2 = witness[p, 5] - witness[p, 2]
        length = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if length < MJ_MINVAL:
            n0, n1, n2 = 1.0, 0.0, 0.0
        else:
            n0, n1, n2 = n0 / length, n1 / length, n2 / length
        d = dist[p]
        flip = -1.0 if d >= 0 else 1.0  # a penetrating pair's row pushes it out
        for v in range(nv):
            G[j, v] = 0.0
        for side in range(2):
            if not moving[side]:
                continue  # the table: on the world body, its points do not move
            slot = slots[p, side]
            b = bodies[slot]
            w = 3 * side
            r0 = witness[p, w] - xpos[b, 0]
            r1 = witness[p, w + 1] - xpos[b, 1]
            r2 = witness[p, w + 2] - xpos[b, 2]
            scale = (1.0 if side == 1 else -1.0) * flip
            c0, c1, c2 = n0 * scale, n1 * scale, n2 * scale
            c3 = (r1 * n2 - r2 * n1) * scale
            c4 = (r2 * n0 - r0 * n2) * scale
            c5 = (r0 * n1 - r1 * n0) * scale
            jac = body_jac[slot]
            for v in range(nv):
                G[j, v] += (
                    c0 * jac[0, v] + c1 * jac[1, v] + c2 * jac[2, v] + c3 * jac[3, v] + c4 * jac[4, v] + c5 * jac[5, v]
                )
        h[j] = gain * (d - minimum_distance)


@_kernel
def table_rows(
    calls: np.ndarray,
    model: int,
    data: int,
    sync: bool,
    qpos: np.ndarray,
    arm_qadr: np.ndarray,
    q_arm: np.ndarray,
    broadphase: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray],
    pairs: np.ndarray,
    far: float,
    witness: np.ndarray,
    dist: np.ndarray,
    needs: np.ndarray,
    slots: np.ndarray,
    moving: np.ndarray,
    xpos: np.ndarray,
    bodies: np.ndarray,
    body_jac: np.ndarray,
    gain: float,
    minimum_distance: float,
    active: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    dq: np.ndarray,
    arm_v: np.ndarray,
) -> tuple[int, bool]:
    """The table clearance rows of one configuration, in one call: what `TableClearance` computes pair by pair
    through the bindings, with the same MuJoCo functions in the same order (the same rows, to the bit).

    With `sync`, first the forward kinematics at q_arm (qpos[arm_qadr] = q_arm, mj_kinematics, mj_comPos on the
    IK model's data). Then `lowest_below` (broadphase: its arguments, survivors last), mj_geomDistance for each
    survivor (pairs[p]: its geoms) into witness[p] and dist[p], kept where in range (closer than far) into
    active; mj_jacBody for each body slot that a kept pair needs (needs[p, slot]); `clearance_rows` into G and h.
    Returns the number of rows m (G[:m], h[:m]) and whether the step dq of the arm dofs arm_v satisfies them
    (G[:, arm_v] dq <= h; true for an empty dq)."""
    if sync:
        for i in range(arm_qadr.shape[0]):
            qpos[arm_qadr[i]] = q_arm[i]
        mjnative.model_data(calls[mjnative.KINEMATICS], model, data)
        mjnative.model_data(calls[mjnative.COM_POS], model, data)
    geom_xpos, geom_xmat, others, up, aabb_center, aabb_half, reach, survivors = broadphase
    count = lowest_below(geom_xpos, geom_xmat, others, up, aabb_center, aabb_half, reach, survivors)
    m = 0
    distance = calls[mjnative.GEOM_DISTANCE]
    for s in range(count):
        p = survivors[s]
        d = mjnative.geom_distance(distance, model, data, pairs[p, 0], pairs[p, 1], far, witness[p].ctypes.data)
        if abs(d - far) >= 1e-12:
            dist[p] = d
            active[m] = p
            m += 1
    if m == 0:
        return 0, True
    jacobian = calls[mjnative.JAC_BODY]
    for k in range(bodies.shape[0]):
        needed = False
        for j in range(m):
            if needs[active[j], k]:
                needed = True
                break
        if needed:
            at = body_jac[k].ctypes.data
            mjnative.jac_body(jacobian, model, data, at, at + 3 * body_jac.shape[2] * 8, bodies[k])
    clearance_rows(active[:m], witness, dist, slots, moving, xpos, bodies, body_jac, gain, minimum_distance, G, h)
    for j in range(m if dq.shape[0] else 0):
        total = 0.0
        for i in range(arm_v.shape[0]):
            total += G[j, arm_v[i]] * dq[i]
        if not total <= h[j]:
            return m, False
    return m, True


# ---- the IK frame task's objective ----------------------------------------------------------------------------
# SE3 elements as (unit quaternion w, x, y, z; translation), tangents as [v; omega] (mink's convention); the
# formulas are those of mink's FrameTask and SE3 (Sola et al., "A micro Lie theory", eqs. 172-180).
SMALL = 1e-10  # below this squared angle (or quaternion vector norm) the series forms hold


@_kernel
def _mat_to_quat(m: np.ndarray, q: np.ndarray) -> None:
    """Unit quaternion of the row-major rotation matrix m (9 values), by the largest of its four candidates."""
    trace = m[0] + m[4] + m[8]
    if trace > 0.0:
        s = 0.5 / math.sqrt(trace + 1.0)
        q[0], q[1], q[2], q[3] = 0.25 / s, (m[7] - m[5]) * s, (m[2] - m[6]) * s, (m[3] - m[1]) * s
    elif m[0] > m[4] and m[0] > m[8]:
        s = 2.0 * math.sqrt(1.0 + m[0] - m[4] - m[8])
        q[0], q[1], q[2], q[3] = (m[7] - m[5]) / s, 0.25 * s, (m[1] + m[3]) / s, (m[2] + m[6]) / s
    elif m[4] > m[8]:
        s = 2.0 * math.sqrt(1.0 + m[4] - m[0] - m[8])
        q[0], q[1], q[2], q[3] = (m[2] - m[6]) / s, (m[1] + m[3]) / s, 0.25 * s, (m[5] + m[7]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[8] - m[0] - m[4])
        q[0], q[1], q[2], q[3] = (m[3] - m[1]) / s, (m[2] + m[6]) / s, (m[5] + m[7]) / s, 0.25 * s
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        q[i] /= norm


@_kernel
def _relative_log(
    qa: np.ndarray, ra: np.ndarray, pa: np.ndarray, qb: np.ndarray, pb: np.ndarray, out: np.ndarray
) -> None:
    """log(T_a^-1 T_b) for T_a = (qa, pa) with rotation matrix ra (row-major), T_b = (qb, pb): [v; omega], into
    out (6)."""
    # The rotation a^-1 b: conj(qa) * qb, on the hemisphere w >= 0.
    w = qa[0] * qb[0] + qa[1] * qb[1] + qa[2] * qb[2] + qa[3] * qb[3]
    x = qa[0] * qb[1] - qa[1] * qb[0] - qa[2] * qb[3] + qa[3] * qb[2]
    y = qa[0] * qb[2] + qa[1] * qb[3] - qa[2] * qb[0] - qa[3] * qb[1]
    z = qa[0] * qb[3] - qa[1] * qb[2] + qa[2] * qb[1] - qa[3] * qb[0]
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    out[3], out[4], out[5] = 0.0, 0.0, 0.0
    vec = math.sqrt(x * x + y * y + z * z)
    if vec >= SMALL:
        angle = 2.0 * math.atan2(vec, w) / vec
        out[3], out[4], out[5] = angle * x, angle * y, angle * z
    # Its translation R_a^T (pb - pa), then v = V^-1 t with V^-1 = I - [w]/2 + k [w]^2.
    d0, d1, d2 = pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]
    t0 = ra[0] * d0 + ra[3] * d1 + ra[6] * d2
    t1 = ra[1] * d0 + ra[4] * d1 + ra[7] * d2
    t2 = ra[2] * d0 + ra[5] * d1 + ra[8] * d2
    o0, o1, o2 = out[3], out[4], out[5]
    theta2 = o0 * o0 + o1 * o1 + o2 * o2
    if theta2 < SMALL:
        k = 1.0 / 12.0
    else:
        theta = math.sqrt(theta2)
        k = (1.0 - 0.5 * theta * math.cos(0.5 * theta) / math.sin(0.5 * theta)) / theta2
    # [w] t = w x t; [w]^2 t = w x (w x t)
    c0, c1, c2 = o1 * t2 - o2 * t1, o2 * t0 - o0 * t2, o0 * t1 - o1 * t0
    cc0, cc1, cc2 = o1 * c2 - o2 * c1, o2 * c0 - o0 * c2, o0 * c1 - o1 * c0
    out[0], out[1], out[2] = t0 - 0.5 * c0 + k * cc0, t1 - 0.5 * c1 + k * cc1, t2 - 0.5 * c2 + k * cc2


@_kernel
def _mm3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b for 3x3 matrices (numba's @ would need SciPy's BLAS)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@_kernel
def _skew(v0: float, v1: float, v2: float, s: np.ndarray) -> None:
    s[0, 0], s[0, 1], s[0, 2] = 0.0, -v2, v1
    s[1, 0], s[1, 1], s[1, 2] = v2, 0.0, -v0
    s[2, 0], s[2, 1], s[2, 2] = -v1, v0, 0.0


LJACINV_WORK = 12  # the 3x3 scratch matrices `_ljacinv` takes


@_kernel
def _ljacinv(xi: np.ndarray, out: np.ndarray, work: np.ndarray) -> None:
    """SE3 left Jacobian inverse at the tangent xi = [rho; phi] into out (6, 6): [[J, -J Q J], [0, J]] with J
    the SO3 left Jacobian inverse at phi and Q the coupling term (Sola et al. eq. 180); the identity at phi = 0.
    work: (LJACINV_WORK, 3, 3) scratch (no allocation: this runs for every IK step of every session)."""
    for i in range(6):
        for j in range(6):
            out[i, j] = 1.0 if i == j else 0.0
    phi0, phi1, phi2 = xi[3], xi[4], xi[5]
    theta2 = phi0 * phi0 + phi1 * phi1 + phi2 * phi2
    if theta2 < SMALL:
        return
    P, J, R, PP, RP, PR, PRP, RPP, PRPP, PPRP, QJ, JQJ = (
        work[0], work[1], work[2], work[3], work[4], work[5], work[6], work[7], work[8], work[9], work[10], work[11]
    )  # fmt: skip
    theta = math.sqrt(theta2)
    _skew(phi0, phi1, phi2, P)
    beta = (1.0 - theta * math.sin(theta) / (2.0 * (1.0 - math.cos(theta)))) / theta2
    _mm3(P, P, PP)
    for i in range(3):
        for j in range(3):
            J[i, j] = (1.0 if i == j else 0.0) - 0.5 * P[i, j] + beta * PP[i, j]  # [phi]^2 = phi phi^T - |phi|^2 I
    _skew(xi[0], xi[1], xi[2], R)
    t4 = theta2 * theta2
    s, c = math.sin(theta), math.cos(theta)
    b = (theta - s) / (theta2 * theta)
    cq = (1.0 - 0.5 * theta2 - c) / t4
    d = (2.0 * theta - 3.0 * s + theta * c) / (2.0 * t4 * theta)
    _mm3(R, P, RP)
    _mm3(P, R, PR)
    _mm3(PR, P, PRP)
    _mm3(RP, P, RPP)
    _mm3(PRP, P, PRPP)
    _mm3(P, PRP, PPRP)
    Q = R  # R is read for the last time here, element by element: Q takes its place
    for i in range(3):
        for j in range(3):
            Q[i, j] = (
                0.5 * R[i, j]
                + b * (PR[i, j] + RP[i, j] + PRP[i, j])
                - cq * (RPP[i, j] - RPP[j, i] - 3.0 * PRP[i, j])
                + d * (PRPP[i, j] + PPRP[i, j])
            )
    _mm3(Q, J, QJ)
    _mm3(J, QJ, JQJ)
    for i in range(3):
        for j in range(3):
            out[i, j] = J[i, j]
            out[3 + i, 3 + j] = J[i, j]
            out[i, 3 + j] = -JQJ[i, j]


@_kernel
def frame_objectives(
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    site_jac: np.ndarray,
    posture_err: np.ndarray,
    err_coef: np.ndarray,
    jac_coef: np.ndarray,
    lm_damping: float,
    posture_coef: np.ndarray,
    diag_const: np.ndarray,
    H: np.ndarray,
    c: np.ndarray,
) -> None:
    """The QP objectives (H, c) of mink's FrameTask and PostureTask for a stack of problems, into H (n, nv, nv)
    and c (n, nv). Problem k: the site's pose (site_xpos[k], row-major site_xmat[k]), its world Jacobian
    site_jac[k] ([J_p; J_r], MuJoCo's mj_jacSite), the target (target_pos[k], row-major target_rot[k]), and the
    posture error q - q*. The frame error is e = log(T_bt) (site b, target t), its Jacobian -Jlog(T_tb) J_b
    with J_b the site's body-frame Jacobian; weighted by err_coef (cost * -gain) and jac_coef (-cost), with
    w_e and W: H = W^T W + (diag_const + lm_damping |w_e|^2) I and c = posture_coef (q - q*) - W^T w_e."""
    n, nv = site_jac.shape[0], site_jac.shape[2]
    qf, qt = np.zeros(4), np.zeros(4)
    err, back, xi, w_err = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6)
    jlog, work = np.zeros((6, 6)), np.zeros((LJACINV_WORK, 3, 3))
    body, W = np.zeros((6, nv)), np.zeros((6, nv))
    for k in range(n):
        xmat, rot = site_xmat[k], target_rot[k]
        _mat_to_quat(xmat, qf)
        _mat_to_quat(rot, qt)
        _relative_log(qf, xmat, site_xpos[k], qt, target_pos[k], err)  # log(T_bt)
        _relative_log(qt, rot, target_pos[k], qf, site_xpos[k], back)  # log(T_tb)
        for i in range(6):
            xi[i] = -back[i]
        _ljacinv(xi, jlog, work)  # Jlog(T_tb) = J_l^-1(-log T_tb)
        body[:, :] = 0.0  # the body-frame Jacobian R^T [J_p; J_r]
        for r in range(3):
            for i in range(3):
                m = xmat[3 * r + i]
                for v in range(nv):
                    body[i, v] += m * site_jac[k, r, v]
                    body[3 + i, v] += m * site_jac[k, 3 + r, v]
        W[:, :] = 0.0
        for i in range(6):
            for j in range(6):
                a = jac_coef[i] * jlog[i, j]
                for v in range(nv):
                    W[i, v] += a * body[j, v]
        for i in range(6):
            w_err[i] = err_coef[i] * err[i]
        mu = 0.0
        for i in range(6):
            mu += w_err[i] * w_err[i]
        mu *= lm_damping
        for u in range(nv):
            for v in range(u, nv):
                s = 0.0
                for i in range(6):
                    s += W[i, u] * W[i, v]
                H[k, u, v] = s
                H[k, v, u] = s
            H[k, u, u] += diag_const[u] + mu
            s = 0.0
            for i in range(6):
                s += w_err[i] * W[i, u]
            c[k, u] = posture_coef[u] * posture_err[k, u] - s


@_kernel
def clip(x: np.ndarray, low: np.ndarray, high: np.ndarray, out: np.ndarray) -> None:
    """x's values clipped to [low, high] into out, element by element; a NaN stays NaN (as with numpy's minimum
    and maximum), so that it reaches the physics' checks."""
    for i in range(x.shape[0]):
        v = x[i]
        if v < low[i]:
            v = low[i]
        elif v > high[i]:
            v = high[i]
        out[i] = v


@_kernel
def actuate(q: np.ndarray, q_cmd: np.ndarray, gripper_open: float, ctrl: np.ndarray, where: np.ndarray,
            limits: np.ndarray) -> None:  # fmt: skip
    """A tick's command into the actuators' controls. where: the arm's n actuators (one per joint of q), then
    the gripper's k; limits: the arm joints' lower (n) and upper (n) limits, the gripper's closed and open
    setpoints, its actuators' lower (k) and upper (k) control limits (`mapping.Actuators.packed`: two arrays
    instead of nine, each argument of a compiled call costing its own). The arm joints q clipped to their
    limits (as `clip`) into q_cmd and ctrl; the gripper's opening (0 closed, 1 open) as the position between
    the closed and the open setpoint, clipped to each gripper actuator's range."""
    n = q.shape[0]
    k = where.shape[0] - n
    clip(q, limits[:n], limits[n : 2 * n], q_cmd)
    for i in range(n):
        ctrl[where[i]] = q_cmd[i]
    closed, opened = limits[2 * n], limits[2 * n + 1]
    value = closed + gripper_open * (opened - closed)
    for j in range(k):
        v = value
        if v < limits[2 * n + 2 + j]:
            v = limits[2 * n + 2 + j]
        elif v > limits[2 * n + 2 + k + j]:
            v = limits[2 * n + 2 + k + j]
        ctrl[where[n + j]] = v


# ---- the kinematics of the chain to the end-effector site, and whole IK steps ------------------------------
# A chain is the path of bodies from the world to the site's body, with their joints (hinges and slides only),
# as arrays of the IK model (`ik.kinematic_chain`): body_pos (nb, 3), body_quat (nb, 4), jnt_start (nb + 1)
# (body i has the joints jnt_start[i] to jnt_start[i + 1]), jnt_type, jnt_axis (nj, 3), jnt_pos (nj, 3),
# jnt_qadr, jnt_dadr, site_pos (3), site_quat (4).
HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)


@_kernel
def _quat_mul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    out[0], out[1], out[2], out[3] = w, x, y, z


@_kernel
def _quat_mat(q: np.ndarray, m: np.ndarray) -> None:
    """The row-major rotation matrix (9 values) of a unit quaternion."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    m[0], m[1], m[2] = w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)
    m[3], m[4], m[5] = 2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x)
    m[6], m[7], m[8] = 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z


@_kernel
def _rotate(m: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """out = m v for a row-major rotation matrix m."""
    for i in range(3):
        out[i] = m[3 * i] * v[0] + m[3 * i + 1] * v[1] + m[3 * i + 2] * v[2]


CHAIN_WORK = 27  # the scratch values `chain_frames` takes


@_kernel
def chain_frames(
    q: np.ndarray,
    qpos0: np.ndarray,
    body_pos: np.ndarray,
    body_quat: np.ndarray,
    jnt_start: np.ndarray,
    jnt_type: np.ndarray,
    jnt_axis: np.ndarray,
    jnt_pos: np.ndarray,
    jnt_qadr: np.ndarray,
    jnt_dadr: np.ndarray,
    site_pos: np.ndarray,
    site_quat: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    jac: np.ndarray,
    work: np.ndarray,
    frames: np.ndarray,
) -> None:
    """Forward kinematics of the chain at the configuration q (qpos): the site's position, row-major rotation
    matrix and world Jacobian [J_p; J_r] (6, nv) into site_xpos, site_xmat and jac. MuJoCo's mj_kinematics
    along the chain (a hinge turns its body about its anchor by q - qpos0, a slide shifts it) and mj_jacSite:
    a hinge's column is [a x (p - anchor); a], a slide's [a; 0], zero for dofs off the chain. work (CHAIN_WORK)
    and frames (2, nj, 3) are scratch (no allocation: this runs for every IK step of every session)."""
    xpos, xquat, xmat = work[0:3], work[3:7], work[7:16]
    local, turned, qloc = work[16:19], work[19:23], work[23:27]
    axes, anchors = frames[0], frames[1]
    xpos[:] = 0.0
    xquat[:] = 0.0
    xquat[0] = 1.0
    for i in range(body_pos.shape[0]):
        _quat_mat(xquat, xmat)
        _rotate(xmat, body_pos[i], local)
        for a in range(3):
            xpos[a] += local[a]
        _quat_mul(xquat, body_quat[i], turned)
        xquat[:] = turned
        for j in range(jnt_start[i], jnt_start[i + 1]):
            _quat_mat(xquat, xmat)
            _rotate(xmat, jnt_axis[j], axes[j])
            _rotate(xmat, jnt_pos[j], local)
            for a in range(3):
                anchors[j, a] = xpos[a] + local[a]
            angle = q[jnt_qadr[j]] - qpos0[jnt_qadr[j]]
            if jnt_type[j] == HINGE:
                s = math.sin(0.5 * angle)
                qloc[0] = math.cos(0.5 * angle)
                for a in range(3):
                    qloc[a + 1] = s * jnt_axis[j, a]
                _quat_mul(xquat, qloc, turned)
                xquat[:] = turned
                _quat_mat(xquat, xmat)
                _rotate(xmat, jnt_pos[j], local)
                for a in range(3):
                    xpos[a] = anchors[j, a] - local[a]  # the rotation is about the anchor
            else:
                for a in range(3):
                    xpos[a] += axes[j, a] * angle
        norm = math.sqrt(xquat[0] ** 2 + xquat[1] ** 2 + xquat[2] ** 2 + xquat[3] ** 2)
        for a in range(4):
            xquat[a] /= norm
    _quat_mat(xquat, xmat)
    _rotate(xmat, site_pos, local)
    for a in range(3):
        site_xpos[a] = xpos[a] + local[a]
    _quat_mul(xquat, site_quat, turned)
    _quat_mat(turned, site_xmat)
    jac[:, :] = 0.0
    for j in range(jnt_type.shape[0]):
        d = jnt_dadr[j]
        u0, u1, u2 = axes[j, 0], axes[j, 1], axes[j, 2]
        if jnt_type[j] == HINGE:
            r0, r1, r2 = site_xpos[0] - anchors[j, 0], site_xpos[1] - anchors[j, 1], site_xpos[2] - anchors[j, 2]
            jac[0, d], jac[1, d], jac[2, d] = u1 * r2 - u2 * r1, u2 * r0 - u0 * r2, u0 * r1 - u1 * r0
            jac[3, d], jac[4, d], jac[5, d] = u0, u1, u2
        else:
            jac[0, d], jac[1, d], jac[2, d] = u0, u1, u2


@_kernel
def _solve_spd(A: np.ndarray, b: np.ndarray, x: np.ndarray) -> None:
    """x = A^-1 b for a symmetric positive definite A (Cholesky; A is overwritten)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        A[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]
    for i in range(n):  # L y = b
        s = b[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]


NEAR, BOUND = 1, 2  # the flags of `ik_steps`


@_kernel
def ik_steps(
    q_arms: np.ndarray,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    chain: tuple[np.ndarray, ...],
    arm_qadr: np.ndarray,
    arm_dof: np.ndarray,
    q_home: np.ndarray,
    objective: tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray],
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray, float],
    near_z: float,
    H: np.ndarray,
    c: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    q_out: np.ndarray,
    steps: np.ndarray,
    flags: np.ndarray,
) -> int:
    """One IK step for each problem of a stack on one chain (hinges and slides: q and v line up): the frame
    and posture objective (H, c), the bounds of the arm's step (lower, upper), and where they hold the free
    step q_out = q_arm + dq with H_aa dq = -c_a (the QP's optimum then), and its largest joint move
    max |dq| (steps). flags[k] has NEAR where the site is below near_z (the clearance rows may join the QP)
    and BOUND where the free step leaves the bounds: the caller solves those QPs. Returns how many problems
    are flagged (the caller's numpy calls to find them cost more than the stack's arithmetic when none is).
    `chain` is (qpos0, body_pos, body_quat, jnt_start, jnt_type, jnt_axis, jnt_pos, jnt_qadr, jnt_dadr,
    site_pos, site_quat); `objective` is (err_coef, jac_coef, lm_damping, posture_coef, diag_const) of
    `frame_objectives`; `bounds` is (arm_qmin, arm_qmax, arm_step, limit_gain)."""
    qpos0, body_pos, body_quat, jnt_start, jnt_type, jnt_axis, jnt_pos, jnt_qadr, jnt_dadr, site_pos, site_quat = chain
    err_coef, jac_coef, lm_damping, posture_coef, diag_const = objective
    arm_qmin, arm_qmax, arm_step, limit_gain = bounds
    n, na, nv = q_arms.shape[0], q_arms.shape[1], H.shape[1]
    site_xpos, site_xmat, jac = np.zeros((n, 3)), np.zeros((n, 9)), np.zeros((n, 6, nv))
    posture_err = np.zeros((n, nv))
    q = np.zeros(qpos0.shape[0])
    work, frames = np.zeros(CHAIN_WORK), np.zeros((2, jnt_type.shape[0], 3))
    for k in range(n):
        q[:] = qpos0
        for a in range(na):
            q[arm_qadr[a]] = q_arms[k, a]
        chain_frames(
            q, qpos0, body_pos, body_quat, jnt_start, jnt_type, jnt_axis, jnt_pos, jnt_qadr, jnt_dadr, site_pos,
            site_quat, site_xpos[k], site_xmat[k], jac[k], work, frames,
        )  # fmt: skip
        for v in range(nv):
            posture_err[k, v] = q[v] - q_home[v]
    frame_objectives(
        site_xpos, site_xmat, target_pos, target_rot, jac, posture_err, err_coef, jac_coef, lm_damping,
        posture_coef, diag_const, H, c,
    )  # fmt: skip
    A, b, dq = np.zeros((na, na)), np.zeros(na), np.zeros(na)
    flagged = 0
    for k in range(n):
        flag = 0
        for a in range(na):
            lower[k, a] = max(limit_gain * (arm_qmin[a] - q_arms[k, a]), -arm_step[a])
            upper[k, a] = min(limit_gain * (arm_qmax[a] - q_arms[k, a]), arm_step[a])
            b[a] = -c[k, arm_dof[a]]
            for e in range(na):
                A[a, e] = H[k, arm_dof[a], arm_dof[e]]
        _solve_spd(A, b, dq)
        step = 0.0
        for a in range(na):
            if not (lower[k, a] <= dq[a] <= upper[k, a]):
                flag |= BOUND
            q_out[k, a] = q_arms[k, a] + dq[a]
            move = abs(q_out[k, a] - q_arms[k, a])
            if move > step or move != move:  # a NaN stays, as numpy's max keeps it
                step = move
        steps[k] = step
        if site_xpos[k, 2] < near_z:
            flag |= NEAR
        flags[k] = flag
        flagged += flag != 0
    return flagged


# ---- the mappings' per-frame arithmetic: One Euro filters and the target that follows a tracked pose --------
# A One Euro filter's state of an n-vector is 2 + 2n values: [started, t, x (n), dx (n)].
QUAT_STATE = 2 + 2 * 4 + 5  # a quaternion filter's: its One Euro state, then [has_last, last (4)]


@_kernel
def _alpha(dt: float, cutoff_hz: float) -> float:
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff_hz * dt))


@_kernel
def one_euro(
    state: np.ndarray, x: np.ndarray, t: float, min_cutoff_hz: float, beta: float, d_cutoff_hz: float, out: np.ndarray
) -> None:
    """The One Euro filter (Casiez et al., CHI 2012) of sample x at time t into out; the filter's state (see
    above) is updated. The cut-off rises by beta Hz per unit of speed of the filtered derivative."""
    n = x.shape[0]
    if state[0] == 0.0:
        state[0], state[1] = 1.0, t
        for i in range(n):
            state[2 + i], state[2 + n + i], out[i] = x[i], 0.0, x[i]
        return
    dt = min(max(t - state[1], 1e-3), 0.1)  # out-of-order or stalled clocks must not break the filter
    state[1] = t
    a_d = _alpha(dt, d_cutoff_hz)
    b_d = 1.0 - a_d
    speed_sq = 0.0
    for i in range(n):
        d = a_d * (x[i] - state[2 + i]) / dt + b_d * state[2 + n + i]
        state[2 + n + i] = d
        speed_sq += d * d
    a = _alpha(dt, min_cutoff_hz + beta * math.sqrt(speed_sq))
    b = 1.0 - a
    for i in range(n):
        v = a * x[i] + b * state[2 + i]
        state[2 + i] = v
        out[i] = v


@_kernel
def quaternion_filter(
    state: np.ndarray, q: np.ndarray, t: float, min_cutoff_hz: float, beta: float, out: np.ndarray
) -> None:
    """One Euro on unit quaternions (w, x, y, z), componentwise on the hemisphere of the last output (q and -q
    are one rotation), renormalised; the derivative's cut-off is 1 Hz. state has QUAT_STATE values."""
    last = state[10:]
    sign = 1.0
    if last[0] != 0.0 and q[0] * last[1] + q[1] * last[2] + q[2] * last[3] + q[3] * last[4] < 0.0:
        sign = -1.0
    flipped = np.empty(4)
    for i in range(4):
        flipped[i] = sign * q[i]
    one_euro(state[:10], flipped, t, min_cutoff_hz, beta, 1.0, out)
    norm = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2] + out[3] * out[3])
    last[0] = 1.0
    for i in range(4):
        out[i] /= norm
        last[1 + i] = out[i]


POSE_STATE = 2 + 2 * 3 + QUAT_STATE + 7  # a tracked pose's filters, then its filtered pose (position, quaternion)
# `follow_pose`'s one array: the raw pose (7), the filters' state (POSE_STATE), the anchor (15), the workspace (8).
FOLLOW_RAW, FOLLOW_STATE = 0, 7
FOLLOW_ANCHOR = FOLLOW_STATE + POSE_STATE
FOLLOW_WORKSPACE = FOLLOW_ANCHOR + 15
FOLLOW_SIZE = FOLLOW_WORKSPACE + 8
POSITION_FILTER = (2.0, 10.0, 1.0)  # min cut-off (Hz), beta (Hz per m/s), derivative cut-off (Hz)
ORIENTATION_FILTER = (2.0, 2.0)  # min cut-off (Hz), beta (Hz per unit of quaternion rate)
FILTER, SMOOTH, ANCHOR = 1, 2, 4  # the mode bits of `follow_pose`


@_kernel
def follow_pose(
    follow: np.ndarray,
    t: float,
    mode: int,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    pos_out: np.ndarray,
    rot_out: np.ndarray,
) -> None:
    """A tracked pose (raw: position, quaternion w x y z) moves the end-effector target with it, as one rigid
    offset taken at an anchor: the target becomes e0 + scale (p - p0) with rotation R R0^T E0, then clamped to
    the workspace box and to a step of at most max_step from the current target (target_pos, target_rot) into
    pos_out and rot_out (3x3). mode bits: FILTER filters this frame (each input frame once: a tick without a
    new frame reuses the filtered pose kept in state), SMOOTH uses the filtered pose (else the raw one),
    ANCHOR takes the anchor here (p0, e0 and R0^T E0 into anchor's 15 values). workspace is (low (3), high
    (3), max_step, scale). follow holds raw, state, anchor and workspace, at the FOLLOW_* offsets (one array
    instead of four: each argument of a compiled call costs its own)."""
    raw = follow[FOLLOW_RAW : FOLLOW_RAW + 7]
    state = follow[FOLLOW_STATE : FOLLOW_STATE + POSE_STATE]
    anchor = follow[FOLLOW_ANCHOR : FOLLOW_ANCHOR + 15]
    workspace = follow[FOLLOW_WORKSPACE : FOLLOW_WORKSPACE + 8]
    filtered = state[POSE_STATE - 7 :]
    if mode & FILTER:
        pos_filter, quat_filter = POSITION_FILTER, ORIENTATION_FILTER
        one_euro(state[:8], raw[:3], t, pos_filter[0], pos_filter[1], pos_filter[2], filtered[:3])
        quaternion_filter(state[8 : 8 + QUAT_STATE], raw[3:], t, quat_filter[0], quat_filter[1], filtered[3:])
    pose = filtered if mode & SMOOTH else raw
    rot = np.empty(9)
    _quat_mat(pose[3:], rot)
    if mode & ANCHOR:
        for i in range(3):
            anchor[i] = pose[i]
            anchor[3 + i] = target_pos[i]
            for j in range(3):  # (R0^T E0)[i, j]
                turn = rot[i] * target_rot[0, j] + rot[3 + i] * target_rot[1, j]
                anchor[6 + 3 * i + j] = turn + rot[6 + i] * target_rot[2, j]
    scale, max_step = workspace[7], workspace[6]
    dist_sq = 0.0
    for i in range(3):
        p = anchor[3 + i] + scale * (pose[i] - anchor[i])
        p = min(max(p, workspace[i]), workspace[3 + i])
        pos_out[i] = p
        dist_sq += (p - target_pos[i]) ** 2
    dist = math.sqrt(dist_sq)
    if dist > max_step:  # no jumps however fast the hand moves
        for i in range(3):
            pos_out[i] = target_pos[i] + (pos_out[i] - target_pos[i]) * (max_step / dist)
    for i in range(3):
        for j in range(3):
            turned = rot[3 * i] * anchor[6 + j] + rot[3 * i + 1] * anchor[9 + j]
            rot_out[i, j] = turned + rot[3 * i + 2] * anchor[12 + j]
