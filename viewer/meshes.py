"""Unit meshes the viewer scales into MuJoCo's primitives: box, cylinder and sphere.

Each mesh is centred on the origin with MuJoCo's conventions, so a geom's size becomes a
per-axis scale: the box spans [-1, 1]³ (scale = half-extents), the cylinder has radius 1 and
half-height 1 along z (scale = radius, radius, half-height), the sphere has radius 1.
Vertices are (V, 3) float32 in [m] before scaling, faces (F, 3) uint32, counter-clockwise
seen from outside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray
    faces: np.ndarray


def unit_box() -> Mesh:
    """A cube with four vertices per face, so each face shades flat."""
    vertices: list[np.ndarray] = []
    faces: list[tuple[int, int, int]] = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            u, v = (axis + 1) % 3, (axis + 2) % 3
            base = len(vertices)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                corner = np.zeros(3)
                corner[axis], corner[u], corner[v] = sign, a, b
                vertices.append(corner)
            quad = [(0, 1, 2), (0, 2, 3)] if sign > 0 else [(0, 2, 1), (0, 3, 2)]
            faces.extend([(base + i, base + j, base + k) for i, j, k in quad])
    return Mesh(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))


def unit_cylinder(segments: int = 24) -> Mesh:
    """A closed cylinder along z; side and caps have their own vertices (sharp rims)."""
    angle = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    top = np.column_stack([ring, np.ones(segments)])
    bottom = np.column_stack([ring, -np.ones(segments)])
    side = np.concatenate([bottom, top])
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [(i, j, segments + j), (i, segments + j, segments + i)]
    vertices = [side]
    for z, flip in ((1.0, False), (-1.0, True)):
        base = sum(len(v) for v in vertices)
        cap = np.concatenate([[[0.0, 0.0, z]], np.column_stack([ring, np.full(segments, z)])])
        vertices.append(cap)
        for i in range(segments):
            a, b = base + 1 + i, base + 1 + (i + 1) % segments
            faces.append((base, b, a) if flip else (base, a, b))
    return Mesh(np.concatenate(vertices).astype(np.float32), np.asarray(faces, np.uint32))


def unit_sphere(rings: int = 10, segments: int = 16) -> Mesh:
    """A UV sphere of radius 1."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    vertices = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    faces = []
    for r in range(rings):
        for s in range(segments):
            a = r * segments + s
            b = r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            if r > 0:
                faces.append((a, c, b))
            if r < rings - 1:
                faces.append((b, c, d))
    return Mesh(vertices.reshape(-1, 3).astype(np.float32), np.asarray(faces, np.uint32))
