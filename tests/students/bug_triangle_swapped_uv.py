"""Planted bug: intersect_triangle returns (t, v, u): u and v swapped."""
import numpy as np


def intersect_triangle(o, d, v0, v1, v2):
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = np.dot(e1, p)
    if abs(det) < 1e-14:
        return None
    s = o - v0
    u = np.dot(s, p) / det
    q = np.cross(s, e1)
    v = np.dot(d, q) / det
    if u < -1e-12 or v < -1e-12 or u + v > 1.0 + 1e-12:
        return None
    t = np.dot(e2, q) / det
    if t <= 0.0:
        return None
    return float(t), float(v), float(u)
