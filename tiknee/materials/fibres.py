"""Fibre-axis helpers for transversely isotropic parts."""

from __future__ import annotations

import numpy as np


def circumferential_fibres(points: np.ndarray, axis_point: np.ndarray, axis_dir: np.ndarray) -> np.ndarray:
    """Unit circumferential directions about an axis, one per point.

    Parameters
    ----------
    points : (n, 3) float, mm
        Where the fibre is wanted (element centroids, usually).
    axis_point, axis_dir : (3,) float
        A point on the axis and its direction (normalised here). The fibre is
        axis_dir x (p - axis_point), normalised: counter-clockwise seen from the axis tip.

    Returns
    -------
    (n, 3) float unit vectors. Raises ValueError for a point on the axis, where the
    circumferential direction is undefined.
    """
    d = np.asarray(axis_dir, float)
    d = d / np.linalg.norm(d)
    r = np.asarray(points, float) - np.asarray(axis_point, float)
    t = np.cross(d, r)
    n = np.linalg.norm(t, axis=1)
    bad = np.flatnonzero(n <= 1e-12 * max(1.0, float(np.abs(r).max(initial=0.0))))
    if bad.size:
        raise ValueError(f"circumferential_fibres: points {bad[:10].tolist()} lie on the axis; "
                         "expected points off the axis")
    return t / n[:, None]


def element_centroids(nodes: np.ndarray, conn: np.ndarray) -> np.ndarray:
    """Centroids (n_elem, 3) of elements with connectivity conn (n_elem, k)."""
    return nodes[conn].mean(axis=1)
