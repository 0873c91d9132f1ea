"""Compiled loops (numba) for the per-tick arithmetic of IK on a few small arrays.

On arrays of 3 to 30 values each numpy call costs 1-5 us, far more than its arithmetic, and a session's IK
step near the table was some twenty of them for the clearance rows alone. These kernels do the same arithmetic
in one compiled call each. They take plain arrays (views of MjData fields and the limit's own buffers) and
call no MuJoCo function, so numba caches them on disk: a process loads them in milliseconds once compiled.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import mujoco
import numpy as np
from numba import njit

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
