"""Planted bug: strict inequalities (0 < u, 0 < v, u + v < 1): rays through edges and vertices leak."""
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
    if not (u > 0.0 and v > 0.0 and u + v < 1.0):
        return None
    t = np.dot(e2, q) / det
    if t <= 0.0:
        return None
    return float(t), float(u), float(v)
