"""Cameras of a replay: the scene's own fixed cameras by name, and cameras configured at replay time.

A configured camera is never added to the model (old trajectories carry their compiled model and keep it): its
pose is computed per frame from the replayed kinematics (a body or site frame times a fixed offset, or a fixed
world pose) and handed to the renderer, which overwrites the GL camera of the scene (``vrx_replay.render``).

Convention (MuJoCo's, the one the episode contract uses): a camera frame looks down its -z axis with +y up in the
image and +x to the right; ``quat`` (w, x, y, z) rotates the camera frame into its parent's frame (body, site or
world). The field of view is vertical, in degrees; pixels are square, so fx = fy = (height / 2) / tan(fovy / 2)
and the principal point is the image centre.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from vrx_replay.episode import CameraIntrinsics, Float64
from vrx_replay.errors import ReplayError

MOUNTS = ("scene", "body", "site", "world")
MAX_SIZE = 4096
DEFAULT_SIZE = (256, 256)
DEFAULT_FOVY = 45.0  # MuJoCo's default for a camera with no fovy


class CameraError(ReplayError, ValueError):
    """A camera cannot be set up as asked (unknown name, bad size, unknown parent frame)."""


@dataclass(frozen=True)
class CameraSpec:
    """One camera to render. mount "scene": the model's camera of this name (pose and fovy from the model);
    "body"/"site": attached to the frame ``parent`` with the offset pos/quat; "world": fixed at pos/quat."""

    name: str
    width: int = DEFAULT_SIZE[0]
    height: int = DEFAULT_SIZE[1]
    mount: str = "scene"
    parent: str = ""
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    fovy: float | None = None  # degrees; None: the scene camera's own (or DEFAULT_FOVY for configured ones)

    def __post_init__(self) -> None:
        if self.mount not in MOUNTS:
            raise CameraError(f"camera {self.name!r}: mount {self.mount!r} is not one of {', '.join(MOUNTS)}")
        if not (1 <= self.width <= MAX_SIZE and 1 <= self.height <= MAX_SIZE):
            raise CameraError(
                f"camera {self.name!r}: size {self.width}x{self.height} is out of range; use 1..{MAX_SIZE} pixels"
            )
        if self.mount in ("body", "site") and not self.parent:
            raise CameraError(f"camera {self.name!r}: a {self.mount}-mounted camera needs the parent's name")
        if self.fovy is not None and not 1.0 <= self.fovy <= 179.0:
            raise CameraError(f"camera {self.name!r}: fovy {self.fovy} is not within 1..179 degrees")

    def with_size(self, width: int, height: int) -> CameraSpec:
        return replace(self, width=width, height=height)


def look_at(
    eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)
) -> tuple[float, float, float, float]:
    """The quaternion (w, x, y, z) of a camera at ``eye`` looking at ``target`` with ``up`` as near to the image's
    up as the view allows (all in the parent frame)."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    z = -forward / np.linalg.norm(forward)
    x = np.cross(np.asarray(up, float), z)
    if np.linalg.norm(x) < 1e-9:
        raise CameraError("look_at: the up direction is parallel to the viewing direction; pick another up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, z]).ravel())
    return (float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3]))


# The wrist camera: on the hand, 12 cm up the tool axis from the TCP and 7 cm to its side, looking at a point just
# past the fingertips. The TCP site's frame has z along the approach direction (out of the fingers).
_WRIST_EYE = (0.07, 0.0, -0.12)
_WRIST_TARGET = (0.0, 0.0, 0.04)


def wrist_camera(width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1], site: str = "tcp") -> CameraSpec:
    return CameraSpec(
        name="wrist",
        width=width,
        height=height,
        mount="site",
        parent=site,
        pos=_WRIST_EYE,
        quat=look_at(_WRIST_EYE, _WRIST_TARGET, up=(1.0, 0.0, 0.0)),
        fovy=80.0,
    )


# Configured cameras known by name (a replay renders them on any trajectory, old ones included).
PRESETS = {"wrist": wrist_camera}


def default_cameras(width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1]) -> tuple[CameraSpec, ...]:
    """The usual pair of a manipulation dataset: the scene's front camera and the wrist camera."""
    return (CameraSpec("front", width, height), wrist_camera(width, height))


def camera_spec(name: str, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1]) -> CameraSpec:
    """A camera by name: a configured preset (``wrist``) or the scene camera of that name."""
    preset = PRESETS.get(name)
    return preset(width, height) if preset else CameraSpec(name, width, height)


def camera_specs(names: Iterable[str], width: int, height: int) -> tuple[CameraSpec, ...]:
    """Cameras by name, all at one size (the queue's export jobs name cameras this way)."""
    specs = tuple(camera_spec(n, width, height) for n in names)
    _check_unique(specs)
    return specs


_ITEM = re.compile(r"^(?P<name>[A-Za-z_][\w\-]*)(?:@(?P<w>\d+)x(?P<h>\d+))?$")


def parse_cameras(
    text: str,
    default_size: tuple[int, int] = DEFAULT_SIZE,
    scene_cameras: Sequence[str] | None = None,
    configured: Mapping[str, CameraSpec] | None = None,
) -> tuple[CameraSpec, ...]:
    """Parse the command line's ``front,wrist,side@320x240`` (size per camera, default_size where omitted).
    Names resolve to ``configured`` cameras first (camera_config), then presets, then scene cameras; with
    ``scene_cameras``, a name that is none of these is refused here."""
    configured = configured or {}
    specs = []
    for item in (part.strip() for part in text.split(",")):
        match = _ITEM.match(item)
        if not match:
            raise CameraError(f"camera {item!r} is not NAME or NAME@WIDTHxHEIGHT (e.g. front,wrist,side@320x240)")
        width, height = default_size
        if match["w"]:
            width, height = int(match["w"]), int(match["h"])
        name = match["name"]
        if name in configured:
            specs.append(configured[name].with_size(width, height))
            continue
        if scene_cameras is not None and name not in PRESETS and name not in scene_cameras:
            raise CameraError(unknown_camera_message(name, [*scene_cameras, *configured]))
        specs.append(camera_spec(name, width, height))
    _check_unique(specs)
    return tuple(specs)


def camera_config(text: str) -> dict[str, CameraSpec]:
    """Cameras added by configuration, from JSON: ``{"cameras": [{"name": "corner", "mount": "world",
    "pos": [1.2, 0.8, 0.9], "look_at": [0.45, 0, 0], "fovy": 60}, {"name": "cam2", "mount": "body",
    "parent": "panda0_link7", "pos": [...], "quat": [w, x, y, z]}]}``; ``look_at`` (a point in the parent frame,
    with an optional ``up``) instead of ``quat``. Sizes come from the command line."""
    try:
        items = json.loads(text)["cameras"]
        specs = {}
        for item in items:
            item = dict(item)
            target, up = item.pop("look_at", None), item.pop("up", (0.0, 0.0, 1.0))
            item.setdefault("mount", "world")
            if item["mount"] == "scene":
                raise CameraError(
                    f"camera {item.get('name')!r}: a configured camera is mounted on a body, site or world"
                )
            if target is not None:
                item["quat"] = look_at(item.get("pos", (0.0, 0.0, 0.0)), target, up)
            for key in ("pos", "quat"):
                if key in item:
                    item[key] = tuple(float(v) for v in item[key])
            spec = CameraSpec(**item)
            specs[spec.name] = spec
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, CameraError):
            raise
        raise CameraError(f"camera configuration is not valid ({exc}); see vrx_replay.cameras.camera_config") from exc
    return specs


def unknown_camera_message(name: str, scene_cameras: Sequence[str]) -> str:
    known = ", ".join([*scene_cameras, *PRESETS])
    return f"unknown camera {name!r}; choose among {known}"


def _check_unique(specs: Sequence[CameraSpec]) -> None:
    if not specs:
        raise CameraError("no camera given; name at least one (e.g. front)")
    names = [s.name for s in specs]
    if dupes := sorted({n for n in names if names.count(n) > 1}):
        raise CameraError(f"camera {', '.join(dupes)} is named twice; each camera needs its own name")


def intrinsics(width: int, height: int, fovy_deg: float, near: float, far: float) -> CameraIntrinsics:
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return CameraIntrinsics(width, height, f, f, width / 2.0, height / 2.0, near, far)


@dataclass(frozen=True)
class CameraRig:
    """A camera resolved against one model: where its pose comes from, its fovy, and a fixed pose jitter."""

    spec: CameraSpec
    fovy: float
    source: str  # "camera", "body", "site", "world"
    index: int  # camera/body/site id (unused for world)
    offset_pos: Float64  # (3,) in the parent frame
    offset_mat: Float64  # (3, 3) camera-to-parent rotation
    jitter_pos: Float64  # (3,) world-frame translation added to the pose (domain randomisation)
    jitter_mat: Float64  # (3, 3) rotation applied in the camera frame

    def pose(self, data: mujoco.MjData) -> tuple[Float64, Float64]:
        """Camera-to-world position (3,) and rotation matrix (3, 3) in this frame's kinematics."""
        if self.source == "camera":
            pos, mat = data.cam_xpos[self.index], data.cam_xmat[self.index].reshape(3, 3)
        elif self.source == "body":
            ppos, pmat = data.xpos[self.index], data.xmat[self.index].reshape(3, 3)
            pos, mat = ppos + pmat @ self.offset_pos, pmat @ self.offset_mat
        elif self.source == "site":
            ppos, pmat = data.site_xpos[self.index], data.site_xmat[self.index].reshape(3, 3)
            pos, mat = ppos + pmat @ self.offset_pos, pmat @ self.offset_mat
        else:
            pos, mat = self.offset_pos, self.offset_mat
        return pos + self.jitter_pos, mat @ self.jitter_mat


def _quat_mat(quat: Sequence[float]) -> Float64:
    q = np.asarray(quat, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise CameraError(f"camera quaternion {tuple(quat)} has zero length")
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, q / norm)
    return mat.reshape(3, 3)


def resolve(
    spec: CameraSpec,
    model: mujoco.MjModel,
    jitter: tuple[Float64, Float64] | None = None,
) -> CameraRig:
    """Bind a spec to a model's ids; a name the model lacks fails naming what it has."""
    jitter_pos, jitter_mat = jitter if jitter is not None else (np.zeros(3), np.eye(3))
    offset_pos = np.asarray(spec.pos, dtype=np.float64)
    offset_mat = _quat_mat(spec.quat)
    if spec.mount == "scene":
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, spec.name)
        if cam < 0:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise CameraError(unknown_camera_message(spec.name, names))
        fovy = spec.fovy if spec.fovy is not None else float(model.cam_fovy[cam])
        return CameraRig(spec, fovy, "camera", cam, offset_pos, offset_mat, jitter_pos, jitter_mat)
    fovy = spec.fovy if spec.fovy is not None else DEFAULT_FOVY
    if spec.mount == "world":
        return CameraRig(spec, fovy, "world", -1, offset_pos, offset_mat, jitter_pos, jitter_mat)
    obj = mujoco.mjtObj.mjOBJ_BODY if spec.mount == "body" else mujoco.mjtObj.mjOBJ_SITE
    index = mujoco.mj_name2id(model, obj, spec.parent)
    if index < 0:
        raise CameraError(
            f"camera {spec.name!r}: the model has no {spec.mount} named {spec.parent!r}; "
            f"attach it to one of the model's {spec.mount}s"
        )
    return CameraRig(spec, fovy, spec.mount, index, offset_pos, offset_mat, jitter_pos, jitter_mat)


def mat_to_quat(mat: Float64) -> Float64:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(mat, dtype=np.float64).ravel())
    return quat
