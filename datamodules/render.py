"""Offscreen rendering of coloured meshes: colour, camera-space depth, instance ids, model-frame
coordinates (xyz maps) and per-instance masks, in OpenCV's pixel convention.

Two back ends behind one interface (``Renderer.render``):

- ``EGLRenderer``: OpenGL 3.3 through ``moderngl`` on a headless EGL context (Mesa llvmpipe on
  a CPU machine, the GPU driver elsewhere). Needs ``libegl1 libgl1``.
- ``NumpyRenderer``: a z-buffer rasterizer in NumPy, used when no EGL context can be created
  and as the reference in tests. Perspective-correct, same coverage rule.

Conventions: pixel ``(u, v)`` (column, row, integer) sees the ray through ``(u, v)`` of
``K`` (OpenCV); a pixel is covered by a triangle when that point lies inside it. Depth is the
camera-frame ``z`` in metres (0 = background); instance id ``i`` is the index of the mesh in
the call (``-1`` = background); ``xyz`` is the model-frame point (metres) seen at the pixel.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["Mesh", "RenderOutput", "Renderer", "EGLRenderer", "NumpyRenderer", "make_renderer", "full_masks"]


@dataclass
class Mesh:
    """A triangle mesh in its model frame.

    Attributes:
        vertices: ``(V, 3)`` metres.
        faces: ``(F, 3)`` vertex indices.
        colors: ``(V, 3)`` RGB in [0, 1] (vertex colours; shading is baked in by the caller).
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.colors = np.asarray(self.colors, dtype=np.float64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"Mesh.vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or (self.faces.size and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices))):
            raise ValueError(f"Mesh.faces must be (F, 3) indices into {len(self.vertices)} vertices")
        if self.colors.shape != self.vertices.shape:
            raise ValueError(f"Mesh.colors must be (V, 3) like the vertices, got {self.colors.shape}")


@dataclass
class RenderOutput:
    """``rgb (H, W, 3)`` [0, 1] float32; ``depth (H, W)`` metres float32, 0 = background;
    ``inst (H, W)`` int32 mesh index, -1 = background; ``xyz (H, W, 3)`` model-frame metres."""

    rgb: np.ndarray
    depth: np.ndarray
    inst: np.ndarray
    xyz: np.ndarray


def _check_call(meshes: Sequence[Mesh], poses: Sequence[tuple[np.ndarray, np.ndarray]], K: np.ndarray, size: tuple[int, int]) -> None:
    if len(meshes) != len(poses):
        raise ValueError(f"render: {len(meshes)} meshes but {len(poses)} poses")
    if np.asarray(K).shape != (3, 3):
        raise ValueError(f"render: K must be (3, 3), got {np.asarray(K).shape}")
    if len(size) != 2 or min(size) < 1:
        raise ValueError(f"render: size must be (width, height) > 0, got {size}")


def _near_far(meshes: Sequence[Mesh], poses: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float]:
    """Clip planes from the scene: just around the camera-frame z range of every vertex."""
    zs = [((m.vertices @ np.asarray(R).T) + np.asarray(t))[:, 2] for m, (R, t) in zip(meshes, poses) if len(m.vertices)]
    if not zs:
        return 0.01, 10.0
    z = np.concatenate(zs)
    far = max(float(z.max()) * 1.05 + 1e-3, 0.02)
    near = max(min(float(z.min()) * 0.95, far * 0.5), 1e-3)
    return near, far


class Renderer(abc.ABC):
    """Interface: ``render(meshes, poses, K, size) -> RenderOutput``; ``poses[i] = (R, t)``
    model-to-camera (``t`` metres); ``size = (width, height)``."""

    name = "base"

    @abc.abstractmethod
    def render(self, meshes: Sequence[Mesh], poses: Sequence[tuple[np.ndarray, np.ndarray]], K: np.ndarray, size: tuple[int, int]) -> RenderOutput:
        """Render ``meshes`` at ``poses`` with intrinsics ``K`` into a ``size`` image."""


class NumpyRenderer(Renderer):
    """Reference z-buffer rasterizer (one triangle at a time over its pixel bounding box)."""

    name = "numpy"

    def render(self, meshes, poses, K, size):
        _check_call(meshes, poses, K, size)
        W, H = int(size[0]), int(size[1])
        K = np.asarray(K, dtype=np.float64)
        near, _ = _near_far(meshes, poses)
        zbuf = np.full((H, W), np.inf)
        rgb = np.zeros((H, W, 3))
        xyz = np.zeros((H, W, 3))
        inst = np.full((H, W), -1, dtype=np.int32)
        for mi, (mesh, (R, t)) in enumerate(zip(meshes, poses)):
            Xc = mesh.vertices @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64)
            z = Xc[:, 2]
            uv = np.stack((K[0, 0] * Xc[:, 0] / z + K[0, 1] * Xc[:, 1] / z + K[0, 2], K[1, 1] * Xc[:, 1] / z + K[1, 2]), -1)
            for f in mesh.faces:
                if (z[f] <= near).any():  # clipped by the near plane (as in GL, which would clip it)
                    continue
                p = uv[f]
                lo = np.maximum(np.ceil(p.min(0)), 0).astype(int)
                hi = np.minimum(np.floor(p.max(0)), [W - 1, H - 1]).astype(int)
                if (hi < lo).any():
                    continue
                us, vs = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
                a, b, c = p
                area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
                if abs(area) < 1e-12:
                    continue
                w0 = ((b[0] - us) * (c[1] - vs) - (b[1] - vs) * (c[0] - us)) / area
                w1 = ((c[0] - us) * (a[1] - vs) - (c[1] - vs) * (a[0] - us)) / area
                w2 = 1.0 - w0 - w1
                inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
                if not inside.any():
                    continue
                # perspective-correct barycentrics
                iz = w0 / z[f[0]] + w1 / z[f[1]] + w2 / z[f[2]]
                zz = 1.0 / iz
                b0, b1, b2 = w0 / z[f[0]] * zz, w1 / z[f[1]] * zz, w2 / z[f[2]] * zz
                vv, uu = vs[inside], us[inside]
                zi = zz[inside]
                closer = zi < zbuf[vv, uu]
                if not closer.any():
                    continue
                vv, uu, zi = vv[closer], uu[closer], zi[closer]
                bb = np.stack((b0[inside][closer], b1[inside][closer], b2[inside][closer]), -1)
                zbuf[vv, uu] = zi
                rgb[vv, uu] = bb @ mesh.colors[f]
                xyz[vv, uu] = bb @ mesh.vertices[f]
                inst[vv, uu] = mi
        depth = np.where(np.isfinite(zbuf), zbuf, 0.0)
        return RenderOutput(rgb.astype(np.float32), depth.astype(np.float32), inst, xyz.astype(np.float32))


_VERT = """
#version 330
uniform mat4 mvp;
uniform mat4 mv;
in vec3 in_pos;
in vec3 in_color;
out vec3 v_color;
out vec3 v_model;
out float v_z;
void main() {
    vec4 pc = mv * vec4(in_pos, 1.0);
    v_z = pc.z;
    v_color = in_color;
    v_model = in_pos;
    gl_Position = mvp * vec4(in_pos, 1.0);
}
"""

_FRAG = """
#version 330
uniform float inst_id;
in vec3 v_color;
in vec3 v_model;
in float v_z;
layout(location = 0) out vec4 out_color;
layout(location = 1) out vec4 out_geom;
void main() {
    out_color = vec4(v_color, inst_id);
    out_geom = vec4(v_z, v_model);
}
"""


def _gl_projection(K: np.ndarray, W: int, H: int, near: float, far: float) -> np.ndarray:
    """OpenGL projection of OpenCV intrinsics for a camera looking down +z with y down.

    Camera coordinates are used as they are (x right, y down, z forward); the clip-space y is
    flipped so that image row 0 ends up in framebuffer row 0 (read back without a flip), and
    pixel centres (i + 0.5 in window coordinates) map to integer OpenCV coordinates ``u = i``.
    """
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    P = np.zeros((4, 4))
    # x_ndc = 2 (u + 0.5) / W - 1 with u = (fx x + s y) / z + cx
    P[0, 0] = 2 * fx / W
    P[0, 1] = 2 * s / W
    P[0, 2] = 2 * (cx + 0.5) / W - 1
    # y_ndc = 2 (v + 0.5) / H - 1 (window row v from the bottom = image row v, read back as is)
    P[1, 1] = 2 * fy / H
    P[1, 2] = 2 * (cy + 0.5) / H - 1
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


class EGLRenderer(Renderer):
    """moderngl on a headless EGL context; one pass writes colour, depth, id and xyz."""

    name = "egl"

    def __init__(self) -> None:
        import moderngl

        self._mgl = moderngl
        self.ctx = moderngl.create_standalone_context(backend="egl")
        self.prog = self.ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG)
        self._fbos: dict[tuple[int, int], object] = {}  # one framebuffer per image size, kept (a GL object is not freed by Python's GC)

    def _framebuffer(self, W: int, H: int):
        """The framebuffer of a ``W x H`` image, made on the first render of that size and kept:
        callers alternate sizes (the synth generator's images and its silhouettes on a canvas 3x
        as large), and remaking one per switch without releasing the last leaked ~30 MB each."""
        if (W, H) not in self._fbos:
            color = self.ctx.texture((W, H), 4, dtype="f4")
            geom = self.ctx.texture((W, H), 4, dtype="f4")
            self._fbos[(W, H)] = self.ctx.framebuffer(color_attachments=[color, geom], depth_attachment=self.ctx.depth_renderbuffer((W, H)))
        return self._fbos[(W, H)]

    def render(self, meshes, poses, K, size):
        _check_call(meshes, poses, K, size)
        W, H = int(size[0]), int(size[1])
        near, far = _near_far(meshes, poses)
        P = _gl_projection(np.asarray(K, dtype=np.float64), W, H, near, far)
        fbo = self._framebuffer(W, H)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, -1.0, depth=1.0)
        self.ctx.enable(self._mgl.DEPTH_TEST)
        self.ctx.disable(self._mgl.CULL_FACE)
        for mi, (mesh, (R, t)) in enumerate(zip(meshes, poses)):
            if not len(mesh.faces):
                continue
            mv = np.eye(4)
            mv[:3, :3], mv[:3, 3] = R, t
            self.prog["mv"].write((mv.T).astype("f4").tobytes())
            self.prog["mvp"].write(((P @ mv).T).astype("f4").tobytes())
            self.prog["inst_id"].value = float(mi)
            data = np.hstack((mesh.vertices, mesh.colors)).astype("f4")
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(mesh.faces.astype("i4").tobytes())
            vao = self.ctx.vertex_array(self.prog, [(vbo, "3f 3f", "in_pos", "in_color")], index_buffer=ibo)
            vao.render(self._mgl.TRIANGLES)
            vao.release()
            vbo.release()
            ibo.release()
        self.ctx.finish()
        col = np.frombuffer(fbo.read(components=4, attachment=0, dtype="f4"), dtype=np.float32).reshape(H, W, 4)
        geo = np.frombuffer(fbo.read(components=4, attachment=1, dtype="f4"), dtype=np.float32).reshape(H, W, 4)
        inst = np.rint(col[..., 3]).astype(np.int32)
        bg = inst < 0
        inst[bg] = -1
        rgb = np.where(bg[..., None], 0.0, col[..., :3]).astype(np.float32)
        depth = np.where(bg, 0.0, geo[..., 0]).astype(np.float32)
        xyz = np.where(bg[..., None], 0.0, geo[..., 1:]).astype(np.float32)
        return RenderOutput(rgb, depth, inst, xyz)


_DEFAULT: Renderer | None = None


def make_renderer(backend: str = "auto") -> Renderer:
    """``"egl"``, ``"numpy"`` or ``"auto"`` (EGL if a context can be created, else NumPy with a
    one-line warning). The auto choice is made once per process."""
    global _DEFAULT
    if backend == "numpy":
        return NumpyRenderer()
    if backend == "egl":
        return EGLRenderer()
    if backend != "auto":
        raise ValueError(f"renderer backend must be 'auto', 'egl' or 'numpy', got {backend!r}")
    if _DEFAULT is None:
        try:
            _DEFAULT = EGLRenderer()
        except Exception as e:  # no moderngl, no libEGL, no device: fall back
            log.warning("no EGL context (%s: %s); using the NumPy rasterizer (slower)", type(e).__name__, str(e).splitlines()[0] if str(e) else "")
            _DEFAULT = NumpyRenderer()
    return _DEFAULT


def full_masks(renderer: Renderer, meshes: Sequence[Mesh], poses, K, size) -> np.ndarray:
    """``(n, H, W)`` bool: each instance rendered alone (its full, unoccluded mask)."""
    return np.stack([renderer.render([m], [p], K, size).inst == 0 for m, p in zip(meshes, poses)]) if meshes else np.zeros((0, size[1], size[0]), bool)
