"""Planted bug: Fresnel with the s-polarised reflectance only, R = Rs."""
import math


def fresnel_dielectric(cos_i, n1, n2):
    sin_t2 = (n1 / n2) ** 2 * (1.0 - cos_i * cos_i)
    if sin_t2 >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin_t2)
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    return rs * rs
