"""A recognisable LCAC-like hovercraft as triangle meshes (numpy vertices/faces), body frame:
x forward, y to port, z up, origin at the centre of the craft on the water, metres.

Parts: the skirt (a flared rounded-rectangle ring), the deck, the two side structures, the
cabin (forward, starboard), and two ducted propellers with their rudders at the stern.
``hovercraft_parts()`` -> {part: (vertices (N, 3) float32, faces (M, 3) uint32, rgb)}.
"""
from __future__ import annotations

import numpy as np

LENGTH, BEAM = 26.8, 14.3           # m, LCAC on cushion (shared/reference/lcac.md)


def _rounded_rect(length: float, beam: float, radius: float, n_corner: int = 8) -> np.ndarray:
    """Outline (K, 2), counter-clockwise seen from above."""
    hx, hy = length / 2 - radius, beam / 2 - radius
    pts = []
    for cx, cy, a0 in ((hx, hy, 0.0), (-hx, hy, 0.5 * np.pi), (-hx, -hy, np.pi), (hx, -hy, 1.5 * np.pi)):
        for a in np.linspace(a0, a0 + 0.5 * np.pi, n_corner):
            pts.append((cx + radius * np.cos(a), cy + radius * np.sin(a)))
    return np.array(pts)


def prism(outline: np.ndarray, z0: float, z1: float, shrink_top: float = 1.0, cap_bottom: bool = True):
    """Extrude a convex outline (K, 2) from z0 to z1 (the top scaled by shrink_top about the
    outline's centre): side walls and caps, outward-facing triangles."""
    k = len(outline)
    c = outline.mean(axis=0)
    top = c + (outline - c) * shrink_top
    v = np.vstack([np.column_stack([outline, np.full(k, z0)]), np.column_stack([top, np.full(k, z1)]),
                   [[c[0], c[1], z0], [c[0], c[1], z1]]])
    f = []
    for i in range(k):
        j = (i + 1) % k
        f += [(i, j, k + j), (i, k + j, k + i)]
        f.append((2 * k + 1, k + i, k + j))            # top cap
        if cap_bottom:
            f.append((2 * k, j, i))                     # bottom cap
    return v.astype(np.float32), np.array(f, dtype=np.uint32)


def box(cx, cy, cz, lx, ly, lz):
    x0, x1, y0, y1 = cx - lx / 2, cx + lx / 2, cy - ly / 2, cy + ly / 2
    return prism(np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]), cz - lz / 2, cz + lz / 2)


def duct(cx, cy, cz, radius, length, thickness=0.35, n=24):
    """A ring duct with its axis along x: outer and inner cylinders joined at both ends."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rings = []
    for x in (cx - length / 2, cx + length / 2):
        for r in (radius + thickness, radius):
            rings.append(np.column_stack([np.full(n, x), cy + r * np.cos(a), cz + r * np.sin(a)]))
    v = np.vstack(rings)               # 0: back outer, 1: back inner, 2: front outer, 3: front inner
    f = []
    for i in range(n):
        j = (i + 1) % n
        bo, bi, fo, fi = 0, n, 2 * n, 3 * n
        f += [(bo + i, fo + i, fo + j), (bo + i, fo + j, bo + j)]      # outer wall
        f += [(bi + i, bi + j, fi + j), (bi + i, fi + j, fi + i)]      # inner wall
        f += [(bo + i, bo + j, bi + j), (bo + i, bi + j, bi + i)]      # back rim
        f += [(fo + i, fi + i, fi + j), (fo + i, fi + j, fo + j)]      # front rim
    return v.astype(np.float32), np.array(f, dtype=np.uint32)


def merge(*meshes):
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.vstack(vs).astype(np.float32), np.vstack(fs).astype(np.uint32)


def hovercraft_parts() -> dict:
    L, B = LENGTH, BEAM
    skirt = prism(_rounded_rect(L, B, 3.0), 0.0, 1.6, shrink_top=0.94)
    deck = prism(_rounded_rect(L - 2.0, B - 1.6, 2.0), 1.6, 2.2)
    sides = merge(box(0.0, B / 2 - 1.9, 3.4, L - 6.0, 2.4, 2.4),
                  box(0.0, -(B / 2 - 1.9), 3.4, L - 6.0, 2.4, 2.4))
    cabin = merge(box(6.5, -(B / 2 - 1.9), 6.0, 3.6, 2.6, 2.8),       # starboard forward
                  box(6.5, B / 2 - 1.9, 5.1, 2.4, 2.2, 1.0))
    props = merge(duct(-L / 2 + 2.6, 3.6, 5.4, 2.3, 1.8), duct(-L / 2 + 2.6, -3.6, 5.4, 2.3, 1.8),
                  box(-L / 2 + 1.1, 3.6, 5.4, 0.9, 0.25, 4.0), box(-L / 2 + 1.1, -3.6, 5.4, 0.9, 0.25, 4.0))
    return {"skirt": (*skirt, (40, 40, 46)), "deck": (*deck, (176, 170, 150)),
            "sides": (*sides, (120, 124, 110)), "cabin": (*cabin, (235, 235, 228)),
            "propellers": (*props, (230, 110, 30))}
