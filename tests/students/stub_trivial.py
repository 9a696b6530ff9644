"""Stubs that do no work: each returns the trivial answer on which many laws hold vacuously
(reflect gives d back, intersections always miss, refraction always reflects totally, Fresnel
reflects everything, shading gives the ambient term). It must score (almost) nothing."""

import numpy as np


def reflect(d, n):
    return d


def refract(d, n, n1, n2):
    return None


def intersect_sphere(o, d, c, r):
    return None


def intersect_triangle(o, d, v0, v1, v2):
    return None


def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
    return ka * ambient


def fresnel_dielectric(cos_i, n1, n2):
    return 1.0


def intersect_mesh(o, d, vertices, faces):
    return None
