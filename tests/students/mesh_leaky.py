"""Planted bug: a textbook Möller–Trumbore mesh path with exact bounds (0 ≤ u, 0 ≤ v, u + v ≤ 1):
rounding puts a ray through a shared vertex or edge just outside every face around it, and it
leaks out of a closed mesh."""

import numpy as np

EDGE_EPS = 0.0  # the textbook test: exact bounds, so rounding opens gaps at shared vertices


def intersect_mesh(o, d, vertices, faces):
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-300
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - v0
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= -EDGE_EPS) & (v >= -EDGE_EPS) & (u + v <= 1 + EDGE_EPS) & (t > 0)
    if not hit.any():
        return None
    face = int(np.argmin(np.where(hit, t, np.inf)))
    return float(t[face]), face, float(u[face]), float(v[face])



def intersect_triangle(o, d, v0, v1, v2):
    """The same textbook test on one triangle: (t, u, v) or None."""
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = np.dot(e1, p)
    if abs(det) < 1e-14:
        return None
    s = o - v0
    u = np.dot(s, p) / det
    if u < 0.0 or u > 1.0:
        return None
    q = np.cross(s, e1)
    v = np.dot(d, q) / det
    if v < 0.0 or u + v > 1.0:
        return None
    t = np.dot(e2, q) / det
    return (float(t), float(u), float(v)) if t > 0.0 else None
