"""The laws a radiosity implementation must obey, written once against an implementation passed in.

Each `check_*` takes what it judges (a `form_factor(polygon_from, polygon_to)` function with the
signature of gi_oracle.reference.radiosity.form_factor, a form-factor matrix, a solver, a solution) and returns the measured
error, or raises `Violation` with a sentence naming the law and by how much it is broken. They
judge the oracle (tests/test_radiosity*.py) and any student's or renderer's radiosity alike.

The laws (data/analytic.md; Cohen & Wallace, "Radiosity and Realistic Image Synthesis", ch. 4):
- Howell's closed forms for directly opposed parallel rectangles and for perpendicular rectangles
  sharing an edge (Howell's catalogue, cases C-11 and C-14);
- reciprocity A_i F_ij = A_j F_ji;
- a planar patch does not see itself, F_ii = 0;
- in a closed enclosure the form factors of a patch sum to 1: Σ_j F_ij = 1; in a closed cube
  F(opposite) + 4·F(adjacent) = 1;
- a closed enclosure of uniform reflectance ρ and emission E has B = E/(1 − ρ) everywhere;
- energy balance at convergence: emitted power Σ E_i A_i = absorbed power Σ (1 − ρ_i) H_i A_i
  plus the power that leaves the scene Σ B_i A_i (1 − Σ_j F_ij), H_i = Σ_j F_ij B_j;
- every solver of B = E + ρ F B reaches the same B.
"""

import math

import numpy as np

from .harness import Violation


# --- closed forms ------------------------------------------------------------------------------

def howell_parallel(a, b, c):
    """F between directly opposed parallel a × b rectangles a distance c apart (X = a/c, Y = b/c)."""
    X, Y = a / c, b / c
    return 2.0 / (math.pi * X * Y) * (
        math.log(math.sqrt((1 + X * X) * (1 + Y * Y) / (1 + X * X + Y * Y)))
        + X * math.sqrt(1 + Y * Y) * math.atan(X / math.sqrt(1 + Y * Y))
        + Y * math.sqrt(1 + X * X) * math.atan(Y / math.sqrt(1 + X * X))
        - X * math.atan(X) - Y * math.atan(Y))


def howell_perpendicular(h, w, l):
    """F from a rectangle of width w to a perpendicular one of height h sharing an edge of length l."""
    H, W = h / l, w / l
    H2, W2 = H * H, W * W
    # the logarithm of the product, as a sum of logarithms (no overflow for long thin rectangles)
    log_term = (math.log((1 + W2) * (1 + H2) / (1 + W2 + H2))
                + W2 * math.log(W2 * (1 + W2 + H2) / ((1 + W2) * (W2 + H2)))
                + H2 * math.log(H2 * (1 + H2 + W2) / ((1 + H2) * (H2 + W2))))
    return (W * math.atan(1 / W) + H * math.atan(1 / H)
            - math.sqrt(H2 + W2) * math.atan(1 / math.sqrt(H2 + W2)) + 0.25 * log_term) / (math.pi * W)


def parallel_rectangles(a, b, c, origin=(0.0, 0.0, 0.0)):
    """Two a × b rectangles in the planes z = 0 and z = c, facing each other (CCW fronts)."""
    o = np.asarray(origin, np.float64)
    lower = o + np.array([[0, 0, 0], [a, 0, 0], [a, b, 0], [0, b, 0]], np.float64)
    upper = o + np.array([[0, 0, c], [0, b, c], [a, b, c], [a, 0, c]], np.float64)
    return lower, upper


def perpendicular_rectangles(l, w, h, origin=(0.0, 0.0, 0.0)):
    """A w-wide rectangle in z = 0 and an h-high one in y = 0 sharing the edge x ∈ [0, l], facing."""
    o = np.asarray(origin, np.float64)
    base = o + np.array([[0, 0, 0], [l, 0, 0], [l, w, 0], [0, w, 0]], np.float64)
    wall = o + np.array([[0, 0, 0], [0, 0, h], [l, 0, h], [l, 0, 0]], np.float64)
    return base, wall


def unit_cube_faces():
    """The six inward-facing faces of the unit cube (CCW seen from inside)."""
    f = [
        [[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]],  # z = 0, normal +z
        [[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],  # z = 1, normal −z
        [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]],  # y = 0, normal +y
        [[0, 1, 0], [0, 1, 1], [1, 1, 1], [1, 1, 0]],  # y = 1, normal −y
        [[0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 1, 0]],  # x = 0, normal +x
        [[1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 0, 1]],  # x = 1, normal −x
    ]
    return [np.asarray(q, np.float64) for q in f]


def _area(polygon):
    p = np.asarray(polygon, np.float64)
    return 0.5 * np.linalg.norm(np.sum(np.cross(p, np.roll(p, -1, axis=0)), axis=0))


def _relative(value, expected):
    return abs(value - expected) / abs(expected)


# --- form_factor(polygon_from, polygon_to) ---------------------------------------------------

def check_howell_parallel(form_factor, a, b, c, rtol=1e-3):
    """form_factor of opposed parallel a × b rectangles at distance c against Howell's closed form."""
    lower, upper = parallel_rectangles(a, b, c)
    expected = howell_parallel(a, b, c)
    got = float(form_factor(lower, upper))
    err = _relative(got, expected)
    if not err <= rtol:
        raise Violation(f"parallel {a:g} × {b:g} rectangles {c:g} apart: F = {got:.7g}, Howell's closed form "
                        f"gives {expected:.7g} (relative error {err:.2e} > {rtol:g})")
    return err


def check_howell_perpendicular(form_factor, l, w, h, rtol=1e-3):
    """form_factor from a w-wide to an h-high rectangle sharing an edge l against Howell's closed form."""
    base, wall = perpendicular_rectangles(l, w, h)
    expected = howell_perpendicular(h, w, l)
    got = float(form_factor(base, wall))
    err = _relative(got, expected)
    if not err <= rtol:
        raise Violation(f"perpendicular rectangles (shared edge {l:g}, width {w:g}, height {h:g}): F = {got:.7g}, "
                        f"Howell's closed form gives {expected:.7g} (relative error {err:.2e} > {rtol:g})")
    return err


def check_reciprocity_pair(form_factor, polygon_i, polygon_j, rtol=1e-4):
    """A_i F_ij = A_j F_ji for one pair of polygons."""
    a_i, a_j = _area(polygon_i), _area(polygon_j)
    lhs = a_i * float(form_factor(polygon_i, polygon_j))
    rhs = a_j * float(form_factor(polygon_j, polygon_i))
    scale = max(abs(lhs), abs(rhs))
    err = abs(lhs - rhs) / scale if scale > 0 else 0.0
    if not err <= rtol:
        raise Violation(f"reciprocity A_i F_ij = A_j F_ji broken: {lhs:.7g} ≠ {rhs:.7g} (relative {err:.2e} > {rtol:g})")
    return err


def check_cube(form_factor, rtol=1e-4):
    """In a closed unit cube, F(opposite) + 4·F(adjacent) = 1 and F(face → itself) = 0."""
    faces = unit_cube_faces()
    total = sum(float(form_factor(faces[0], f)) for f in faces)
    err = abs(total - 1.0)
    if not err <= rtol:
        raise Violation(f"the form factors of a face of a closed cube sum to {total:.7g}, not 1 (error {err:.2e})")
    return err


# --- a form-factor matrix ---------------------------------------------------------------------

def check_self_form_factor(F, atol=1e-7):
    """F_ii = 0 for planar patches."""
    d = np.abs(np.diagonal(np.asarray(F, np.float64)))
    worst = float(d.max(initial=0.0))
    if not worst <= atol:
        raise Violation(f"a planar patch sees itself: max F_ii = {worst:.3g} (patch {int(np.argmax(d))})")
    return worst


def check_matrix_reciprocity(F, area, rtol=0.02, significant=1e-3):
    """A_i F_ij = A_j F_ji over the pairs that exchange a significant share of power.

    The relative error |A_i F_ij − A_j F_ji| / max(A_i F_ij, A_j F_ji) is judged on pairs with
    max(F_ij, F_ji) > `significant`; returns the largest and the power-weighted mean error.
    """
    F = np.asarray(F, np.float64)
    area = np.asarray(area, np.float64)
    G = area[:, None] * F
    diff = np.abs(G - G.T)
    scale = np.maximum(G, G.T)
    mask = np.maximum(F, F.T) > significant
    if not np.any(mask):
        return 0.0, 0.0
    rel = diff[mask] / scale[mask]
    worst = float(rel.max())
    mean = float(np.sum(diff[mask]) / np.sum(scale[mask]))
    if not worst <= rtol:
        i, j = np.argwhere(mask & (diff > rtol * scale))[0]
        raise Violation(f"reciprocity A_i F_ij = A_j F_ji broken by {worst:.2%} (> {rtol:.2%}), e.g. i = {i}, "
                        f"j = {j}: {G[i, j]:.5g} vs {G[j, i]:.5g}")
    return worst, mean


def check_row_sums(F, rtol=1e-3, rows=None):
    """Σ_j F_ij = 1 for every patch of a closed enclosure (or the given rows)."""
    s = np.asarray(F, np.float64).sum(axis=1)
    if rows is not None:
        s = s[rows]
    err = np.abs(s - 1.0)
    worst = float(err.max(initial=0.0))
    if not worst <= rtol:
        k = int(np.argmax(err))
        raise Violation(f"in a closed enclosure the form factors of a patch sum to 1; patch {k} sums to {s[k]:.6g}")
    return worst


# --- solutions ---------------------------------------------------------------------------------

def check_enclosure(B, emission, reflectance, rtol=1e-4):
    """B = E/(1 − ρ) everywhere in a closed enclosure of uniform E and ρ (any mesh)."""
    B = np.asarray(B, np.float64)
    expected = np.asarray(emission, np.float64) / (1.0 - np.asarray(reflectance, np.float64))
    err = np.abs(B - expected) / np.maximum(np.abs(expected), 1e-300)
    worst = float(err.max())
    if not worst <= rtol:
        k = np.unravel_index(np.argmax(err), err.shape)
        raise Violation(f"closed enclosure: B = E/(1 − ρ) = {np.ravel(expected)[0]:.6g} everywhere, but "
                        f"B = {B[k]:.6g} at patch {k[0]} (relative error {worst:.2e} > {rtol:g})")
    return worst


def energy_terms(F, reflectance, emission, area, B):
    """(emitted, absorbed, escaped) power per channel: Σ E A, Σ (1−ρ) H A, Σ B A (1 − Σ_j F_ij)."""
    F = np.asarray(F, np.float64)
    B = np.asarray(B, np.float64)
    a = np.asarray(area, np.float64)[:, None]
    H = F @ B
    emitted = np.sum(np.asarray(emission, np.float64) * a, axis=0)
    absorbed = np.sum((1.0 - np.asarray(reflectance, np.float64)) * H * a, axis=0)
    escaped = np.sum(B * a * (1.0 - F.sum(axis=1))[:, None], axis=0)
    return emitted, absorbed, escaped


def check_energy_balance(F, reflectance, emission, area, B, rtol=1e-3):
    """Emitted power = absorbed + escaped at convergence (closed scenes: escaped = 0)."""
    emitted, absorbed, escaped = energy_terms(F, reflectance, emission, area, B)
    err = np.abs(emitted - absorbed - escaped) / np.maximum(np.abs(emitted), 1e-300)
    worst = float(err.max())
    if not worst <= rtol:
        raise Violation(f"energy balance: emitted {emitted} ≠ absorbed {absorbed} + escaped {escaped} "
                        f"(relative {worst:.2e} > {rtol:g})")
    return worst


def check_converged(F, reflectance, emission, B, rtol=1e-4):
    """max |E + ρ F B − B| / max |B| ≤ rtol: B solves the radiosity equation."""
    F = np.asarray(F, np.float64)
    B = np.asarray(B, np.float64)
    r = np.asarray(emission, np.float64) + np.asarray(reflectance, np.float64) * (F @ B) - B
    err = float(np.max(np.abs(r)) / max(np.max(np.abs(B)), 1e-300))
    if not err <= rtol:
        raise Violation(f"B does not solve B = E + ρ F B: relative residual {err:.2e} > {rtol:g}")
    return err


def check_solver_agreement(solve, F, reflectance, emission, area, solvers, rtol=1e-4):
    """Every solver reaches the same B: `solve(F, ρ, E, area, solver=name)` returns B (or an object
    with .radiosity); judged against the first solver by max |B_s − B_0| / max |B_0|."""
    results = {}
    for name in solvers:
        out = solve(F, reflectance, emission, area, solver=name)
        results[name] = np.asarray(getattr(out, "radiosity", out), np.float64)
    first = solvers[0]
    ref = results[first]
    scale = max(np.max(np.abs(ref)), 1e-300)
    errors = {}
    for name in solvers[1:]:
        err = float(np.max(np.abs(results[name] - ref)) / scale)
        errors[name] = err
        if not err <= rtol:
            raise Violation(f"solvers disagree: {name} differs from {first} by {err:.2e} of max B (> {rtol:g})")
    return errors
