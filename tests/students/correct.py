"""A correct student module: the six functions of docs/student_functions.md in plain numpy, as a student writes them."""

import math

import numpy as np


def reflect(d, n):
    return d - 2.0 * np.dot(d, n) * n


def refract(d, n, n1, n2):
    eta = n1 / n2
    cos_i = -np.dot(d, n)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    if k < 0.0:
        return None
    return eta * d - (math.sqrt(k) - eta * cos_i) * n


def intersect_sphere(o, d, c, r):
    oc = o - c
    b = np.dot(oc, d)
    disc = b * b - (np.dot(oc, oc) - r * r)
    if disc < 0.0:
        return None
    sq = math.sqrt(disc)
    for t in (-b - sq, -b + sq):
        if t > 0.0:
            return float(t)
    return None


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
    if u < -EDGE_EPS or u > 1.0 + EDGE_EPS:
        return None
    q = np.cross(s, e1)
    v = np.dot(d, q) / det
    if v < -EDGE_EPS or u + v > 1.0 + EDGE_EPS:
        return None
    t = np.dot(e2, q) / det
    if t <= 0.0:
        return None
    return float(t), float(u), float(v)


def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
    colour = ka * ambient
    n_dot_l = np.dot(n, l)
    if n_dot_l <= 0.0:
        return colour
    h = (l + v) / np.linalg.norm(l + v)
    return colour + light * (kd * n_dot_l + ks * max(0.0, np.dot(n, h)) ** ns)


def fresnel_dielectric(cos_i, n1, n2):
    sin_t2 = (n1 / n2) ** 2 * (1.0 - cos_i * cos_i)
    if sin_t2 >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin_t2)
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)
    return 0.5 * (rs * rs + rp * rp)
