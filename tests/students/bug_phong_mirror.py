"""Planted bug: Phong's (R·V)^ns with the mirror direction instead of the lecture's halfway (N·H)^ns."""
import numpy as np


def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
    colour = ka * ambient
    n_dot_l = np.dot(n, l)
    if n_dot_l <= 0.0:
        return colour
    r = 2.0 * n_dot_l * n - l
    return colour + light * (kd * n_dot_l + ks * max(0.0, np.dot(r, v)) ** ns)
