"""The lecture's local illumination model (docs/methods.md §whitted), judged by its closed form in NumPy.

local = ka·Ia + I·(kd·max(0, N·L) + ks·max(0, N·H)^ns), H = normalize(L + V), with L and V unit
vectors from the surface to the light and to the viewer (the student functions (docs/student_functions.md)); a light with N·L ≤ 0 adds
nothing, its specular term included (Phong 1975, Blinn 1977's halfway vector).
"""

import numpy as np

from . import cover as C
from . import strategies as S
from .harness import UNDECIDABLE, as_vector, fmt, law, require


def local_model(n, l, v, ka, kd, ks, ns, ambient, light):
    """ka·Ia + I·(kd·max(0, N·L) + ks·max(0, N·H)^ns), zero light term where N·L ≤ 0."""
    n_dot_l = float(np.dot(n, l))
    colour = ka * ambient
    if n_dot_l <= 0.0:
        return colour
    h = S.normalized(l + v)
    n_dot_h = max(0.0, float(np.dot(n, h)))
    return colour + light * (kd * n_dot_l + ks * n_dot_h ** ns)


def close(got, expected, rtol, atol=1e-9):
    return bool(np.all(np.abs(got - expected) <= atol + rtol * np.abs(expected)))


@law("shade_phong", "the lecture's local model",
     "ka·Ia + I·(kd·max(0, N·L) + ks·max(0, N·H)^ns), H = normalize(L + V), nothing from a light with N·L ≤ 0",
     S.phong_args(), cover=C.phong_cases)
def phong_model(s, n, l, v, ka, kd, ks, ns, ambient, light):
    if abs(float(np.dot(n, l))) < s.tol.decide:
        return UNDECIDABLE  # the light in the tangent plane: on the step where the specular term switches on
    got = as_vector(s.shade_phong(n, l, v, ka, kd, ks, ns, ambient, light), "shade_phong")
    expected = local_model(n, l, v, ka, kd, ks, ns, ambient, light)
    # (N·H)^ns multiplies the rounding of N·H by ns
    rtol = s.tol.conditioned(s.tol.unit, ns, limit=1.0)
    require(close(got, expected, rtol, atol=max(1e-9, s.tol.eps * float(np.max(light)) * 8)),
            f"returned {fmt(got)}, the model gives {fmt(expected)} "
            f"(N·L = {fmt(np.dot(n, l))}, N·H = {fmt(np.dot(n, S.normalized(l + v)))}; relative tolerance "
            f"{fmt(rtol)}: unit widened by ns)")


@law("shade_phong", "a light behind the surface adds nothing",
     "N·L < 0 ⇒ the colour is the ambient term ka·Ia alone (the max(0, ·) of both terms)",
     S.phong_args(light_side="behind"), cover=C.phong_behind)
def phong_light_behind(s, n, l, v, ka, kd, ks, ns, ambient, light):
    if float(np.dot(n, l)) > -s.tol.decide:
        return UNDECIDABLE  # rounded into the tangent plane (float32): the light may count
    got = as_vector(s.shade_phong(n, l, v, ka, kd, ks, ns, ambient, light), "shade_phong")
    expected = ka * ambient
    require(close(got, expected, s.tol.unit), f"returned {fmt(got)}, but the light is behind the surface "
                                              f"(N·L = {fmt(np.dot(n, l))}): expected ka·Ia = {fmt(expected)} "
                                              f"(relative tolerance {fmt(s.tol.unit)})")
