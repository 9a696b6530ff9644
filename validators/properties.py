"""The properties every implementation of contract §6 must have, written once in the words of the maths.

A property is a function `check(subject, **example)` that calls the implementation under test
through `subject` (`subject.reflect(d, n)`, ...) and raises `Violation` with a sentence saying which
law is broken and by how much. The same properties judge the oracle (tests/), a student's module or
program (validators/check.py, `gi-oracle check`) and any renderer's own code (the pytest plugin).

Conventions (contract §3): O (here d) is the ray's direction, towards the surface; N faces the
incoming ray (d·N < 0); n1 is the index d travels in. Sources: Whitted 1980 (reflection,
transmission), Born & Wolf §1.5 (Fresnel), Woop et al. 2013 and pbrt-v4 §6 (watertight triangles,
spawned rays), data/analytic.md (the closed forms).

Tolerances: 1e-6 on unit quantities (directions, reflectances); geometry relative to the size of the
scene, widened by the conditioning of the case (thin triangles, rays close to a triangle's plane);
a triangle case is decided from signed volumes with their rounding-error bounds.
Borderline cases that float64 cannot decide (a ray within 1e-9 of an edge or of tangency) are
not judged.
"""

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from hypothesis import strategies as st

from . import strategies as S
from .student import CallFailed
from .student_worker import FUNCTIONS, SIGNATURES

UNIT_TOL = 1e-6
GEOM_TOL = 1e-7  # relative to the scene's size
DECIDE = 1e-9  # how far from a boundary a case must be for its outcome to be judged


class Violation(Exception):
    """A property does not hold; the message says which law and by how much."""

    def __init__(self, message):
        super().__init__(message)
        self.message = message


@dataclass
class Call:
    """One call the property made: arguments, and the answer (or why there was none)."""

    function: str
    args: tuple
    got: object = None
    error: str = None

    def signature(self):
        names = [name for name, _ in SIGNATURES[self.function]]
        return f"{self.function}({', '.join(names)})"


class Subject:
    """The implementation under test as seen by a property: a call by name, recorded, with every
    way of failing (an exception, a crash, a hang) turned into a Violation that says so."""

    def __init__(self, functions):
        self.functions = dict(functions)
        self.calls = []
        self.process_failures = 0  # crashes and hangs: the check stops shrinking after a few

    def __getattr__(self, name):
        if name in SIGNATURES:
            return lambda *args: self.call(name, *args)
        raise AttributeError(name)

    def call(self, name, *args):
        fn = self.functions.get(name)
        record = Call(name, tuple(_copy(a) for a in args))
        self.calls.append(record)
        if fn is None:
            record.error = "not defined"
            raise Violation(f"{name} is not defined")
        try:
            with np.errstate(all="ignore"):
                value = fn(*(_copy(a) for a in args))  # copies: the code may change its arguments in place
        except CallFailed as exc:
            record.error = exc.message
            if exc.restarted:
                self.process_failures += 1
            raise Violation(f"{record.signature()} {exc.message}") from None
        except (Exception, SystemExit) as exc:
            record.error = f"{type(exc).__name__}: {exc}"
            raise Violation(f"{record.signature()} raised {type(exc).__name__}: {exc}") from None
        record.got = value
        return value


def _copy(a):
    return a.copy() if isinstance(a, np.ndarray) else a


def implementation_functions(impl):
    """name → callable for the contract's functions that `impl` (module, object or mapping) defines."""
    if hasattr(impl, "keys") and hasattr(impl, "__getitem__"):
        return {name: impl[name] for name in FUNCTIONS if name in impl and callable(impl[name])}
    return {name: getattr(impl, name) for name in FUNCTIONS if callable(getattr(impl, name, None))}


# -- reading answers ------------------------------------------------------------------------------

def fmt(x):
    """A number or vector for a message: 7 significant digits."""
    if x is None:
        return "None"
    if isinstance(x, (float, int, np.floating)):
        return f"{float(x):.7g}"
    if isinstance(x, np.ndarray) and x.dtype.kind in "fiu":
        return "[" + ", ".join(f"{float(v):.7g}" for v in x.ravel()) + "]"
    if isinstance(x, (tuple, list)):
        return "(" + ", ".join(fmt(v) for v in x) + ")"
    return repr(x)


def _numbers(value, what):
    """value as a float64 array, or Violation saying what it is instead."""
    if isinstance(value, (str, bytes, dict, bool)) or value is None:
        raise Violation(f"{what} returned {value!r}, not numbers")
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise Violation(f"{what} returned {value!r}, not numbers") from None
    return array


def as_vector(value, what, allow_none=False):
    """A finite vector of shape (3,) (or None where `allow_none`)."""
    if value is None:
        if allow_none:
            return None
        raise Violation(f"{what} returned None, expected a vector of 3 numbers")
    array = _numbers(value, what)
    if array.shape != (3,):
        raise Violation(f"{what} returned shape {array.shape}, expected a vector of shape (3,): {fmt(array)}")
    if not np.all(np.isfinite(array)):
        raise Violation(f"{what} returned {fmt(array)}: NaN or infinity")
    return array


def as_scalar(value, what, allow_none=False):
    """A finite float (or None where `allow_none`)."""
    if value is None:
        if allow_none:
            return None
        raise Violation(f"{what} returned None, expected a number")
    array = _numbers(value, what)
    if array.shape != ():
        raise Violation(f"{what} returned shape {array.shape}, expected a single number: {fmt(array)}")
    x = float(array)
    if not math.isfinite(x):
        raise Violation(f"{what} returned {x}: NaN or infinity")
    return x


def as_hit(value, what):
    """intersect_triangle's answer: None or (t, u, v), three finite numbers."""
    if value is None:
        return None
    array = _numbers(value, what)
    if array.shape != (3,):
        raise Violation(f"{what} returned shape {array.shape}, expected (t, u, v) or None: {fmt(array)}")
    if not np.all(np.isfinite(array)):
        raise Violation(f"{what} returned {fmt(array)}: NaN or infinity (a miss is None)")
    return tuple(float(x) for x in array)


def as_distance(value, what):
    """intersect_sphere's answer: None or a finite t > 0."""
    if value is None:
        return None
    t = _numbers(value, what)
    if t.shape != ():
        raise Violation(f"{what} returned shape {t.shape}, expected a number t or None: {fmt(t)}")
    t = float(t)
    if not math.isfinite(t):
        raise Violation(f"{what} returned t = {t}: a miss is None, not NaN or infinity")
    if t <= 0:
        raise Violation(f"{what} returned t = {fmt(t)} ≤ 0: the hit must lie ahead of the origin (t > 0); "
                        "a miss is None")
    return t


def require(condition, message):
    if not condition:
        raise Violation(message)


# -- the properties -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Property:
    """One law an implementation must obey: `check(subject, **example)` over `strategy`'s examples."""

    function: str
    name: str
    statement: str
    strategy: object
    check: Callable = field(repr=False)
    examples: int = None  # a fixed number of examples (a closed form has one); None: --max-examples


PROPERTIES = []


def law(function, name, statement, strategy, examples=None):
    def register(check):
        PROPERTIES.append(Property(function, name, statement, strategy, check, examples))
        return check

    return register


def properties_of(function):
    return [p for p in PROPERTIES if p.function == function]


def _cross_norm(a, b):
    return S.norm(np.cross(a, b))


def _oracle():
    return oracle_implementation()


# reflect ----------------------------------------------------------------------------------------------

@law("reflect", "unit length", "|R| = |O| = 1: mirror reflection keeps the length", S.reflect_args())
def reflect_unit_length(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    require(abs(S.norm(r) - 1.0) <= UNIT_TOL, f"|R| = {fmt(S.norm(r))} for R = {fmt(r)}, expected 1")


@law("reflect", "angle of incidence = angle of reflection", "R·N = −O·N", S.reflect_args())
def reflect_equal_angles(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    require(abs(np.dot(r, n) + np.dot(d, n)) <= UNIT_TOL,
            f"R·N = {fmt(np.dot(r, n))}, but −O·N = {fmt(-np.dot(d, n))}: the angles differ")


@law("reflect", "coplanar with O and N",
     "R lies in the plane of O and N and keeps O's tangential part: R − O is along N", S.reflect_args())
def reflect_coplanar(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    triple = float(np.dot(d, np.cross(n, r)))
    require(abs(triple) <= UNIT_TOL, f"O·(N × R) = {fmt(triple)}: R = {fmt(r)} leaves the plane of O and N")
    off = _cross_norm(r - d, n)
    require(off <= UNIT_TOL, f"R − O = {fmt(r - d)} is not along N (|(R − O) × N| = {fmt(off)}): "
                             "the tangential part of O must be kept")


@law("reflect", "involution", "reflecting twice gives O back: reflect(reflect(O, N), N) = O", S.reflect_args())
def reflect_involution(s, d, n):
    r = as_vector(s.reflect(d, n), "reflect")
    back = as_vector(s.reflect(r, n), "reflect (second time)")
    require(S.norm(back - d) <= UNIT_TOL, f"reflect(reflect(O, N), N) = {fmt(back)}, expected O = {fmt(d)}")


# refract -----------------------------------------------------------------------------------------------

def _snell(d, n, n1, n2):
    """(n1/n2)·sin θi, cos θi: total internal reflection where the first exceeds 1."""
    return (n1 / n2) * _cross_norm(d, n), -float(np.dot(d, n))


def _tir_state(d, n, n1, n2):
    """'tir', 'transmitted' or None where float64 cannot tell (within 1e-9 of the critical angle)."""
    sin_t, _ = _snell(d, n, n1, n2)
    if sin_t > 1.0 + DECIDE:
        return "tir"
    if sin_t < 1.0 - DECIDE:
        return "transmitted"
    return None


@law("refract", "None exactly under total internal reflection",
     "refract returns None iff n1·sin θi > n2 (past the critical angle asin(n2/n1)), a direction otherwise",
     S.refract_args())
def refract_none_iff_tir(s, d, n, n1, n2):
    state = _tir_state(d, n, n1, n2)
    t = s.refract(d, n, n1, n2)
    sin_i = _cross_norm(d, n)
    if state == "tir":
        require(t is None, f"returned {fmt(t)}, but n1·sin θi = {fmt(n1 * sin_i)} > n2 = {fmt(n2)}: "
                           "total internal reflection, expected None")
    elif state == "transmitted":
        require(t is not None, f"returned None, but n1·sin θi = {fmt(n1 * sin_i)} < n2 = {fmt(n2)}: "
                               "the ray is transmitted, no total internal reflection")
        as_vector(t, "refract")


def _transmitted(s, d, n, n1, n2):
    """The student's T where the maths says there is one (None: nothing to judge)."""
    if _tir_state(d, n, n1, n2) != "transmitted":
        return None
    t = s.refract(d, n, n1, n2)
    if t is None:
        return None  # judged by "None exactly under total internal reflection"
    return as_vector(t, "refract")


@law("refract", "unit length, on the far side", "|T| = 1 and T·N < 0: the ray crosses the surface",
     S.refract_args())
def refract_unit_far_side(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if t is None:
        return
    require(abs(S.norm(t) - 1.0) <= UNIT_TOL, f"|T| = {fmt(S.norm(t))} for T = {fmt(t)}, expected 1")
    require(np.dot(t, n) <= UNIT_TOL, f"T·N = {fmt(np.dot(t, n))} > 0: T = {fmt(t)} turns back to the side "
                                      "it came from instead of crossing")


@law("refract", "Snell's law", "n1·sin θi = n2·sin θt", S.refract_args())
def refract_snell(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if t is None or S.norm(t) == 0:
        return
    sin_i = _cross_norm(d, n)
    sin_t = _cross_norm(t, n) / S.norm(t)
    require(abs(n1 * sin_i - n2 * sin_t) <= UNIT_TOL * max(n1, n2),
            f"n1·sin θi = {fmt(n1 * sin_i)} but n2·sin θt = {fmt(n2 * sin_t)} for T = {fmt(t)}")


@law("refract", "coplanar with O and N",
     "T lies in the plane of incidence, its tangential part along O's", S.refract_args())
def refract_coplanar(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if t is None:
        return
    triple = float(np.dot(d, np.cross(n, t)))
    require(abs(triple) <= UNIT_TOL, f"O·(N × T) = {fmt(triple)}: T = {fmt(t)} leaves the plane of O and N")
    tangent_d = d - np.dot(d, n) * n
    tangent_t = t - np.dot(t, n) * n
    require(np.dot(tangent_d, tangent_t) >= -UNIT_TOL,
            f"T = {fmt(t)} bends to the other side of N: its tangential part opposes O's")


@law("refract", "reversibility",
     "the reversed ray comes back: refract(−T, −N, n2, n1) = −O", S.refract_args())
def refract_reversible(s, d, n, n1, n2):
    t = _transmitted(s, d, n, n1, n2)
    if t is None:
        return
    _, cos_i = _snell(d, n, n1, n2)
    cos_t = math.sqrt(max(0.0, 1.0 - ((n1 / n2) ** 2) * (1.0 - cos_i ** 2)))
    if min(cos_i, cos_t) < 1e-3:
        return  # O or T grazes the surface: one of the two paths is at the critical angle, ill-conditioned
    back = s.refract(-t, -n, n2, n1)
    require(back is not None, f"refract(−T, −N, n2, n1) returned None for T = {fmt(t)}; expected −O = {fmt(-d)}")
    back = as_vector(back, "refract (reversed)")
    require(S.norm(back + d) <= UNIT_TOL / cos_t,
            f"refract(−T, −N, n2, n1) = {fmt(back)}, expected −O = {fmt(-d)} (T = {fmt(t)})")


# intersect_sphere ---------------------------------------------------------------------------------------

def sphere_roots(o, d, c, r):
    """The ray's roots with the sphere, t = O·Δ ± √((O·Δ)² − |Δ|² + r²), Δ = C − P0 (data/analytic.md).

    Returns ('miss' | 'hit' | None, t, scale): 'hit' with the smallest positive root, None where
    float64 cannot decide (a tangent ray, an origin on the surface)."""
    delta = c - o
    b = float(np.dot(d, delta))
    perp = delta - b * d
    disc = r * r - float(np.dot(perp, perp))
    scale = S.norm(delta) + r
    if disc < -DECIDE * r * r:
        return "miss", None, scale
    if disc <= DECIDE * r * r:
        return None, None, scale
    sq = math.sqrt(disc)
    t0, t1 = b - sq, b + sq
    eps = DECIDE * scale
    if t0 > eps:
        return "hit", t0, scale
    if t0 < -eps and t1 > eps:
        return "hit", t1, scale
    if t1 < -eps:
        return "miss", None, scale
    return None, None, scale


@law("intersect_sphere", "the hit lies on the sphere", "|P0 + t·O − C| = r with t > 0", S.ray_sphere_args())
def sphere_hit_on_surface(s, o, d, c, r):
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if t is None:
        return
    _, _, scale = sphere_roots(o, d, c, r)
    p = o + t * d
    require(abs(S.norm(p - c) - r) <= GEOM_TOL * (scale + t),
            f"t = {fmt(t)} gives P = {fmt(p)} at distance {fmt(S.norm(p - c))} from the centre, not r = {fmt(r)}")


@law("intersect_sphere", "the smallest positive root",
     "t = the smaller positive root of |P0 + t·O − C|² = r²: no nearer point of the sphere on the ray",
     S.ray_sphere_args())
def sphere_smallest_root(s, o, d, c, r):
    state, expected, scale = sphere_roots(o, d, c, r)
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if state != "hit" or t is None:
        return
    require(abs(t - expected) <= GEOM_TOL * scale,
            f"t = {fmt(t)}, but the ray meets the sphere first at t = {fmt(expected)}"
            + (" (t is the farther root)" if t > expected else ""))


@law("intersect_sphere", "None exactly when there is no positive root",
     "None iff the ray misses the sphere or the sphere lies behind it (both roots ≤ 0)", S.ray_sphere_args())
def sphere_none_iff_miss(s, o, d, c, r):
    state, expected, _ = sphere_roots(o, d, c, r)
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if state == "miss":
        require(t is None, f"returned t = {fmt(t)}, but the ray has no positive root (it misses the sphere "
                           "or the sphere is behind it): expected None")
    elif state == "hit":
        inside = S.norm(o - c) < r
        require(t is not None, f"returned None, but the ray meets the sphere at t = {fmt(expected)}"
                               + (" (it starts inside the sphere)" if inside else ""))


@law("intersect_sphere", "rays from inside",
     "a ray starting inside the sphere leaves it at the larger root t = O·Δ + √((O·Δ)² − |Δ|² + r²) > 0",
     S.ray_inside_sphere_args())
def sphere_from_inside(s, o, d, c, r):
    state, expected, scale = sphere_roots(o, d, c, r)
    if state != "hit":
        return
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    require(t is not None, f"returned None, but the ray starts inside the sphere (|P0 − C| = "
                           f"{fmt(S.norm(o - c))} < r = {fmt(r)}) and must leave it at t = {fmt(expected)}")
    require(abs(t - expected) <= GEOM_TOL * scale,
            f"t = {fmt(t)}, but the ray from inside leaves the sphere at t = {fmt(expected)}")


@law("intersect_sphere", "spawned rays do not re-hit their own surface",
     "from P ± ε·N (ε = 1e-4 × scene size): a ray leaving outwards misses, one going in hits the far side",
     S.sphere_spawn_args())
def sphere_spawned_ray(s, o, d, c, r, w, side):
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if t is None:
        return  # judged by "None exactly when there is no positive root"
    p = o + t * d
    normal = S.normalized(p - c)
    eps = 1e-4 * (S.norm(o - c) + r)
    if side == "reflected":
        w = S.hemisphere(normal, w)
        t2 = as_distance(s.intersect_sphere(p + eps * normal, w, c, r), "intersect_sphere (spawned ray)")
        require(t2 is None, f"the ray spawned outwards at P + εN = {fmt(p + eps * normal)} (ε = {fmt(eps)}) "
                            f"in direction {fmt(w)} hits its own sphere again at t = {fmt(t2)}")
    else:
        w = S.hemisphere(-normal, w, min_cos=0.1)
        start = p - eps * normal
        state, expected, scale = sphere_roots(start, w, c, r)
        t2 = as_distance(s.intersect_sphere(start, w, c, r), "intersect_sphere (spawned ray)")
        if state != "hit":
            return
        require(t2 is not None and abs(t2 - expected) <= GEOM_TOL * scale,
                f"the ray spawned inwards at P − εN = {fmt(start)} in direction {fmt(w)} must reach the far "
                f"side at t = {fmt(expected)}, got {fmt(t2)}")


# intersect_triangle ----------------------------------------------------------------------------------------

@dataclass
class _TriangleCase:
    state: str  # 'hit', 'miss' or None (undecidable in float64)
    t: float
    u: float
    v: float
    scale: float  # size of the scene (origin to triangle + longest edge)
    bary_err: float  # bound on the float64 rounding error of the barycentrics (inf: degenerate, parallel)


_EPS = float(np.finfo(np.float64).eps)


def triangle_case(o, d, v0, v1, v2):
    """The maths of a ray and a triangle, with rounding-error bounds so that only what float64 can
    decide is judged.

    The ray's line crosses the triangle iff the signed volumes T0 = O·((V1−P0) × (V2−P0)),
    T1 = O·((V2−P0) × (V0−P0)), T2 = O·((V0−P0) × (V1−P0)) share a sign; then (1 − u − v, u, v)
    = (T0, T1, T2)/(T0 + T1 + T2) and t = (V0 − P0)·N / (O·N), N = (V1 − V0) × (V2 − V0).
    Each T is decided only where it exceeds its error bound (16 ε |O| |a| |b|) by 1e-9 of the total:
    a ray that close to an edge may hit or miss.
    """
    e1, e2 = v1 - v0, v2 - v0
    normal = np.cross(e1, e2)
    area2 = S.norm(normal)
    longest = max(S.norm(e1), S.norm(e2), S.norm(v2 - v1))
    scale = S.norm(o - v0) + longest
    if area2 == 0.0:
        return _TriangleCase("miss", None, None, None, scale, math.inf)
    cos = float(np.dot(d, normal)) / (area2 * S.norm(d))
    if abs(cos) < 1e-6:
        off_plane = abs(float(np.dot(o - v0, normal))) / area2
        return _TriangleCase("miss" if off_plane > DECIDE * scale else None, None, None, None, scale, math.inf)
    a, b, c = v0 - o, v1 - o, v2 - o
    volumes = np.array([np.dot(d, np.cross(b, c)), np.dot(d, np.cross(c, a)), np.dot(d, np.cross(a, b))])
    bounds = 16 * _EPS * S.norm(d) * np.array([S.norm(b) * S.norm(c), S.norm(c) * S.norm(a), S.norm(a) * S.norm(b)])
    total = float(volumes.sum())
    t_num = float(np.dot(a, normal))
    t = t_num / float(np.dot(d, normal))
    t_bound = 16 * _EPS * S.norm(a) * S.norm(e1) * S.norm(e2)
    if abs(total) <= bounds.sum():
        return _TriangleCase(None, t, None, None, scale, math.inf)
    u, v = float(volumes[1] / total), float(volumes[2] / total)
    bary_err = float(bounds.sum() / abs(total))
    sign = np.sign(total)
    # judged only DECIDE beyond the rounding bounds: a conservative (slightly widened) test is right too
    margins = bounds + DECIDE * abs(total)
    outside = np.any(volumes * sign < -margins)
    inside = np.all(volumes * sign > margins)
    t_margin = DECIDE * scale + t_bound / abs(float(np.dot(d, normal)))
    behind = t < -t_margin
    ahead = t > t_margin
    if outside or behind:
        return _TriangleCase("miss", t, u, v, scale, bary_err)
    if inside and ahead:
        return _TriangleCase("hit", t, u, v, scale, bary_err)
    return _TriangleCase(None, t, u, v, scale, bary_err)


def _check_in_triangle(hit, case, what="intersect_triangle"):
    """t > 0, u ≥ 0, v ≥ 0, u + v ≤ 1 (within the float error of the case)."""
    t, u, v = hit
    require(t > 0, f"{what} returned t = {fmt(t)} ≤ 0: the triangle must lie ahead of the ray (t > 0)")
    if case.bary_err == math.inf:
        return  # zero area or a ray in the plane: barycentrics are not defined
    tol = 1e-7 + 1e4 * case.bary_err
    require(u >= -tol and v >= -tol and u + v <= 1 + tol,
            f"{what} returned (u, v) = ({fmt(u)}, {fmt(v)}): outside the triangle (u ≥ 0, v ≥ 0, u + v ≤ 1)")


def _check_hit_point(hit, o, d, v0, v1, v2, case, what="intersect_triangle"):
    """P0 + t·O on the triangle's plane and equal to (1 − u − v)·V0 + u·V1 + v·V2."""
    t, u, v = hit
    normal = S.normalized(np.cross(v1 - v0, v2 - v0))
    p = o + t * d
    longest = max(S.norm(v1 - v0), S.norm(v2 - v0), S.norm(v2 - v1))
    tol = GEOM_TOL * (case.scale + abs(t)) + 1e4 * case.bary_err * longest
    height = float(np.dot(p - v0, normal))
    require(abs(height) <= tol, f"{what}: the hit P0 + t·O = {fmt(p)} is {fmt(height)} off the triangle's plane")
    q = (1 - u - v) * v0 + u * v1 + v * v2
    swapped = S.norm(p - ((1 - u - v) * v0 + v * v1 + u * v2)) <= tol
    require(S.norm(p - q) <= tol,
            f"{what}: the barycentrics give (1−u−v)·V0 + u·V1 + v·V2 = {fmt(q)}, but the hit P0 + t·O = {fmt(p)}"
            + (" (u and v are swapped: u weighs V1, v weighs V2)" if swapped else ""))


@law("intersect_triangle", "a hit lies on the triangle",
     "t > 0, u ≥ 0, v ≥ 0, u + v ≤ 1", S.ray_triangle_args())
def triangle_hit_inside(s, o, d, v0, v1, v2):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if hit is not None:
        _check_in_triangle(hit, triangle_case(o, d, v0, v1, v2))


@law("intersect_triangle", "barycentrics give the hit point",
     "P0 + t·O lies in the triangle's plane and equals (1 − u − v)·V0 + u·V1 + v·V2", S.ray_triangle_args())
def triangle_barycentrics(s, o, d, v0, v1, v2):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    case = triangle_case(o, d, v0, v1, v2)
    if hit is not None and case.bary_err < math.inf:
        _check_hit_point(hit, o, d, v0, v1, v2, case)


@law("intersect_triangle", "None exactly when the ray misses",
     "None iff the ray's plane point is outside the triangle or behind the origin (t ≤ 0), "
     "or the ray runs parallel to the plane", S.ray_triangle_args())
def triangle_none_iff_miss(s, o, d, v0, v1, v2):
    case = triangle_case(o, d, v0, v1, v2)
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if case.state == "miss":
        if hit is None:
            return
        where = ("the triangle is behind the ray" if case.t is not None and case.t < 0 else
                 "the ray runs parallel to the triangle's plane" if case.t is None else
                 f"the ray passes outside it, at barycentrics (u, v) = ({fmt(case.u)}, {fmt(case.v)})")
        raise Violation(f"returned (t, u, v) = {fmt(hit)}, but {where}: expected None")
    if case.state == "hit":
        require(hit is not None, f"returned None, but the ray hits the triangle at t = {fmt(case.t)}, "
                                 f"(u, v) = ({fmt(case.u)}, {fmt(case.v)})")


@law("intersect_triangle", "back faces are hit too",
     "a ray reaching the back side (O·N > 0) at an interior point hits: no culling", S.back_face_args())
def triangle_back_face(s, o, d, v0, v1, v2):
    case = triangle_case(o, d, v0, v1, v2)
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if case.state != "hit":
        return
    require(hit is not None, f"returned None for a ray reaching the back face (O·N = "
                             f"{fmt(np.dot(d, S.normalized(np.cross(v1 - v0, v2 - v0))))} > 0) at t = "
                             f"{fmt(case.t)}: back faces must be hit too")
    _check_in_triangle(hit, case)
    _check_hit_point(hit, o, d, v0, v1, v2, case)


def _exit_distance(mesh, o, d):
    """Where a ray from inside a convex mesh leaves it: min over the faces it moves towards."""
    best = math.inf
    for v0, v1, v2 in mesh.triangles():
        normal = np.cross(v1 - v0, v2 - v0)
        towards = float(np.dot(d, normal))
        if towards > 0:
            best = min(best, float(np.dot(v0 - o, normal)) / towards)
    return best


@law("intersect_triangle", "no leaks through a closed mesh",
     "a ray from inside a closed mesh hits one of its triangles where it leaves, through shared edges "
     "and vertices too (watertight)", S.mesh_ray_args())
def triangle_watertight(s, mesh, o, d):
    hits = []
    for k, (v0, v1, v2) in enumerate(mesh.triangles()):
        hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), f"intersect_triangle (triangle {k} of the {mesh.name})")
        if hit is not None:
            hits.append((k, hit))
    t_exit = _exit_distance(mesh, o, d)
    require(hits, f"the ray from P0 = {fmt(o)} inside the {mesh.name} in direction O = {fmt(d)} leaves it at "
                  f"t = {fmt(t_exit)} ({fmt(o + t_exit * d)}) but hits none of its {len(mesh.faces)} triangles: "
                  "it leaks through an edge or a vertex")
    scale = S.norm(o - mesh.centroid) + float(np.max(np.abs(mesh.vertices - mesh.centroid))) * 2
    for k, (t, u, v) in hits:
        require(abs(t - t_exit) <= GEOM_TOL * scale,
                f"triangle {k} of the {mesh.name} reports a hit at t = {fmt(t)}, but the ray from inside "
                f"leaves the mesh at t = {fmt(t_exit)}")


@law("intersect_triangle", "degenerate triangles are never hit",
     "a triangle of zero area (collinear or coincident vertices) gives None, without NaN or an error",
     S.degenerate_triangle_args())
def triangle_degenerate(s, o, d, v0, v1, v2):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    require(hit is None, f"returned (t, u, v) = {fmt(hit)} for a triangle of zero area "
                         "(its vertices are collinear or coincide): expected None")


@law("intersect_triangle", "spawned rays do not re-hit their own surface",
     "a ray spawned at the hit point P ± ε·N (ε = 1e-4 × scene size), reflected or transmitted, misses "
     "the triangle", S.triangle_spawn_args())
def triangle_spawned_ray(s, o, d, v0, v1, v2, w, side):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if hit is None:
        return  # judged by "None exactly when the ray misses"
    p = o + hit[0] * d
    normal = S.normalized(np.cross(v1 - v0, v2 - v0))
    facing = normal if np.dot(d, normal) < 0 else -normal  # N faces the incoming ray
    eps = 1e-4 * (S.norm(o - v0) + max(S.norm(v1 - v0), S.norm(v2 - v0), S.norm(v2 - v1)))
    side_normal = facing if side == "reflected" else -facing
    start = p + eps * side_normal
    w = S.hemisphere(side_normal, w)
    again = as_hit(s.intersect_triangle(start, w, v0, v1, v2), "intersect_triangle (spawned ray)")
    require(again is None, f"the {side} ray spawned at P {'+' if side == 'reflected' else '−'} εN = {fmt(start)} "
                           f"(ε = {fmt(eps)}) in direction {fmt(w)} hits its own triangle again at "
                           f"t = {fmt(again[0]) if again else ''}")


# shade_phong ------------------------------------------------------------------------------------------------

def _close(got, expected, rtol=UNIT_TOL, atol=1e-9):
    return bool(np.all(np.abs(got - expected) <= atol + rtol * np.abs(expected)))


@law("shade_phong", "the lecture's local model",
     "ka·Ia + I·(kd·max(0, N·L) + ks·max(0, N·H)^ns), H = normalize(L + V), nothing from a light with N·L ≤ 0 "
     "(compared with the oracle)", S.phong_args())
def phong_model(s, n, l, v, ka, kd, ks, ns, ambient, light):
    if abs(float(np.dot(n, l))) < DECIDE:
        return  # the light in the tangent plane: on the step where the specular term switches on
    got = as_vector(s.shade_phong(n, l, v, ka, kd, ks, ns, ambient, light), "shade_phong")
    expected = _oracle()["shade_phong"](n, l, v, ka, kd, ks, ns, ambient, light)
    require(_close(got, expected), f"returned {fmt(got)}, the model gives {fmt(expected)} "
                                   f"(N·L = {fmt(np.dot(n, l))}, N·H = {fmt(np.dot(n, S.normalized(l + v)))})")


@law("shade_phong", "a light behind the surface adds nothing",
     "N·L < 0 ⇒ the colour is the ambient term ka·Ia alone (the max(0, ·) of both terms)",
     S.phong_args(light_side="behind"))
def phong_light_behind(s, n, l, v, ka, kd, ks, ns, ambient, light):
    got = as_vector(s.shade_phong(n, l, v, ka, kd, ks, ns, ambient, light), "shade_phong")
    expected = ka * ambient
    require(_close(got, expected), f"returned {fmt(got)}, but the light is behind the surface "
                                   f"(N·L = {fmt(np.dot(n, l))}): expected ka·Ia = {fmt(expected)}")


# fresnel_dielectric ----------------------------------------------------------------------------------------

def _fresnel(s, cos_i, n1, n2, what="fresnel_dielectric"):
    return as_scalar(s.fresnel_dielectric(cos_i, n1, n2), what)


@law("fresnel_dielectric", "a reflectance", "0 ≤ R ≤ 1", S.fresnel_args())
def fresnel_bounded(s, cos_i, n1, n2):
    r = _fresnel(s, cos_i, n1, n2)
    require(-UNIT_TOL <= r <= 1 + UNIT_TOL, f"R = {fmt(r)} is not in [0, 1]")


@law("fresnel_dielectric", "normal incidence", "R(cos θi = 1) = ((n1 − n2)/(n1 + n2))²", S.fresnel_normal_args())
def fresnel_normal(s, cos_i, n1, n2):
    r = _fresnel(s, cos_i, n1, n2)
    expected = ((n1 - n2) / (n1 + n2)) ** 2
    require(abs(r - expected) <= UNIT_TOL, f"R = {fmt(r)}, expected ((n1 − n2)/(n1 + n2))² = {fmt(expected)}")


@law("fresnel_dielectric", "the reversed path", "R(cos θi, n1, n2) = R(cos θt, n2, n1)", S.fresnel_args())
def fresnel_reversed(s, cos_i, n1, n2):
    k = 1.0 - (n1 / n2) ** 2 * (1.0 - cos_i ** 2)
    if k < 1e-6:
        return  # total internal reflection or grazing transmission: no (well-conditioned) reversed path
    cos_t = math.sqrt(k)
    r = _fresnel(s, cos_i, n1, n2)
    back = _fresnel(s, cos_t, n2, n1, "fresnel_dielectric (reversed)")
    require(abs(r - back) <= UNIT_TOL, f"R(cos θi, n1, n2) = {fmt(r)} but R(cos θt = {fmt(cos_t)}, n2, n1) = "
                                       f"{fmt(back)}: the reversed path must reflect the same")


@law("fresnel_dielectric", "total internal reflection", "R = 1 when n1·sin θi > n2", S.fresnel_args())
def fresnel_tir(s, cos_i, n1, n2):
    sin_i = math.sqrt(max(0.0, 1.0 - cos_i * cos_i))
    if n1 * sin_i <= n2 * (1 + DECIDE):
        return
    r = _fresnel(s, cos_i, n1, n2)
    require(abs(r - 1.0) <= UNIT_TOL, f"R = {fmt(r)}, but n1·sin θi = {fmt(n1 * sin_i)} > n2 = {fmt(n2)}: "
                                      "total internal reflection, expected R = 1")


FRESNEL_45 = {"cos_i": math.cos(math.pi / 4), "n1": 1.0, "n2": 1.5}


@law("fresnel_dielectric", "45° from air into glass",
     "R(45°, 1.0 → 1.5) = 0.050240, the mean of Rs = 0.092013 and Rp = 0.008467 (data/analytic.md)",
     st.just(FRESNEL_45), examples=1)
def fresnel_45(s, cos_i, n1, n2):
    r = _fresnel(s, cos_i, n1, n2)
    require(abs(r - 0.050240) <= 1e-6, f"R = {fmt(r)}, expected 0.050240 = (Rs + Rp)/2"
            + (" (that is Rs alone: Rp is missing)" if abs(r - 0.092013) <= 1e-5 else "")
            + (" (that is Rp alone: Rs is missing)" if abs(r - 0.008467) <= 1e-5 else ""))


@law("fresnel_dielectric", "the Fresnel equations",
     "R = (Rs + Rp)/2, Rs = ((n1 cos i − n2 cos t)/(n1 cos i + n2 cos t))², "
     "Rp = ((n1 cos t − n2 cos i)/(n1 cos t + n2 cos i))² (compared with the oracle)", S.fresnel_args())
def fresnel_equations(s, cos_i, n1, n2):
    r = _fresnel(s, cos_i, n1, n2)
    expected = _oracle()["fresnel_dielectric"](cos_i, n1, n2)
    require(abs(r - expected) <= UNIT_TOL, f"R = {fmt(r)}, the Fresnel equations give {fmt(expected)}")


# -- the oracle as an implementation ----------------------------------------------------------------------

_ORACLE = None


def oracle_implementation():
    """The reference functions (gi_oracle.reference, JAX in float64) with contract §6's signatures:
    numpy float64 in, numpy float64 out, None for a miss or total internal reflection.

    float64 is switched on around each call only (jax.enable_x64), so the rest of the process
    keeps its own JAX precision."""
    global _ORACLE
    if _ORACLE is None:
        _ORACLE = _build_oracle()
    return _ORACLE


def _build_oracle():
    import jax

    from gi_oracle.reference import illumination, intersection, optics

    jitted = {
        "reflect": jax.jit(optics.reflect),
        "refract": jax.jit(optics.refract),
        "intersect_sphere": jax.jit(intersection.intersect_sphere),
        "intersect_triangle": jax.jit(intersection.intersect_triangle),
        "shade_phong": jax.jit(illumination.shade_phong),
        "fresnel_dielectric": jax.jit(optics.fresnel_dielectric),
    }

    def run(name, *args):
        with jax.enable_x64(True):
            arrays = [np.asarray(a, dtype=np.float64) for a in args]
            return jax.tree_util.tree_map(np.asarray, jitted[name](*arrays))

    def reflect(d, n):
        return np.asarray(run("reflect", d, n), dtype=np.float64)

    def refract(d, n, n1, n2):
        t, valid = run("refract", d, n, n1, n2)
        return np.asarray(t, dtype=np.float64) if bool(valid) else None

    def intersect_sphere(o, d, c, r):
        t = float(run("intersect_sphere", o, d, c, r))
        return t if math.isfinite(t) else None

    def intersect_triangle(o, d, v0, v1, v2):
        t, u, v = (float(x) for x in run("intersect_triangle", o, d, v0, v1, v2))
        return (t, u, v) if math.isfinite(t) else None

    def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
        return np.asarray(run("shade_phong", n, l, v, ka, kd, ks, ns, ambient, light), dtype=np.float64)

    def fresnel_dielectric(cos_i, n1, n2):
        return float(run("fresnel_dielectric", cos_i, n1, n2))

    return {"reflect": reflect, "refract": refract, "intersect_sphere": intersect_sphere,
            "intersect_triangle": intersect_triangle, "shade_phong": shade_phong,
            "fresnel_dielectric": fresnel_dielectric}
