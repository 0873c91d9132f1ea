"""Models of a person at a headset: how fast they move, how well they see, how their hand shakes, and how the
tracking hardware distorts what they do. One preset per input modality, calibrated against the paper's figures.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HumanModel:
    # Motor behaviour
    reaction_s: float  # pause between deciding and moving (and after each movement, to look)
    fitts_a: float  # movement time T = a + b * log2(1 + D / W) (Fitts' law), seconds
    fitts_b: float
    tremor_mm: float  # physiological tremor amplitude (8-12 Hz)
    perception_mm: float  # error of judging where a target is (std per axis, depth doubled)
    correction_gain: float  # each look-and-correct shrinks the perception error by this factor
    careful_slowdown: float  # fine placements take this much longer
    lapse_prob: float  # chance of a premature release or a rushed placement at a critical moment
    # Hardware between the hand and the mapping
    tracking_noise_mm: float  # white noise of the tracked pose per frame
    drift_mm: float  # slow wander of the tracked pose (body tracking), std of an Ornstein-Uhlenbeck process
    latency_s: float  # age of a tracked pose when it reaches the session
    orientation_noise_deg: float
    pinch_noise: float  # std of the pinch strength signal
    dropout_per_s: float  # tracking losses per second
    dropout_s: float  # how long one loss lasts
    pinch_slip_per_s: float = 0.0  # moments the tracker misreads a held pinch as open (hand tracking does)
    frame_hz: float = 72.0  # the headset's frame rate
    comfort_radius: float = 0.22  # the hand stays within this reach of its rest point (clutch to go further)


CONTROLLER_HUMAN = HumanModel(
    reaction_s=0.25,
    fitts_a=0.3,
    fitts_b=0.12,
    tremor_mm=0.6,
    perception_mm=2.5,
    correction_gain=0.45,
    careful_slowdown=1.25,
    lapse_prob=0.03,
    tracking_noise_mm=0.2,
    drift_mm=0.0,
    latency_s=0.011,
    orientation_noise_deg=0.2,
    pinch_noise=0.0,
    dropout_per_s=0.0,
    dropout_s=0.0,
)

POSTURE_HUMAN = HumanModel(
    reaction_s=0.35,
    fitts_a=0.45,
    fitts_b=0.22,
    tremor_mm=0.8,
    perception_mm=5.0,
    correction_gain=0.55,
    careful_slowdown=2.0,
    lapse_prob=0.06,
    tracking_noise_mm=2.5,
    drift_mm=5.0,
    latency_s=0.09,
    orientation_noise_deg=2.5,
    pinch_noise=0.12,
    dropout_per_s=0.08,
    dropout_s=0.25,
    pinch_slip_per_s=0.08,
)

MODELS = {"controller": CONTROLLER_HUMAN, "posture": POSTURE_HUMAN}


def min_jerk(s: float) -> float:
    """Position fraction of a minimum-jerk reach at time fraction s in [0, 1] (Flash & Hogan)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def movement_time(model: HumanModel, distance: float, tolerance: float, careful: bool) -> float:
    t = model.fitts_a + model.fitts_b * float(np.log2(1.0 + distance / max(tolerance, 1e-3)))
    return t * (model.careful_slowdown if careful else 1.0)


class TrackingChannel:
    """What the tracker adds between the real hand and the reported pose: noise, drift, latency, dropouts."""

    def __init__(self, model: HumanModel, rng: np.random.Generator) -> None:
        self.model = model
        self.rng = rng
        self._drift = np.zeros(3)
        self._history: deque[tuple[float, np.ndarray]] = deque()
        self._dropout_until = -1.0
        self._tremor_phase = rng.uniform(0, 2 * np.pi, size=3)
        self._tremor_hz = rng.uniform(8.0, 12.0)

    def tremor(self, t: float) -> np.ndarray:
        return 1e-3 * self.model.tremor_mm * np.sin(2 * np.pi * self._tremor_hz * t + self._tremor_phase)

    def report(self, t: float, true_pos: np.ndarray, dt: float) -> tuple[np.ndarray | None, bool]:
        """The position the headset reports at time t, or None while tracking is lost."""
        m = self.model
        self._history.append((t, true_pos.copy()))
        while len(self._history) > 1 and self._history[1][0] <= t - m.latency_s:
            self._history.popleft()
        delayed = self._history[0][1]
        if m.drift_mm > 0:  # Ornstein-Uhlenbeck with a 1 s time constant
            theta = 1.0
            self._drift += -theta * self._drift * dt + 1e-3 * m.drift_mm * np.sqrt(2 * theta * dt) * self.rng.normal(
                size=3
            )
        if m.dropout_per_s > 0 and t > self._dropout_until and self.rng.uniform() < m.dropout_per_s * dt:
            self._dropout_until = t + m.dropout_s
        if t < self._dropout_until:
            return None, False
        noise = 1e-3 * m.tracking_noise_mm * self.rng.normal(size=3)
        return delayed + self._drift + noise, True
