"""Rendering of replayed frames: render presets, and one renderer per image size giving RGB, metric depth and
segmentation of any camera pose.

Why not ``mujoco.Renderer.render`` three times: one ``mjr_render`` pass fills both the colour and the depth
buffer, so RGB and depth are read back together (``mjr_readPixels`` on the renderer's context), half the cost of
a colour pass plus a depth pass. Segmentation needs its own pass (geom ids drawn as colours), only when asked.
A multisampled buffer (the "high" preset) resolves colour well but not depth, and would blend geom ids along
edges: the pipeline then reads depth and segmentation from a second renderer without multisampling.

Camera convention: ``update_scene`` is called with the free camera (so the scene's geoms and lights are updated
as usual), then both eyes of the scene's GL camera are overwritten with the pose to render (position, forward
= the camera's -z axis, up = its +y axis) and the frustum of the camera's vertical fovy, and the headlight is
moved with them (update_scene put it at the free camera). Fixed scene cameras go
the same way, from the model's own camera poses, so every camera takes one code path (and the same jitter).

Depth is z-depth along the optical axis in metres (what a depth camera reports), linearised from the reverse-Z
depth buffer with the model's near and far planes; 0 where nothing was hit (the far plane).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from vrx_replay.episode import Float32, Float64, Int32, UInt8
from vrx_replay.errors import ReplayError

_FLAG = mujoco.mjtRndFlag


@dataclass(frozen=True)
class RenderPreset:
    """Render settings for one use. On the CPU (Mesa llvmpipe) shadows and multisampling cost about 10x."""

    name: str
    shadows: bool
    reflections: bool
    skybox: bool
    offsamples: int  # multisampling of the offscreen buffer
    shadowsize: int


PRESETS = {
    "fast": RenderPreset("fast", shadows=False, reflections=False, skybox=False, offsamples=0, shadowsize=0),
    "high": RenderPreset("high", shadows=True, reflections=True, skybox=True, offsamples=4, shadowsize=4096),
}


def preset(name: str) -> RenderPreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ReplayError(f"unknown render quality {name!r}; choose {' or '.join(PRESETS)}") from None


def render_model(model: mujoco.MjModel, quality: RenderPreset, max_size: tuple[int, int]) -> mujoco.MjModel:
    """A copy of the model with the preset's visual settings and an offscreen buffer of at least max_size:
    visual settings only, so kinematics (and every recorded state) are untouched."""
    out = copy.copy(model)
    out.vis.quality.offsamples = quality.offsamples
    out.vis.quality.shadowsize = quality.shadowsize
    out.vis.global_.offwidth = max(int(out.vis.global_.offwidth), max_size[0])
    out.vis.global_.offheight = max(int(out.vis.global_.offheight), max_size[1])
    return out


def clip_planes(model: mujoco.MjModel) -> tuple[float, float]:
    """Near and far clipping distances in metres, as MuJoCo derives them (relative to the model's extent)."""
    extent = float(model.stat.extent)
    return float(model.vis.map.znear) * extent, float(model.vis.map.zfar) * extent


@dataclass
class Images:
    rgb: UInt8 | None = None
    depth: Float32 | None = None
    segmentation: Int32 | None = None


class FrameRenderer:
    """Renders poses of one image size from one model; reuse it for every frame and camera of that size."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, quality: RenderPreset) -> None:
        self.model = model
        self.width, self.height = width, height
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        self._free = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, self._free)
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0  # sites are bookkeeping (the TCP marker), not part of what a camera sees
        scene = self._renderer.scene
        scene.flags[_FLAG.mjRND_SHADOW] = quality.shadows
        scene.flags[_FLAG.mjRND_REFLECTION] = quality.reflections
        scene.flags[_FLAG.mjRND_SKYBOX] = quality.skybox
        self._near, self._far = clip_planes(model)
        # The inverse of the reverse-Z projection (what mujoco.Renderer does, in float32 constants like glFrustum).
        znear, zfar = np.float32(self._near), np.float32(self._far)
        c = -(zfar + znear) / (zfar - znear)
        d = -(np.float32(2) * zfar * znear) / (zfar - znear)
        self._c = float(np.float32(-0.5) * c - np.float32(0.5))
        self._d = float(np.float32(-0.5) * d)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._zbuf = np.empty((height, width), dtype=np.float32)

    @property
    def context(self) -> mujoco.MjrContext:
        ctx = self._renderer._mjr_context  # the bare renderer keeps its context private; we render through it
        if ctx is None:
            raise ReplayError("the renderer was closed")
        return ctx

    def _make_current(self) -> None:
        gl = self._renderer._gl_context
        if gl is not None:
            gl.make_current()

    def set_scene(self, data: mujoco.MjData, pos: Float64, mat: Float64, fovy_deg: float) -> None:
        """Update the scene from data and point its GL camera at (pos, mat) with this vertical fovy."""
        self._renderer.update_scene(data, camera=self._free, scene_option=self._option)
        forward = -mat[:, 2]
        up = mat[:, 1]
        half = self._near * math.tan(math.radians(fovy_deg) / 2.0)
        for eye in self._renderer.scene.camera:
            eye.pos[:] = pos
            eye.forward[:] = forward
            eye.up[:] = up
            eye.frustum_near = self._near
            eye.frustum_far = self._far
            eye.frustum_top = half
            eye.frustum_bottom = -half
            eye.frustum_center = 0.0
            eye.frustum_width = 0.0  # from the aspect ratio
            eye.orthographic = 0
        # The headlight follows the camera: update_scene placed it at the free camera, move it with the view.
        scene = self._renderer.scene
        for i in range(scene.nlight):
            light = scene.lights[i]
            if light.headlight:
                light.pos[:] = pos
                light.dir[:] = forward

    def render(self, rgb: bool = True, depth: bool = True, segmentation: bool = False) -> Images:
        """Render the scene set by set_scene; images are top row first (flipped from GL's bottom-up). Depth is
        read from the colour pass (so transparent geoms, which write no depth there, do not occlude)."""
        out = Images()
        ctx = self.context
        self._make_current()
        if rgb or depth:
            mujoco.mjr_render(self._rect, self._renderer.scene, ctx)
            mujoco.mjr_readPixels(self._rgb if rgb else None, self._zbuf if depth else None, self._rect, ctx)
            if rgb:
                out.rgb = np.flipud(self._rgb).copy()
            if depth:
                out.depth = self._linear_depth(np.flipud(self._zbuf))
        if segmentation:
            out.segmentation = self._segmentation()
        return out

    def _linear_depth(self, zbuf: Float32) -> Float32:
        hit = zbuf > 0.0  # reverse Z with zero at the far plane: 0 is nothing hit
        metric = self._d / (zbuf.astype(np.float64) + self._c)
        return np.where(hit, metric, 0.0).astype(np.float32)

    def _segmentation(self) -> Int32:
        scene, ctx = self._renderer.scene, self.context
        saved = scene.flags.copy()
        try:
            scene.flags[_FLAG.mjRND_SEGMENT] = True
            scene.flags[_FLAG.mjRND_IDCOLOR] = True
            mujoco.mjr_render(self._rect, scene, ctx)
            mujoco.mjr_readPixels(self._rgb, None, self._rect, ctx)
        finally:
            np.copyto(scene.flags, saved)
        ids = self._rgb.astype(np.int32)
        segid = np.flipud(ids[..., 0] + (ids[..., 1] << 8) + (ids[..., 2] << 16))
        # segid 0 is the background; geom k of the scene is drawn as segid k + 1 (segids are per scene geom).
        table = np.full(scene.ngeom + 2, -1, dtype=np.int32)
        for i in range(scene.ngeom):
            geom = scene.geoms[i]
            if geom.segid >= 0 and geom.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                table[geom.segid + 1] = geom.objid
        return table[np.clip(segid, 0, table.shape[0] - 1)]

    def close(self) -> None:
        self._renderer.close()


def rotation_about(axis: Float64, angle: float) -> Float64:
    quat = np.empty(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, dtype=np.float64), angle)
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)
