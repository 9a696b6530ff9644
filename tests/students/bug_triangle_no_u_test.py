"""Planted bug (issue 31): intersect_triangle never tests u ≥ 0, so it reports hits outside the triangle
across the edge V0–V2 (u < 0, v ≥ 0, u + v ≤ 1)."""

import numpy as np


def intersect_triangle(o, d, v0, v1, v2):
    # Möller–Trumbore; the barycentric bounds are widened by EDGE_EPS so that a ray through a shared
    # edge or vertex of a mesh is not lost to rounding on both sides (plain 0 ≤ u leaks at vertices)
    EDGE_EPS = 1e-12
    e1, e2 = v1 - v0, v2 - v0
    if np.dot(np.cross(e1, e2), np.cross(e1, e2)) == 0.0:
        return None
    p = np.cross(d, e2)
    det = np.dot(e1, p)
    if abs(det) < 1e-14:
        return None
    s = o - v0
    u = np.dot(s, p) / det
    if u > 1.0 + EDGE_EPS:
        return None
    q = np.cross(s, e1)
    v = np.dot(d, q) / det
    if v < -EDGE_EPS or u + v > 1.0 + EDGE_EPS:
        return None
    t = np.dot(e2, q) / det
    if t <= 0.0:
        return None
    return float(t), float(u), float(v)
