"""Domain randomisation at replay time: one demonstration, many visual variants, all from a seed.

Only the render model (a copy) and the camera poses change: lights (brightness, colour temperature, position,
direction, the headlight), geom colours (table and floor freely; the robot and the task objects mildly, so that
"the red cube" stays red) and a fixed pose jitter per camera and episode. Kinematics, the recorded states and
everything but pixels and camera extrinsics are untouched. Each part draws from its own stream of the seed (the
scene's, and one per camera name), so adding a camera does not change the look of the others.
The models have no textures; colours are what varies.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import mujoco
import numpy as np

from vrx_replay.episode import Float64
from vrx_replay.errors import ReplayError
from vrx_replay.render import rotation_about


@dataclass(frozen=True)
class RandomizationSpec:
    seed: int
    lighting: bool = True
    colors: bool = True
    camera_pos_m: float = 0.02  # each axis uniform in +-this, per camera and episode
    camera_rot_deg: float = 3.0  # a rotation about a random axis, up to this angle
    object_color_jitter: float = 0.08  # per channel, robot and task objects
    light_scale: tuple[float, float] = (0.5, 1.4)  # range of the brightness factor

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ReplayError(f"randomisation seed {self.seed} is negative; use a seed >= 0")
        if self.camera_pos_m < 0 or self.camera_rot_deg < 0 or self.object_color_jitter < 0:
            raise ReplayError("randomisation magnitudes must be >= 0")


def _stream(seed: int, tag: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(tag.encode())]))


def randomize_model(model: mujoco.MjModel, spec: RandomizationSpec) -> None:
    """Apply the scene's randomisation to a render model in place (never to the model kinematics run on)."""
    rng = _stream(spec.seed, "scene")
    if spec.lighting:
        _randomize_lights(model, spec, rng)
    if spec.colors:
        _randomize_colors(model, spec, rng)


def _randomize_lights(model: mujoco.MjModel, spec: RandomizationSpec, rng: np.random.Generator) -> None:
    low, high = spec.light_scale
    for i in range(model.nlight):
        tint = 1.0 + rng.uniform(-0.12, 0.12, 3)  # colour temperature, warm to cool
        model.light_diffuse[i] = np.clip(model.light_diffuse[i] * rng.uniform(low, high) * tint, 0.0, 1.0)
        model.light_pos[i] += rng.uniform(-0.3, 0.3, 3)
        direction = model.light_dir[i] + rng.uniform(-0.25, 0.25, 3)
        model.light_dir[i] = direction / np.linalg.norm(direction)
    head = model.vis.headlight
    head.diffuse = np.clip(np.asarray(head.diffuse) * rng.uniform(low, high), 0.0, 1.0)
    head.ambient = np.clip(np.asarray(head.ambient) * rng.uniform(0.5, 2.0), 0.0, 0.5)


def _randomize_colors(model: mujoco.MjModel, spec: RandomizationSpec, rng: np.random.Generator) -> None:
    for g in range(model.ngeom):
        rgba = model.geom_rgba[g]
        if int(model.geom_bodyid[g]) == 0:  # the environment (table, floor): any muted colour
            rgba[:3] = rng.uniform(0.1, 0.9, 3)
        else:  # the robot and the task objects keep their colour family
            jitter = rng.uniform(-spec.object_color_jitter, spec.object_color_jitter, 3)
            rgba[:3] = np.clip(rgba[:3] + jitter, 0.0, 1.0)


def camera_jitter(spec: RandomizationSpec, camera: str) -> tuple[Float64, Float64]:
    """The camera's pose jitter for this seed: a world translation and a rotation in the camera frame."""
    rng = _stream(spec.seed, f"camera/{camera}")
    pos = rng.uniform(-spec.camera_pos_m, spec.camera_pos_m, 3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = math.radians(spec.camera_rot_deg) * rng.uniform(-1.0, 1.0)
    return pos, rotation_about(axis, angle)
