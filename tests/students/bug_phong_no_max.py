"""Planted bug: no max(0, ·): a light behind the surface subtracts light."""
import numpy as np


def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
    h = (l + v) / np.linalg.norm(l + v)
    return ka * ambient + light * (kd * np.dot(n, l) + ks * abs(np.dot(n, h)) ** ns)
