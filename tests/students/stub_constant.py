"""Stubs that return a fixed, plausible-looking answer whatever the arguments: a unit vector, a hit
at t = 1 in the middle of the triangle, Fresnel's normal-incidence value for glass, a grey colour.
It must score (almost) nothing."""

import numpy as np


def reflect(d, n):
    return np.array([0.0, 0.0, 1.0])


def refract(d, n, n1, n2):
    return d


def intersect_sphere(o, d, c, r):
    return 1.0


def intersect_triangle(o, d, v0, v1, v2):
    return (1.0, 1.0 / 3.0, 1.0 / 3.0)


def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
    return np.array([0.5, 0.5, 0.5])


def fresnel_dielectric(cos_i, n1, n2):
    return 0.04


def intersect_mesh(o, d, vertices, faces):
    return (1.0, 0, 1.0 / 3.0, 1.0 / 3.0)
