"""Camera specs: the command line's syntax, presets, intrinsics from fovy, look-at orientation."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from vrx_replay.cameras import (
    CameraError,
    CameraSpec,
    camera_config,
    camera_specs,
    default_cameras,
    intrinsics,
    look_at,
    parse_cameras,
)

SCENE = ("front", "overhead", "side")


def test_parse_names_sizes_and_presets() -> None:
    specs = parse_cameras("front,wrist,side@320x240", (128, 96), SCENE)
    assert [s.name for s in specs] == ["front", "wrist", "side"]
    assert [(s.width, s.height) for s in specs] == [(128, 96), (128, 96), (320, 240)]
    assert specs[0].mount == "scene" and specs[1].mount == "site" and specs[1].parent == "tcp"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("front,ceiling", "unknown camera 'ceiling'; choose among front, overhead, side, wrist"),
        ("front,,side", "is not NAME or NAME@WIDTHxHEIGHT"),
        ("front@320", "is not NAME or NAME@WIDTHxHEIGHT"),
        ("front@0x240", "out of range"),
        ("front@99999x10", "out of range"),
        ("front,front@64x64", "named twice"),
    ],
)
def test_parse_refuses_bad_input_saying_why(text: str, message: str) -> None:
    with pytest.raises(CameraError, match=message.replace("(", r"\(")):
        parse_cameras(text, scene_cameras=SCENE)


def test_without_the_scene_list_any_name_is_a_scene_camera() -> None:
    (spec,) = parse_cameras("ceiling")
    assert spec.mount == "scene" and (spec.width, spec.height) == (256, 256)


def test_defaults_and_queue_specs() -> None:
    assert [c.name for c in default_cameras()] == ["front", "wrist"]
    specs = camera_specs(["front", "wrist"], 64, 48)
    assert all((s.width, s.height) == (64, 48) for s in specs)
    with pytest.raises(CameraError, match="no camera"):
        camera_specs([], 64, 48)


def test_a_mounted_camera_needs_its_parent() -> None:
    with pytest.raises(CameraError, match="needs the parent"):
        CameraSpec("x", mount="body")
    with pytest.raises(CameraError, match="mount"):
        CameraSpec("x", mount="ceiling")


def test_intrinsics_follow_the_vertical_field_of_view() -> None:
    k = intrinsics(320, 240, 90.0, 0.01, 10.0)
    assert k.fy == pytest.approx(120.0) and k.fx == k.fy and (k.cx, k.cy) == (160.0, 120.0)
    # a point at the top edge of the image lies at 45 degrees above the optical axis
    assert math.degrees(math.atan(k.cy / k.fy)) == pytest.approx(45.0)


def test_look_at_points_the_cameras_minus_z_at_the_target() -> None:
    eye, target = (1.0, 2.0, 3.0), (0.0, 0.0, 0.5)
    quat = look_at(eye, target)
    flat = np.empty(9)
    mujoco.mju_quat2Mat(flat, np.array(quat))
    mat = flat.reshape(3, 3)
    forward = np.subtract(target, eye)
    np.testing.assert_allclose(-mat[:, 2], forward / np.linalg.norm(forward), atol=1e-12)
    assert mat[2, 1] > 0  # the image's up points up in the world
    with pytest.raises(CameraError, match="parallel"):
        look_at((0, 0, 1), (0, 0, 0), up=(0, 0, 1))


def test_cameras_added_by_configuration() -> None:
    text = """{"cameras": [
        {"name": "corner", "pos": [1.2, 0.8, 0.9], "look_at": [0.45, 0.0, 0.0], "fovy": 60},
        {"name": "link", "mount": "body", "parent": "panda0_link7", "pos": [0, 0, 0.1], "quat": [1, 0, 0, 0]}
    ]}"""
    configured = camera_config(text)
    corner, link = configured["corner"], configured["link"]
    assert corner.mount == "world" and corner.fovy == 60 and corner.quat == look_at((1.2, 0.8, 0.9), (0.45, 0, 0))
    assert link.mount == "body" and link.parent == "panda0_link7" and link.pos == (0.0, 0.0, 0.1)
    specs = parse_cameras("front,corner@64x48,link", (32, 24), SCENE, configured)
    assert [s.name for s in specs] == ["front", "corner", "link"]
    assert (specs[1].width, specs[1].height, specs[1].mount) == (64, 48, "world")
    with pytest.raises(CameraError, match="choose among front, overhead, side, corner, link, wrist"):
        parse_cameras("attic", scene_cameras=SCENE, configured=configured)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("not json", "not valid"),
        ('{"cams": []}', "not valid"),
        ('{"cameras": [{"name": "x", "zoom": 2}]}', "not valid"),
        ('{"cameras": [{"name": "x", "mount": "scene"}]}', "mounted on a body"),
        ('{"cameras": [{"name": "x", "mount": "site"}]}', "needs the parent"),
    ],
)
def test_bad_camera_configuration_says_why(text: str, message: str) -> None:
    with pytest.raises(CameraError, match=message):
        camera_config(text)
