"""The laws of optics at a surface: mirror reflection, Snell's refraction, the Fresnel equations.

Conventions (docs/conventions.md §Directions): O (here d) is the ray's direction, towards the surface; N faces the
incoming ray (d·N < 0); n1 is the index d travels in. Sources: Whitted 1980 (reflection,
transmission), Born & Wolf §1.5 (Fresnel), data/analytic.md (the closed forms).

Tolerances come from `s.tol` (the precision judged): `unit` on unit quantities, widened by the
conditioning of the case (1/cos θt for a transmitted ray grazing the surface); a case within
`decide` of the critical angle is not judged (undecidable).
"""

import math

import numpy as np
from hypothesis import strategies as st

from . import cover as C
from . import strategies as S
from .harness import NOT_EXERCISED, UNDECIDABLE, Violation, as_scalar, as_vector, fmt, law, require


def _cross_norm(a, b):
    return S.norm(np.cross(a, b))


# reflect ----------------------------------------------------------------------------------------------

@law("reflect", "unit length", "|R| = |O| = 1: mirror reflection keeps the length", S.reflect_args(),
     cover=C.reflect_rays)
def reflect_unit_length(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    require(abs(S.norm(r) - 1.0) <= s.tol.unit,
            f"|R| = {fmt(S.norm(r))} for R = {fmt(r)}, expected 1 (tolerance {fmt(s.tol.unit)})")


@law("reflect", "angle of incidence = angle of reflection", "R·N = −O·N", S.reflect_args(), cover=C.reflect_rays)
def reflect_equal_angles(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    require(abs(np.dot(r, n) + np.dot(d, n)) <= s.tol.unit,
            f"R·N = {fmt(np.dot(r, n))}, but −O·N = {fmt(-np.dot(d, n))}: the angles differ "
            f"(tolerance {fmt(s.tol.unit)})")


@law("reflect", "coplanar with O and N",
     "R lies in the plane of O and N and keeps O's tangential part: R − O is along N", S.reflect_args(),
     cover=C.reflect_rays)
def reflect_coplanar(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    triple = float(np.dot(d, np.cross(n, r)))
    require(abs(triple) <= s.tol.unit, f"O·(N × R) = {fmt(triple)}: R = {fmt(r)} leaves the plane of O and N "
                                       f"(tolerance {fmt(s.tol.unit)})")
    off = _cross_norm(r - d, n)
    require(off <= s.tol.unit, f"R − O = {fmt(r - d)} is not along N (|(R − O) × N| = {fmt(off)}): "
                               f"the tangential part of O must be kept (tolerance {fmt(s.tol.unit)})")


@law("reflect", "involution", "reflecting twice gives O back: reflect(reflect(O, N), N) = O", S.reflect_args(),
     cover=C.reflect_rays)
def reflect_involution(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    back = as_vector(s.reflect(r, n), "reflect (second time)")
    require(S.norm(back - d) <= s.tol.unit, f"reflect(reflect(O, N), N) = {fmt(back)}, expected O = {fmt(d)} "
                                          f"(tolerance {fmt(s.tol.unit)})")


# refract -----------------------------------------------------------------------------------------------

def snell(d, n, n1, n2):
    """(n1/n2)·sin θi, cos θi: total internal reflection where the first exceeds 1."""
    return (n1 / n2) * _cross_norm(d, n), -float(np.dot(d, n))


def tir_state(d, n, n1, n2, decide):
    """'tir', 'transmitted' or None where the precision cannot tell (within `decide` of the critical angle)."""
    sin_t, _ = snell(d, n, n1, n2)
    if sin_t > 1.0 + decide:
        return "tir"
    if sin_t < 1.0 - decide:
        return "transmitted"
    return None


def _cos_t(d, n, n1, n2):
    sin_t, _ = snell(d, n, n1, n2)
    return math.sqrt(max(0.0, 1.0 - sin_t * sin_t))


@law("refract", "None exactly under total internal reflection",
     "refract returns None iff n1·sin θi > n2 (past the critical angle asin(n2/n1)), a direction otherwise",
     S.refract_args(), cover=C.refract_rays)
def refract_none_iff_tir(s, d, n, n1, n2):
    state = tir_state(d, n, n1, n2, s.tol.decide)
    t = s.refract(d, n, n1, n2)
    sin_i = _cross_norm(d, n)
    if state == "tir":
        require(t is None, f"returned {fmt(t)}, but n1·sin θi = {fmt(n1 * sin_i)} > n2 = {fmt(n2)}: "
                           "total internal reflection, expected None")
    elif state == "transmitted":
        require(t is not None, f"returned None, but n1·sin θi = {fmt(n1 * sin_i)} < n2 = {fmt(n2)}: "
                               "the ray is transmitted, no total internal reflection")
        as_vector(t, "refract")
    else:
        return UNDECIDABLE


def _transmitted(s, d, n, n1, n2):
    """The student's T where the maths says there is one; NOT_EXERCISED or UNDECIDABLE otherwise."""
    state = tir_state(d, n, n1, n2, s.tol.decide)
    if state is None:
        return UNDECIDABLE
    if state == "tir":
        return NOT_EXERCISED
    t = s.refract(d, n, n1, n2)
    if t is None:
        return NOT_EXERCISED  # judged by "None exactly under total internal reflection"
    return as_vector(t, "refract")


def _direction_tolerance(s, d, n, n1, n2):
    """unit, widened by 1/cos θt: T's rounding grows as it grazes the surface (None: undecidable)."""
    return s.tol.conditioned(s.tol.unit, 1.0 / max(_cos_t(d, n, n1, n2), 1e-300))


@law("refract", "unit length, on the far side", "|T| = 1 and T·N < 0: the ray crosses the surface",
     S.refract_args(), cover=C.refract_rays)
def refract_unit_far_side(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if not isinstance(t, np.ndarray):
        return t
    tol = _direction_tolerance(s, d, n, n1, n2)
    if tol is None:
        return UNDECIDABLE
    require(abs(S.norm(t) - 1.0) <= tol, f"|T| = {fmt(S.norm(t))} for T = {fmt(t)}, expected 1 "
                                           f"(tolerance {fmt(tol)}, unit widened by 1/cos θt)")
    require(np.dot(t, n) <= tol, f"T·N = {fmt(np.dot(t, n))} > 0: T = {fmt(t)} turns back to the side "
                                 "it came from instead of crossing")


@law("refract", "Snell's law", "n1·sin θi = n2·sin θt", S.refract_args(), cover=C.refract_rays)
def refract_snell(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if not isinstance(t, np.ndarray):
        return t
    if S.norm(t) == 0:
        raise Violation(f"returned T = {fmt(t)}: a direction of length 0")
    sin_i = _cross_norm(d, n)
    sin_t = _cross_norm(t, n) / S.norm(t)
    require(abs(n1 * sin_i - n2 * sin_t) <= s.tol.unit * max(n1, n2),
            f"n1·sin θi = {fmt(n1 * sin_i)} but n2·sin θt = {fmt(n2 * sin_t)} for T = {fmt(t)} "
            f"(tolerance {fmt(s.tol.unit * max(n1, n2))} = unit × max(n1, n2))")


@law("refract", "coplanar with O and N",
     "T lies in the plane of incidence, its tangential part along O's", S.refract_args(), cover=C.refract_rays)
def refract_coplanar(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if not isinstance(t, np.ndarray):
        return t
    tol = _direction_tolerance(s, d, n, n1, n2)
    if tol is None:
        return UNDECIDABLE
    triple = float(np.dot(d, np.cross(n, t)))
    require(abs(triple) <= tol, f"O·(N × T) = {fmt(triple)}: T = {fmt(t)} leaves the plane of O and N "
                                 f"(tolerance {fmt(tol)}, unit widened by 1/cos θt)")
    tangent_d = d - np.dot(d, n) * n
    tangent_t = t - np.dot(t, n) * n
    require(np.dot(tangent_d, tangent_t) >= -tol,
            f"T = {fmt(t)} bends to the other side of N: its tangential part opposes O's")


@law("refract", "reversibility",
     "the reversed ray comes back: refract(−T, −N, n2, n1) = −O", S.refract_args(), cover=C.refract_rays)
def refract_reversible(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if not isinstance(t, np.ndarray):
        return t
    _, cos_i = snell(d, n, n1, n2)
    cos_t = _cos_t(d, n, n1, n2)
    if min(cos_i, cos_t) < 1e-3:
        return UNDECIDABLE  # O or T grazes the surface: one of the two paths is at the critical angle
    back = s.refract(-t, -n, n2, n1)
    require(back is not None, f"refract(−T, −N, n2, n1) returned None for T = {fmt(t)}; expected −O = {fmt(-d)}")
    back = as_vector(back, "refract (reversed)")
    tol = s.tol.conditioned(s.tol.unit / cos_t, 1.0 / (cos_t * cos_i))
    if tol is None:
        return UNDECIDABLE
    require(S.norm(back + d) <= tol,
            f"refract(−T, −N, n2, n1) = {fmt(back)}, expected −O = {fmt(-d)} (T = {fmt(t)}; "
            f"tolerance {fmt(tol)}, "
            "unit/cos θt widened by 1/(cos θt cos θi))")


# fresnel_dielectric ----------------------------------------------------------------------------------------

def fresnel_reflectance(cos_i, n1, n2):
    """Unpolarised R = (Rs + Rp)/2 (Born & Wolf §1.5), 1 under total internal reflection:
    Rs = ((n1 cos i − n2 cos t)/(n1 cos i + n2 cos t))², Rp = ((n1 cos t − n2 cos i)/(n1 cos t + n2 cos i))²,
    cos t = √(1 − (n1/n2)²(1 − cos² i)). Returns (R, Rs, Rp)."""
    k = 1.0 - (n1 / n2) ** 2 * (1.0 - cos_i * cos_i)
    if k <= 0.0:
        return 1.0, 1.0, 1.0
    cos_t = math.sqrt(k)
    rs = ((n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)) ** 2
    rp = ((n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)) ** 2
    return (rs + rp) / 2, rs, rp


def _fresnel(s, cos_i, n1, n2, what="fresnel_dielectric"):
    return as_scalar(s.fresnel_dielectric(cos_i, n1, n2), what)


@law("fresnel_dielectric", "a reflectance", "0 ≤ R ≤ 1", S.fresnel_args(), cover=C.fresnel_cases)
def fresnel_bounded(s, cos_i, n1, n2):
    r = _fresnel(s, cos_i, n1, n2)
    require(-s.tol.unit <= r <= 1 + s.tol.unit, f"R = {fmt(r)} is not in [0, 1] (tolerance {fmt(s.tol.unit)})")


@law("fresnel_dielectric", "normal incidence", "R(cos θi = 1) = ((n1 − n2)/(n1 + n2))²", S.fresnel_normal_args(),
     cover=C.fresnel_normal)
def fresnel_normal(s, cos_i, n1, n2):
    r = _fresnel(s, cos_i, n1, n2)
    expected = ((n1 - n2) / (n1 + n2)) ** 2
    require(abs(r - expected) <= s.tol.unit, f"R = {fmt(r)}, expected ((n1 − n2)/(n1 + n2))² = {fmt(expected)} "
                                              f"(tolerance {fmt(s.tol.unit)})")


@law("fresnel_dielectric", "the reversed path", "R(cos θi, n1, n2) = R(cos θt, n2, n1)", S.fresnel_args(),
     cover=C.fresnel_cases)
def fresnel_reversed(s, cos_i, n1, n2):
    k = 1.0 - (n1 / n2) ** 2 * (1.0 - cos_i ** 2)
    if k < 1e-6:
        return NOT_EXERCISED  # total internal reflection or grazing transmission: no well-conditioned reversed path
    cos_t = math.sqrt(k)
    r = _fresnel(s, cos_i, n1, n2)
    back = _fresnel(s, cos_t, n2, n1, "fresnel_dielectric (reversed)")
    # the reversed path meets the critical angle where cos θi → 0: R's slope grows as 1/cos there
    tol = s.tol.conditioned(s.tol.unit, 1.0 / max(min(cos_i, cos_t), 1e-300))
    if tol is None:
        return UNDECIDABLE
    require(abs(r - back) <= tol, f"R(cos θi, n1, n2) = {fmt(r)} but R(cos θt = {fmt(cos_t)}, n2, n1) = "
                                  f"{fmt(back)}: the reversed path must reflect the same (tolerance {fmt(tol)}, "
                                  "unit widened by 1/min(cos θi, cos θt))")


@law("fresnel_dielectric", "total internal reflection", "R = 1 when n1·sin θi > n2", S.fresnel_args(),
     cover=C.fresnel_cases)
def fresnel_tir(s, cos_i, n1, n2):
    sin_i = math.sqrt(max(0.0, 1.0 - cos_i * cos_i))
    if n1 * sin_i <= n2 * (1 - s.tol.decide):
        return NOT_EXERCISED
    if n1 * sin_i <= n2 * (1 + s.tol.decide):
        return UNDECIDABLE
    r = _fresnel(s, cos_i, n1, n2)
    require(abs(r - 1.0) <= s.tol.unit, f"R = {fmt(r)}, but n1·sin θi = {fmt(n1 * sin_i)} > n2 = {fmt(n2)}: "
                                        f"total internal reflection, expected R = 1 (tolerance {fmt(s.tol.unit)})")


FRESNEL_45 = {"cos_i": math.cos(math.pi / 4), "n1": 1.0, "n2": 1.5}


@law("fresnel_dielectric", "45° from air into glass",
     "R(45°, 1.0 → 1.5) = 0.050240, the mean of Rs = 0.092013 and Rp = 0.008467 (data/analytic.md)",
     st.just(FRESNEL_45), examples=1)
def fresnel_45(s, cos_i, n1, n2):
    r = _fresnel(s, cos_i, n1, n2)
    require(abs(r - 0.050240) <= max(1e-6, s.tol.unit), f"R = {fmt(r)}, expected 0.050240 = (Rs + Rp)/2"
            + (" (that is Rs alone: Rp is missing)" if abs(r - 0.092013) <= 1e-5 else "")
            + (" (that is Rp alone: Rs is missing)" if abs(r - 0.008467) <= 1e-5 else ""))


@law("fresnel_dielectric", "the Fresnel equations",
     "R = (Rs + Rp)/2, Rs = ((n1 cos i − n2 cos t)/(n1 cos i + n2 cos t))², "
     "Rp = ((n1 cos t − n2 cos i)/(n1 cos t + n2 cos i))², R = 1 past the critical angle", S.fresnel_args(),
     cover=C.fresnel_cases)
def fresnel_equations(s, cos_i, n1, n2):
    k = 1.0 - (n1 / n2) ** 2 * (1.0 - cos_i * cos_i)
    if abs(k) <= s.tol.decide:
        return UNDECIDABLE  # at the critical angle R jumps from < 1 to 1 over a rounding error
    expected, rs, rp = fresnel_reflectance(cos_i, n1, n2)
    # dR/dcos θi grows as 1/cos θt towards the critical angle
    tol = s.tol.conditioned(s.tol.unit, 1.0 / math.sqrt(abs(k)))
    if tol is None:
        return UNDECIDABLE
    r = _fresnel(s, cos_i, n1, n2)
    require(abs(r - expected) <= tol,
            f"R = {fmt(r)}, the Fresnel equations give (Rs + Rp)/2 = ({fmt(rs)} + {fmt(rp)})/2 = {fmt(expected)}"
            + (" (that is Rs alone)" if k > 0 and abs(r - rs) <= tol else "")
            + (" (that is Rp alone)" if k > 0 and abs(r - rp) <= tol else "")
            + f" (tolerance {fmt(tol)}, unit widened by 1/√|1 − (n1/n2)² sin² θi|)")
