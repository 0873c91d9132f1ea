"""Pose smoothing removes jitter at rest and adds little lag in a fast reach."""

from __future__ import annotations

import numpy as np
import pytest

from vrx.v1 import input_pb2
from vrx_sim.control.filters import OneEuroFilter, QuaternionFilter
from vrx_sim.control.geometry import set_pose
from vrx_sim.control.mapping import ControlConfig, ControlMapping
from vrx_sim.world import shared_world

HZ = 72.0


def test_jitter_at_rest_is_removed() -> None:
    rng = np.random.default_rng(0)
    f = OneEuroFilter()
    raw = 0.002 * rng.normal(size=(720, 3))  # 2 mm tracker noise around a still hand
    out = np.array([f(x, i / HZ) for i, x in enumerate(raw)])
    assert np.std(out[72:]) < np.std(raw) / 3


def test_a_fast_reach_arrives_with_little_lag() -> None:
    f = OneEuroFilter()
    t = np.arange(0, 1.5, 1 / HZ)
    s = np.clip(t / 0.5, 0, 1)
    path = np.stack([0.3 * (10 * s**3 - 15 * s**4 + 6 * s**5), np.zeros_like(t), np.zeros_like(t)], axis=1)
    out = np.array([f(x, ti) for x, ti in zip(path, t, strict=True)])
    mid = int(0.25 * HZ)  # mid-reach, at peak speed (~1 m/s)
    assert abs(out[mid, 0] - path[mid, 0]) < 0.02
    assert abs(out[-1, 0] - 0.3) < 0.002  # settled on the goal


def test_invalid_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="min_cutoff_hz"):
        OneEuroFilter(min_cutoff_hz=0.0)


def test_quaternion_filter_treats_q_and_minus_q_as_one_rotation() -> None:
    f = QuaternionFilter()
    q = np.array([np.cos(0.2), np.sin(0.2), 0.0, 0.0])
    outs = [f(q if i % 2 else -q, i / HZ) for i in range(50)]  # a tracker flipping hemispheres every frame
    for out in outs:
        assert abs(np.linalg.norm(out) - 1.0) < 1e-12
        assert abs(abs(float(out @ q)) - 1.0) < 1e-9


def test_the_mapping_smooths_a_shaking_controller_and_still_follows_it() -> None:
    w = shared_world("panda", "place")
    ix = w.index
    rng = np.random.default_rng(1)

    def targets(smoothing: bool, offset: np.ndarray) -> np.ndarray:
        config = ControlConfig.for_mode("controller", smoothing=smoothing)
        m = ControlMapping(w.robot, config, ix.ctrl_low[ix.arm_ctrl], ix.ctrl_high[ix.arm_ctrl])
        out = []
        for i in range(216):  # 3 s of 72 Hz frames, a hand held still with 2 mm of jitter
            msg = input_pb2.OperatorInput(seq=i + 1, stamp_ns=int(i / HZ * 1e9))
            msg.right.tracked, msg.right.grip = True, 1.0
            hand = np.array([0.3, -0.2, 1.0]) + (offset if i >= 108 else 0.0) + 0.002 * rng.normal(size=3)
            set_pose(msg.right.pose, hand, np.array([0.0, 1.0, 0.0, 0.0]))
            m.apply(msg)
            out.append(m.target_pos.copy())
        return np.array(out)

    raw, smooth = targets(False, np.zeros(3)), targets(True, np.zeros(3))
    assert np.std(np.diff(smooth[20:], axis=0)) < np.std(np.diff(raw[20:], axis=0)) / 3
    moved = targets(True, np.array([0.05, 0.0, 0.0]))
    assert abs((moved[-1] - moved[100])[0] - 0.05) < 0.005  # a 5 cm move of the hand still arrives


def test_the_filter_equals_the_one_euro_formula_on_arrays() -> None:
    """The float implementation computes Casiez et al.'s recursion, written here once more with numpy."""
    rng = np.random.default_rng(3)
    f = OneEuroFilter(min_cutoff_hz=1.5, beta=4.0, d_cutoff_hz=1.2)

    def alpha(dt: float, fc: float) -> float:
        tau = 1.0 / (2 * np.pi * fc)
        return 1.0 / (1.0 + tau / dt)

    x_hat = dx_hat = None
    t_prev = 0.0
    for i in range(300):
        x = rng.normal(size=3)
        t = i / HZ + (0.01 if i % 7 == 0 else 0.0)
        got = f(x, t)
        if x_hat is None:
            x_hat, dx_hat = x.copy(), np.zeros(3)
        else:
            dt = min(max(t - t_prev, 1e-3), 0.1)
            a_d = alpha(dt, 1.2)
            dx_hat = a_d * (x - x_hat) / dt + (1 - a_d) * dx_hat
            a = alpha(dt, 1.5 + 4.0 * np.linalg.norm(dx_hat))
            x_hat = a * x + (1 - a) * x_hat
        t_prev = t
        assert np.allclose(got, x_hat, rtol=0, atol=1e-12)
