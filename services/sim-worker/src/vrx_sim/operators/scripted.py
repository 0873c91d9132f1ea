"""A scripted operator: turns a task script into the input stream a person at a headset would produce.

The person moves their hand in minimum-jerk reaches timed by Fitts' law, looks, and corrects; they see targets
with a perception error that shrinks with each correction; their hand shakes; with controllers they hold the
grip to drive the arm and re-grip (clutch) when the reach gets uncomfortable; with body tracking the pose
arrives late, noisy and drifting, and the finger pinch is a noisy signal. Seeded, so any failure reproduces.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from vrx.v1 import input_pb2
from vrx_sim.control.geometry import set_pose
from vrx_sim.operators.human import MODELS, HumanModel, TrackingChannel, min_jerk, movement_time
from vrx_sim.operators.scripts import SCRIPTS, Action, Grip, Move, SceneView, Wait

# The hand's rest point in the headset's world frame, and its orientation (pointing the gripper down).
HAND_REST = np.array([0.25, -0.20, 0.95])
HAND_QUAT = np.array([0.0, 1.0, 0.0, 0.0])


def _clip(value: float, low: float, high: float) -> float:
    """float(np.clip(value, low, high)) for one number, at a twentieth of its cost (every headset frame)."""
    return float(min(max(value, low), high))


MAX_CORRECTIONS = 4


@dataclass
class _Reach:
    start_hand: np.ndarray
    delta: np.ndarray
    t0: float
    duration: float

    def at(self, t: float) -> np.ndarray:
        return self.start_hand + self.delta * min_jerk((t - self.t0) / self.duration)

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.duration


class ScriptedOperator:
    def __init__(
        self,
        task: str,
        modality: str,
        view: SceneView,
        seed: int,
        model: HumanModel | None = None,
        first_seq: int = 1,
    ) -> None:
        if modality not in MODELS:
            raise ValueError(f"unknown modality {modality!r}; choose one of {', '.join(MODELS)}")
        self.modality = modality
        self.model = model or MODELS[modality]
        self.view = view
        self.rng = np.random.default_rng(seed)
        lapses = np.random.default_rng(seed)  # a stream of its own: slips do not shift the motor noise
        view.lapse = lambda: bool(lapses.uniform() < self.model.lapse_prob)
        self.tracking = TrackingChannel(self.model, self.rng)
        self.pace = float(self.rng.lognormal(0.0, 0.15))  # some people are quicker than others, some days
        self.script: Iterator[Action] = SCRIPTS[task](view)
        self.hand = HAND_REST.copy()
        self.closure = 0.0
        self.grip_value = 0.0  # trigger or pinch strength, ramps like a finger does
        self.clutched = False
        self.seq = first_seq - 1  # sequence numbers run on across the episodes of a session
        self._next_frame = 0.0
        self._action: Action | None = None
        self._busy_until = 0.0
        self._reach: _Reach | None = None
        self._goal_error = np.zeros(3)
        self._corrections = 0
        self._look = self.model.reaction_s
        self._clutch_plan: list[tuple[str, float, np.ndarray | None]] = []
        self.finished = False
        self._started = False
        self._slip_until = -1.0

    # ---- the person's decisions --------------------------------------------------------------------------
    def _reaction(self) -> float:
        return self.model.reaction_s * self.pace * float(self.rng.lognormal(0.0, 0.25))

    def _perceive(self, scale: float) -> np.ndarray:
        sigma = 1e-3 * self.model.perception_mm * scale
        return self.rng.normal(0.0, sigma, size=3) * np.array([1.6, 1.0, 1.0])  # depth (x) is judged worst

    def _begin_reach(self, t: float, goal: np.ndarray, tolerance: float, careful: bool) -> None:
        delta = goal - self.view.tcp()
        duration = movement_time(self.model, float(np.linalg.norm(delta)), tolerance, careful)
        duration *= self.pace * float(self.rng.lognormal(0.0, 0.2))
        end = self.hand + delta
        if self.modality == "controller" and np.linalg.norm(end - HAND_REST) > self.model.comfort_radius:
            if np.linalg.norm(self.hand - HAND_REST) > 0.08:
                self._plan_clutch(t, delta)
                return
            # Even from rest the reach is too long: go as far as is comfortable; the correction continues it.
            delta = delta * (0.9 * self.model.comfort_radius / float(np.linalg.norm(delta)))
        self._reach = _Reach(self.hand.copy(), delta, t + self._reaction() * 0.5, duration)

    def _plan_clutch(self, t: float, delta: np.ndarray) -> None:
        """Let go of the grip, bring the hand back towards rest (opposite the coming reach), grip again."""
        back = HAND_REST - 0.5 * delta / max(float(np.linalg.norm(delta)), 1e-6) * 0.12
        self._clutch_plan = [("release", t, None), ("return", t + 0.12, back), ("grip", 0.0, None)]

    def _next_action(self, t: float) -> None:
        try:
            self._action = next(self.script)
        except StopIteration:
            self._action = None
            self.finished = True
            return
        self._corrections = 0
        a = self._action
        if isinstance(a, Move):
            self._goal_error = self._perceive(1.0)
            self._begin_reach(t, a.current_goal() + self._goal_error, a.tolerance, a.careful)
        elif isinstance(a, Grip):
            self.closure = a.closure if self.modality == "controller" else float(a.closure > 0.0)
            self._busy_until = t + self._reaction() * 0.5 + 0.15
        elif isinstance(a, Wait):
            self._busy_until = t + a.seconds

    def _advance(self, t: float) -> None:
        if self._clutch_plan:
            self._run_clutch(t)
            return
        a = self._action
        if a is None:
            if not self.finished:
                self._next_action(t)
            return
        if isinstance(a, Move):
            if self._reach is None:
                self._begin_reach(t, a.current_goal() + self._goal_error, a.tolerance, a.careful)
                return
            self.hand = self._reach.at(t)
            if a.abort is not None and a.abort():
                self._reach = None
                self._busy_until = t + self._reaction()
                self._action = Wait(0.0)
                return
            if t < self._reach.t0 + self._reach.duration + self._look:
                return  # still moving, or looking at where the gripper ended up
            error = a.judge() if a.judge is not None else float(np.linalg.norm(self.view.tcp() - a.current_goal()))
            self._reach = None
            self._look = self._reaction()
            # People settle for less after each miss: the accepted error grows with every correction.
            if error > a.tolerance * 1.4**self._corrections and self._corrections < MAX_CORRECTIONS:
                self._corrections += 1
                self._goal_error = self._perceive(self.model.correction_gain**self._corrections)
                self._begin_reach(t, a.current_goal() + self._goal_error, a.tolerance, a.careful)
                return
            self._next_action(t)
        elif t >= self._busy_until:
            self._next_action(t)

    def _run_clutch(self, t: float) -> None:
        step, when, where = self._clutch_plan[0]
        if t < when:
            return
        if step == "release":
            self.clutched = False
            self._clutch_plan.pop(0)
        elif step == "return":
            assert where is not None
            if self._reach is None:
                self._reach = _Reach(self.hand.copy(), where - self.hand, t, 0.45)
            self.hand = self._reach.at(t)
            if self._reach.done(t):
                self._reach = None
                self._clutch_plan.pop(0)
                self._clutch_plan[0] = ("grip", t + 0.1, None)
        else:
            self.clutched = True
            self._clutch_plan.pop(0)
            self._busy_until = t + 0.15

    # ---- the headset -------------------------------------------------------------------------------------
    def act(self, t: float) -> input_pb2.OperatorInput | None:
        """The input of the headset frame due at time t (None between frames)."""
        if t + 1e-9 < self._next_frame:
            return None
        dt = 1.0 / self.model.frame_hz
        self._next_frame += dt
        if not self._started:  # the person reacts to the start, then takes hold of the arm
            if t < self.model.reaction_s:
                return self._frame(t, dt)
            self._started = True
            self.clutched = True
        if t >= self._busy_until:
            self._advance(t)
        target = self.closure
        self.grip_value += _clip(target - self.grip_value, -dt / 0.15, dt / 0.15)
        return self._frame(t, dt)

    def _frame(self, t: float, dt: float) -> input_pb2.OperatorInput:
        self.seq += 1
        msg = input_pb2.OperatorInput(seq=self.seq, stamp_ns=int(t * 1e9))
        true_pos = self.hand + self.tracking.tremor(t)
        reported, tracked = self.tracking.report(t, true_pos, dt)
        quat = self._jittered_quat()
        if self.modality == "controller":
            c = msg.right
            c.tracked = tracked
            if reported is not None:
                set_pose(c.pose, reported, quat)
            c.grip = 1.0 if self.clutched else 0.0
            c.trigger = _clip(self.grip_value, 0.0, 1.0)
        else:
            h = msg.right_hand
            h.tracked = tracked
            if reported is not None:
                set_pose(h.wrist, reported, quat)
            if t >= self._slip_until and self.rng.uniform() < self.model.pinch_slip_per_s * dt:
                self._slip_until = t + 0.15
            strength = 0.2 if t < self._slip_until else self.grip_value * 0.9 + 0.05
            noisy = strength + self.rng.normal(0.0, self.model.pinch_noise)
            h.pinch = _clip(float(noisy), 0.0, 1.0)
        return msg

    def _jittered_quat(self) -> np.ndarray:
        sigma = math.radians(self.model.orientation_noise_deg) / 2.0
        if sigma == 0:
            return HAND_QUAT
        q = HAND_QUAT.copy()
        q[1:] += self.rng.normal(0.0, sigma, size=3)
        return q / np.linalg.norm(q)
