"""Planted bug: refract never reports total internal reflection (the radicand is clamped to 0)."""
import math

import numpy as np


def refract(d, n, n1, n2):
    eta = n1 / n2
    cos_i = -np.dot(d, n)
    k = max(0.0, 1.0 - eta * eta * (1.0 - cos_i * cos_i))
    t = eta * d - (math.sqrt(k) - eta * cos_i) * n
    return t / np.linalg.norm(t)
