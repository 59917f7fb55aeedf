"""Procedural objects of the built-in synthetic BOP dataset.

Each object is a distinct trimesh compound of 5-15 cm (LM-O-sized), centred on its bounding
box, finely subdivided and vertex-coloured with a high-frequency pattern, so colour alone
localises a surface point. The pattern respects the object's symmetries (a symmetric object
looks the same under its symmetry transforms, as in BOP):

=====  ========  ==========================================  ==========================
 id    name      shape                                        symmetry
=====  ========  ==========================================  ==========================
 1     drill     box body + handle + chuck cylinder           none
 2     bracket   L of two boxes + a knob                      none
 3     brick     box with three distinct side lengths         discrete (180 deg about x, y, z)
 4     cone      cone                                         continuous (about z)
 5     mug       cylinder + handle                            none
 6     duck      capsule body + sphere head + beak            none
=====  ========  ==========================================  ==========================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

__all__ = ["SynthObject", "OBJECT_NAMES", "make_objects", "models_info_entry"]

OBJECT_NAMES = ["drill", "bracket", "brick", "cone", "mug", "duck"]


@dataclass
class SynthObject:
    """One object: its coloured mesh (metres, model frame) and BOP symmetry annotations.

    Attributes:
        symmetries_discrete: ``(S, 4, 4)`` model-frame transforms (translation in metres), the
            identity excluded, as in ``models_info.json``.
        symmetries_continuous: ``[{"axis": (3,), "offset": (3,) metres}]``.
    """

    obj_id: int
    name: str
    mesh: trimesh.Trimesh
    symmetries_discrete: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    symmetries_continuous: list[dict] = field(default_factory=list)


def _box(extents, at=(0, 0, 0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(at)
    return m


def _cyl(radius, height, at=(0, 0, 0), axis="z") -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    elif axis == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    m.apply_translation(at)
    return m


def _shape(name: str) -> trimesh.Trimesh:
    if name == "drill":
        parts = [_box((0.045, 0.12, 0.05)), _box((0.035, 0.04, 0.08), at=(0, -0.035, -0.06)), _cyl(0.012, 0.04, at=(0, 0.08, 0.0), axis="y")]
    elif name == "bracket":
        parts = [_box((0.11, 0.035, 0.02)), _box((0.025, 0.035, 0.075), at=(0.0425, 0, 0.0375)), trimesh.creation.icosphere(2, 0.012).apply_translation((-0.045, 0, 0.018))]
    elif name == "brick":
        parts = [_box((0.10, 0.064, 0.04))]
    elif name == "cone":
        parts = [trimesh.creation.cone(radius=0.04, height=0.09, sections=48)]
    elif name == "mug":
        parts = [_cyl(0.035, 0.09), _box((0.03, 0.012, 0.06), at=(0.045, 0, 0.0)), _box((0.012, 0.012, 0.06), at=(0.055, 0, 0.0))]
    elif name == "duck":
        body = trimesh.creation.capsule(height=0.06, radius=0.03, count=[24, 24])
        body.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        parts = [body, trimesh.creation.icosphere(2, 0.022).apply_translation((0.04, 0, 0.04)), _box((0.025, 0.012, 0.008), at=(0.068, 0, 0.04))]
    else:
        raise ValueError(f"unknown synthetic object {name!r}; known: {OBJECT_NAMES}")
    mesh = trimesh.util.concatenate(parts)
    mesh.apply_translation(-mesh.bounds.mean(0))  # centred on the bounding box, as BOP models
    return mesh


def _subdivide(mesh: trimesh.Trimesh, max_edge: float) -> trimesh.Trimesh:
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge, max_iter=12)
    return trimesh.Trimesh(v, f, process=False)


def _pattern(p: np.ndarray, base: np.ndarray, freq: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """High-frequency stripes: ``base * (0.45 + 0.55 * |sin(freq . p + phase)|)`` per channel."""
    return np.clip(base[None] * (0.45 + 0.55 * np.abs(np.sin(p @ freq.T + phase[None]))), 0.0, 1.0)


def _symmetries(name: str) -> tuple[np.ndarray, list[dict]]:
    if name == "brick":
        Ts = []
        for axis in np.eye(3):
            T = np.eye(4)
            T[:3, :3] = 2 * np.outer(axis, axis) - np.eye(3)  # 180 deg about the axis
            Ts.append(T)
        return np.stack(Ts), []
    if name == "cone":
        return np.zeros((0, 4, 4)), [{"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)}]
    return np.zeros((0, 4, 4)), []


def make_objects(num_objects: int = 5, max_edge: float = 0.006, seed: int = 0) -> list[SynthObject]:
    """The first ``num_objects`` (1-6) objects, coloured deterministically from ``seed``."""
    if not 1 <= num_objects <= len(OBJECT_NAMES):
        raise ValueError(f"synth num_objects must be in [1, {len(OBJECT_NAMES)}], got {num_objects}")
    rng = np.random.default_rng(seed)
    out = []
    for i, name in enumerate(OBJECT_NAMES[:num_objects]):
        mesh = _subdivide(_shape(name), max_edge)
        base = rng.uniform(0.35, 1.0, 3)
        base[i % 3] = 1.0  # distinct dominant hues
        freq = rng.normal(0.0, 1.0, (3, 3))
        freq = freq / np.linalg.norm(freq, axis=1, keepdims=True) * rng.uniform(90.0, 160.0, (3, 1))  # rad/m: 4-7 cm periods
        phase = rng.uniform(0, np.pi, 3)
        p = mesh.vertices
        if name == "brick":  # invariant to the 180-degree flips: a function of |x|, |y|, |z|
            p = np.abs(p)
        elif name == "cone":  # invariant to rotations about z: a function of z and the radius
            p = np.stack((np.linalg.norm(p[:, :2], axis=1), np.zeros(len(p)), p[:, 2]), -1)
        colors = _pattern(p, base, freq, phase)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate((np.rint(colors * 255), np.full((len(p), 1), 255)), 1).astype(np.uint8))
        disc, cont = _symmetries(name)
        out.append(SynthObject(obj_id=i + 1, name=name, mesh=mesh, symmetries_discrete=disc, symmetries_continuous=cont))
    return out


def models_info_entry(obj: SynthObject) -> dict:
    """The object's ``models_info.json`` entry (metres; ``bop_io.save_models_info`` writes mm)."""
    v = obj.mesh.vertices
    hull = obj.mesh.convex_hull.vertices
    d = np.sqrt(((hull[:, None] - hull[None]) ** 2).sum(-1)).max()
    lo, hi = v.min(0), v.max(0)
    return {
        "diameter": float(d),
        "min": lo,
        "extents": hi - lo,
        "symmetries_discrete": obj.symmetries_discrete,
        "symmetries_continuous": obj.symmetries_continuous,
    }
