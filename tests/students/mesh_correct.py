"""A correct mesh path for `intersect_mesh`: Möller–Trumbore on every face at once (numpy), the
barycentric bounds widened by 1e-9 so that a ray through a shared edge or vertex is never lost to
rounding on both sides, and the closest hit with t > 0."""

import numpy as np

EDGE_EPS = 1e-9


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
