"""A module whose reflect never returns for rays arriving from below (d·z > 0): an endless loop."""
import numpy as np


def reflect(d, n):
    while d[2] > 0:
        pass
    return d - 2.0 * np.dot(d, n) * n


def fresnel_dielectric(cos_i, n1, n2):
    return 0.04  # only right at normal incidence from air into glass
