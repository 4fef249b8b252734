"""Closest-point projection of a point onto a triangle (Taichi and NumPy).

Ericson, Real-Time Collision Detection (2005), Sect. 5.1.5: the closest point is found by the
Voronoi region of the point (a vertex, an edge or the face), with barycentric coordinates.
"""

import numpy as np
import taichi as ti


@ti.func
def closest_on_triangle(p, a, b, c):
    """Closest point on triangle abc to p, as barycentric weights (wa, wb, wc) (3,)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = ab.dot(ap)
    d2 = ac.dot(ap)
    w = ti.Vector([1.0, 0.0, 0.0])
    done = False
    if d1 <= 0.0 and d2 <= 0.0:
        done = True
    bp = p - b
    d3 = ab.dot(bp)
    d4 = ac.dot(bp)
    if not done and d3 >= 0.0 and d4 <= d3:
        w = ti.Vector([0.0, 1.0, 0.0])
        done = True
    vc = d1 * d4 - d3 * d2
    if not done and vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        w = ti.Vector([1.0 - v, v, 0.0])
        done = True
    cp = p - c
    d5 = ab.dot(cp)
    d6 = ac.dot(cp)
    if not done and d6 >= 0.0 and d5 <= d6:
        w = ti.Vector([0.0, 0.0, 1.0])
        done = True
    vb = d5 * d2 - d1 * d6
    if not done and vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        v = d2 / (d2 - d6)
        w = ti.Vector([1.0 - v, 0.0, v])
        done = True
    va = d3 * d6 - d5 * d4
    if not done and va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        v = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        w = ti.Vector([0.0, 1.0 - v, v])
        done = True
    if not done:
        denom = 1.0 / (va + vb + vc)
        v = vb * denom
        t = vc * denom
        w = ti.Vector([1.0 - v - t, v, t])
    return w


def closest_on_triangle_np(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """NumPy twin for single points (used by tests and by tie set-up)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return np.array([1.0, 0, 0])
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return np.array([0, 1.0, 0])
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        v = d1 / (d1 - d3)
        return np.array([1 - v, v, 0])
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return np.array([0, 0, 1.0])
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        v = d2 / (d2 - d6)
        return np.array([1 - v, 0, v])
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        v = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return np.array([0, 1 - v, v])
    denom = 1.0 / (va + vb + vc)
    v, t = vb * denom, vc * denom
    return np.array([1 - v - t, v, t])


def triangles_of(surface) -> np.ndarray:
    """Master facets as triangles (n, 3): quads split along their 0-2 diagonal."""
    f = np.asarray(surface.facets)
    if f.shape[1] == 3:
        return f
    return np.concatenate([f[:, [0, 1, 2]], f[:, [0, 2, 3]]])


def boundary_flags(tris: np.ndarray) -> np.ndarray:
    """(n_tri, 3) int32 per triangle corner k: bit 1 if the edge opposite k is on the surface's free
    boundary (used by no other triangle), bit 2 if vertex k lies on a free-boundary edge."""
    tris = np.asarray(tris)
    opposite = np.stack([tris[:, [1, 2]], tris[:, [2, 0]], tris[:, [0, 1]]], axis=1)  # (n, 3, 2)
    keys = np.sort(opposite.reshape(-1, 2), axis=1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    free_edge = (counts[inverse.ravel()] == 1).reshape(-1, 3)
    free_vertex = np.zeros(int(tris.max(initial=-1)) + 1, bool)
    free_vertex[opposite[free_edge].ravel()] = True
    return (free_edge.astype(np.int32) | (2 * free_vertex[tris]).astype(np.int32)).astype(np.int32)
