"""Planted bug: the lecture slide's misprint, N instead of O in the first term of T."""
import math

import numpy as np


def refract(d, n, n1, n2):
    eta = n1 / n2
    cos_i = -np.dot(d, n)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    if k < 0.0:
        return None
    return eta * n - (math.sqrt(k) - eta * cos_i) * n
