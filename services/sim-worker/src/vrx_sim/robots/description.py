"""Robot descriptions: a small TOML file per robot, so that adding a robot is data, not code.

A description says where the model comes from (MJCF or URDF, a file of ours or one inside an installed
package), which joints form the arm and the gripper, the end-effector site, the home posture and the control
limits, and what URDF lacks (actuators, sites) for the loader to add through MjSpec.
"""

from __future__ import annotations

import importlib.util
import re
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from vrx_sim.errors import RobotDescriptionError

DESCRIPTIONS_DIR = Path(__file__).parent / "descriptions"


@dataclass(frozen=True)
class ModelSource:
    """Where the model is. format: 'mjcf', 'mjcf-include' (MJCF fragments to concatenate) or 'urdf'."""

    format: str
    root: Path
    files: tuple[str, ...]
    meshdir: str = ""


@dataclass(frozen=True)
class AddedSite:
    """A site the loader adds to a body (URDF has no sites)."""

    name: str
    body: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class AddedActuator:
    """A position actuator the loader adds for a joint (URDF has no actuators)."""

    joint: str
    kp: float
    kv: float
    force_limit: float


GEOM_TYPES = ("capsule", "box", "sphere", "cylinder")


@dataclass(frozen=True)
class CollisionGeom:
    """A collision geom the loader adds to a body: a primitive given by its size and either a fromto segment
    (capsules, cylinders) or a pos and quat."""

    type: str
    size: tuple[float, ...]
    fromto: tuple[float, ...] | None = None
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class GeomReplacement:
    """Every collision geom of one type on a body is removed and the given geoms added, with the contact
    settings of the geoms they replace (the model's friction, condim, solref... stay the model's)."""

    body: str
    type: str
    geoms: tuple[CollisionGeom, ...]


@dataclass(frozen=True)
class GeomOverride:
    """Contact settings set on every collision geom of the bodies (what URDF cannot say; what an MJCF says
    differently from what we need). None keeps the model's value."""

    bodies: tuple[str, ...]
    condim: int | None = None
    friction: tuple[float, float, float] | None = None
    solref: tuple[float, float] | None = None
    solimp: tuple[float, float, float, float, float] | None = None
    priority: int | None = None


# The contact settings a GeomOverride may set: its fields but the bodies (the TOML keys, the loader's setters).
OVERRIDE_SETTINGS = tuple(f.name for f in fields(GeomOverride) if f.name != "bodies")


@dataclass(frozen=True)
class RobotDescription:
    name: str
    source: ModelSource
    arm_joints: tuple[str, ...]
    arm_actuators: tuple[str, ...]
    gripper_joints: tuple[str, ...]
    gripper_actuators: tuple[str, ...]
    gripper_open: float  # actuator command of an open gripper
    gripper_closed: float  # actuator command of a closed gripper
    finger_bodies: tuple[str, str]  # bodies whose contacts with an object make a grasp
    ee_site: str
    home: tuple[float, ...]  # arm joint angles
    max_joint_speed: tuple[float, ...]  # rad/s per arm joint
    max_ee_speed: float  # m/s, the IK target moves no faster
    min_tcp_height: float  # m above the table: the IK target goes no lower (fingertips stay clear)
    base_pos: tuple[float, float, float]
    ik_collision_geoms: tuple[str, ...]  # robot geoms kept off the table by IK ('' = all of these bodies)
    added_sites: tuple[AddedSite, ...] = ()
    added_actuators: tuple[AddedActuator, ...] = ()
    geom_replacements: tuple[GeomReplacement, ...] = ()  # applied first
    geom_overrides: tuple[GeomOverride, ...] = ()  # then these, on the replaced geoms too
    prefix: str = ""  # names in the scene are prefixed by the loader to avoid clashes
    visual_max_faces: int | None = None  # visual-only STL meshes decimated to about this many faces (meshes.py)
    text: str = ""  # the TOML it was read from (recorded with every episode)

    @property
    def dof(self) -> int:
        """Policy-facing degrees of freedom: arm joints plus one gripper command."""
        return len(self.arm_joints) + 1


def _resolve_root(src: dict[str, Any], file: Path, recorded: bool) -> Path:
    if recorded:  # a description read back from a trajectory: its model is the trajectory's, no file is read
        return Path(src.get("path", ""))
    if "package" in src:
        spec = importlib.util.find_spec(src["package"])
        if spec is None or not spec.submodule_search_locations:
            raise RobotDescriptionError(
                f"{file}: package {src['package']!r} is not installed; install it (it ships the model) "
                "or point [source] at a local folder with 'path'"
            )
        root = Path(next(iter(spec.submodule_search_locations))) / src.get("path", "")
    elif "path" in src:
        root = (file.parent / src["path"]).resolve()
    else:
        raise RobotDescriptionError(f"{file}: [source] needs 'package' (installed package) or 'path' (folder)")
    if not root.is_dir():
        raise RobotDescriptionError(f"{file}: model folder {root} does not exist")
    return root


def _tuple(data: dict[str, Any], key: str, file: Path, kind: type = str) -> tuple[Any, ...]:
    value = data.get(key)
    if not isinstance(value, list) or not all(isinstance(v, kind | int) for v in value):
        raise RobotDescriptionError(f"{file}: '{key}' must be a list of {kind.__name__}")
    return tuple(kind(v) for v in value)


def _float(data: dict[str, Any], key: str, file: Path, default: float | None = None) -> float:
    value = data[key] if default is None else data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RobotDescriptionError(f"{file}: '{key}' must be a number, not {value!r}")
    return float(value)


def _pair(data: dict[str, Any], key: str, file: Path) -> tuple[str, str]:
    if key not in data:
        raise KeyError(key)
    names = _tuple(data, key, file)
    if len(names) != 2:
        raise RobotDescriptionError(f"{file}: '{key}' must name exactly two bodies, not {len(names)}")
    return names[0], names[1]


def _numbers(where: str, entry: dict[str, Any], key: str, lengths: tuple[int, ...]) -> tuple[float, ...] | None:
    value = entry.get(key)
    if value is None:
        return None
    ok = isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok or len(value) not in lengths:
        sizes = " or ".join(str(n) for n in lengths)
        raise RobotDescriptionError(f"{where}: '{key}' must be a list of {sizes} numbers, not {value!r}")
    return tuple(float(v) for v in value)


def _known_keys(where: str, entry: Any, keys: set[str]) -> dict[str, Any]:
    if not isinstance(entry, dict):
        raise RobotDescriptionError(f"{where}: must be a table, not {entry!r}")
    unknown = sorted(set(entry) - keys)
    if unknown:
        raise RobotDescriptionError(f"{where}: unknown key {unknown[0]!r}; known keys: {', '.join(sorted(keys))}")
    return entry


def _geom_type(where: str, value: Any) -> str:
    if value not in GEOM_TYPES:
        raise RobotDescriptionError(f"{where}: type must be one of {', '.join(GEOM_TYPES)}, not {value!r}")
    return str(value)


def _collision_geom(where: str, entry: Any) -> CollisionGeom:
    entry = _known_keys(where, entry, {f.name for f in fields(CollisionGeom)})
    kind = _geom_type(where, entry.get("type"))
    size = _numbers(where, entry, "size", (1, 2, 3))
    if size is None:
        raise RobotDescriptionError(f"{where}: missing required key 'size'")
    fromto = _numbers(where, entry, "fromto", (6,))
    if fromto is not None and kind not in ("capsule", "cylinder"):
        raise RobotDescriptionError(f"{where}: 'fromto' places capsules and cylinders only, not a {kind}")
    pos = _numbers(where, entry, "pos", (3,)) or (0.0, 0.0, 0.0)
    quat = _numbers(where, entry, "quat", (4,)) or (1.0, 0.0, 0.0, 0.0)
    return CollisionGeom(kind, size, fromto, pos, quat)  # type: ignore[arg-type]


def _geom_replacements(file: Path, data: dict[str, Any]) -> tuple[GeomReplacement, ...]:
    out = []
    for i, entry in enumerate(data.get("geom_replace", ())):
        where = f"{file}: geom_replace[{i}]"
        entry = _known_keys(where, entry, {"body", "type", "geoms"})
        if not isinstance(entry.get("body"), str):
            raise RobotDescriptionError(f"{where}: 'body' must name the body whose geoms are replaced")
        geoms = entry.get("geoms")
        if not isinstance(geoms, list) or not geoms:
            raise RobotDescriptionError(f"{where}: 'geoms' must list the geoms that replace the removed ones")
        added = tuple(_collision_geom(f"{where}.geoms[{k}]", g) for k, g in enumerate(geoms))
        out.append(GeomReplacement(entry["body"], _geom_type(where, entry.get("type")), added))
    return tuple(out)


def _geom_overrides(file: Path, data: dict[str, Any]) -> tuple[GeomOverride, ...]:
    out = []
    for i, entry in enumerate(data.get("geom_override", ())):
        where = f"{file}: geom_override[{i}]"
        entry = _known_keys(where, entry, {"bodies", *OVERRIDE_SETTINGS})
        bodies = entry.get("bodies")
        if not isinstance(bodies, list) or not bodies or not all(isinstance(b, str) for b in bodies):
            raise RobotDescriptionError(f"{where}: 'bodies' must list the bodies whose geoms it sets")
        condim, priority = entry.get("condim"), entry.get("priority")
        if condim is not None and condim not in (1, 3, 4, 6):
            raise RobotDescriptionError(f"{where}: condim must be 1, 3, 4 or 6, not {condim!r}")
        if priority is not None and (isinstance(priority, bool) or not isinstance(priority, int)):
            raise RobotDescriptionError(f"{where}: priority must be an integer, not {priority!r}")
        out.append(
            GeomOverride(
                bodies=tuple(bodies),
                condim=condim,
                friction=_numbers(where, entry, "friction", (3,)),  # type: ignore[arg-type]
                solref=_numbers(where, entry, "solref", (2,)),  # type: ignore[arg-type]
                solimp=_numbers(where, entry, "solimp", (5,)),  # type: ignore[arg-type]
                priority=priority,
            )
        )
    return tuple(out)


def _visual_max_faces(path: Path, data: dict[str, Any]) -> int | None:
    visual = data.get("visual", {})
    if not isinstance(visual, dict):
        raise RobotDescriptionError(f"{path}: [visual] must be a table")
    value = visual.get("max_faces")
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 4):
        raise RobotDescriptionError(
            f"{path}: visual.max_faces must be a whole number of triangles of at least 4, not {value!r}"
        )
    return value


def load_description(name_or_path: str | Path) -> RobotDescription:
    """Load a robot description by name (a file in descriptions/) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = DESCRIPTIONS_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in DESCRIPTIONS_DIR.glob("*.toml")))
        raise RobotDescriptionError(f"no robot description {name_or_path!r}; known robots: {known}")
    return parse_description(path.read_text(), path)


def recorded_description(robot: str, text: str) -> RobotDescription:
    """The description a trajectory recorded (`EpisodeHeader.robot_description`): its names, without the model
    files it was compiled from (the trajectory carries the model). A file without one (older files) gets the
    packaged description of its robot's name."""
    if not text:
        return load_description(robot)
    return parse_description(text, Path(f"<robot {robot!r} as recorded>"), recorded=True)


def parse_description(text: str, path: Path, recorded: bool = False) -> RobotDescription:
    """A description from its TOML text; path names it in errors (and anchors a relative source path)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotDescriptionError(f"{path}: not valid TOML: {exc}") from exc
    try:
        src = data["source"]
        arm, grip, ee = data["arm"], data["gripper"], data["end_effector"]
        source = ModelSource(
            format=src["format"],
            root=_resolve_root(src, path, recorded),
            files=tuple(src["files"]),
            meshdir=src.get("meshdir", ""),
        )
        if source.format not in ("mjcf", "mjcf-include", "urdf"):
            raise RobotDescriptionError(f"{path}: source.format must be mjcf, mjcf-include or urdf")
        desc = RobotDescription(
            name=data["name"],
            source=source,
            arm_joints=_tuple(arm, "joints", path),
            arm_actuators=_tuple(arm, "actuators", path),
            gripper_joints=_tuple(grip, "joints", path),
            gripper_actuators=_tuple(grip, "actuators", path),
            gripper_open=_float(grip, "open", path),
            gripper_closed=_float(grip, "closed", path),
            finger_bodies=_pair(grip, "finger_bodies", path),
            ee_site=ee["site"],
            home=_tuple(arm, "home", path, float),
            max_joint_speed=_tuple(arm, "max_speed", path, float),
            max_ee_speed=_float(ee, "max_speed", path, 0.6),
            min_tcp_height=_float(ee, "min_height", path, 0.02),
            base_pos=tuple(float(v) for v in data.get("base_pos", (0.0, 0.0, 0.0))),  # type: ignore[arg-type]
            ik_collision_geoms=tuple(ee.get("collision_bodies", ())),
            added_sites=tuple(AddedSite(**s) for s in data.get("sites", ())),
            added_actuators=tuple(AddedActuator(**a) for a in data.get("actuators", ())),
            geom_replacements=_geom_replacements(path, data),
            geom_overrides=_geom_overrides(path, data),
            prefix=data.get("prefix", ""),
            visual_max_faces=_visual_max_faces(path, data),
            text=text,
        )
    except KeyError as exc:
        raise RobotDescriptionError(f"{path}: missing required key {exc}") from exc
    except TypeError as exc:
        raise RobotDescriptionError(f"{path}: malformed entry: {exc}") from exc
    n = len(desc.arm_joints)
    if len(desc.arm_actuators) != n:
        raise RobotDescriptionError(f"{path}: arm.actuators needs one actuator per arm joint ({n})")
    if len(desc.home) != n or len(desc.max_joint_speed) != n:
        raise RobotDescriptionError(f"{path}: arm.home and arm.max_speed need one value per arm joint ({n})")
    if len(desc.gripper_actuators) == 0:
        raise RobotDescriptionError(f"{path}: gripper.actuators must name at least one actuator")
    return desc


def known_robots() -> list[str]:
    return sorted(p.stem for p in DESCRIPTIONS_DIR.glob("*.toml"))


_PACKAGED_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def is_packaged(name: str) -> bool:
    """Whether name is one of the packaged descriptions (what untrusted callers may ask for: never a path)."""
    return bool(_PACKAGED_NAME.match(name)) and (DESCRIPTIONS_DIR / f"{name}.toml").is_file()
