"""Planted bug: intersect_sphere returns the larger root (the exit point)."""
import math

import numpy as np


def intersect_sphere(o, d, c, r):
    oc = o - c
    b = np.dot(oc, d)
    disc = b * b - (np.dot(oc, oc) - r * r)
    if disc < 0.0:
        return None
    t = -b + math.sqrt(disc)
    return float(t) if t > 0.0 else None
