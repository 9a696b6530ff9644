"""Radiosity: diffuse interreflection as a linear system over patches (Goral et al. 1984).

Every patch i is a one-sided Lambertian polygon of area A_i, reflectance ρ_i and emission E_i;
its radiosity B_i (W/m², radiance L = B/π) solves

    B_i = E_i + ρ_i Σ_j F_ij B_j,        E_i = π·Le_i (emission radiance Le, front side only),

where F_ij, the form factor, is the fraction of the power leaving i that arrives at j:

    F_ij = 1/A_i ∫_{A_i} ∫_{A_j} cos θ_i cos θ_j / (π r²) · V(x, y) dA_j dA_i.

**Form factors.** The inner integral over an unoccluded polygon j is Lambert's contour formula
(data/analytic.md; Baum, Rushmeier & Winget 1989): for a point x with normal n,

    F(x → j) = −1/(2π) Σ_k n · (a_k × a_{k+1}) / |a_k × a_{k+1}| · ∠(a_k, a_{k+1}),   a_k = p_k − x,

for j counter-clockwise seen from x, after clipping j to the half-space in front of x's plane
(a polygon partly below the horizon is seen only above it). The outer integral is a quadrature over
i. `form_factor` (NumPy, float64) integrates it adaptively (Gauss–Legendre on the collapsed
square of each triangle of the source, refining where the error estimate is largest: near an
edge shared with the target, where the integrand is not smooth), to 1e-6 relative. The scene's
matrix (`form_factor_matrix`, JAX, float32, in tiles) uses a fixed order × order Gauss rule on
each patch's bilinear map: since the contour formula is exact for every target, each row sums
to exactly 1 in a closed convex enclosure at any order (Σ_j F(x → j) = 1 at every point x).

**Visibility** V_ij is the fraction of unoccluded shadow rays between stratified, jittered points
on the two patches: `rays` per pair (default 1: the error of one pair averages out over the many
patches a patch gathers from), `source_rays` (default 16, 4 × 4 strata on each patch, paired in a
random order) for a pair that involves an emitting patch, whose shadows are what the eye sees
(fewer where nearly every patch emits, to keep within MATRIX_SOURCE_RAY_BUDGET rays). A
ray goes from x_i + ε n_i to y_j + ε n_j and is blocked by a hit closer than its length minus ε
(ε the scene's epsilon, contract §4), tested by the oracle's own `intersection.occluded`. The same
rays serve F_ij and F_ji (V_ij = V_ji). Triangles that lie in a face of the scene's convex hull
cannot block a segment between two points of the hull (the walls of a closed room), so they are
left out of the shadow-ray scene; a scene with nothing else (a closed box) needs no rays at all,
and a pair that no remaining occluder can come between (`may_be_occluded`) needs none either.
F_ij = F_ij^unoccluded · V_ij. A patch partly inside a closed object (the floor under a block) has
its row divided by its exposed share (`exposed_fraction`), so that B_i is the radiosity of the part
that can be seen (`build_system`).

**Vertices.** Gouraud display needs radiosity at the mesh's vertices: the direct part is gathered
again at each vertex from the emitting patches (Lambert's formula and 16 shadow rays per pair),
the indirect part averaged from the patches around it (`vertex_radiosity`).

**Solvers** (all jit-compiled; each reports the relative residual
max |E + ρ F B − B| / max |B| of what it returns):
- `jacobi`: B ← E + ρ ⊙ (F B);
- `gauss_seidel`: the same, row by row, each row using the rows already updated in this sweep;
- `progressive_refinement`: Southwell iteration, shooting (Cohen, Chen, Wallace & Greenberg
  1988): the patch with the most unshot power ΔB_i A_i shoots it, ΔB_j += ρ_j F_ji ΔB_i for all j;
  for display the unshot radiosity is spread as the ambient term
  ambient = (Σ ΔB_j A_j / Σ A_j) / (1 − ρ̄), ρ̄ = Σ ρ_j A_j / Σ A_j, shown as B_i + ρ_i·ambient.
Colours are channels of B (RGB, or any number of spectral bands: every array is (P, C)).

**Point lights** (if the scene has them) add their direct irradiance to each patch as initial
radiosity: E_i += ρ_i · mean over its quadrature points of I·cos θ / d² (I·cos θ for falloff
"none"), times a shadow ray's verdict.
"""

import math
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .meshing import PatchMesh, polygon_normal_area

SOLVERS = ("jacobi", "gauss-seidel", "progressive")
DEFAULT_TOLERANCE = 1e-6
FRONT_TOLERANCE = 1e-5  # a point must be this far (× the scene's size) in front of a plane to see it


# --- the exact form factor between two polygons (host, float64) -----------------------------------

def point_form_factor(points, normal, polygon):
    """F(x → polygon) for points x (N, 3) with unit normal `normal` (3,) or (N, 3), by Lambert's
    contour formula; the polygon (K, 3) is CCW seen from the points, wholly in front of them."""
    x = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.broadcast_to(np.asarray(normal, np.float64), x.shape)
    a = np.asarray(polygon, np.float64)[None, :, :] - x[:, None, :]
    b = np.roll(a, -1, axis=1)
    c = np.cross(a, b)
    cn = np.linalg.norm(c, axis=-1)
    theta = np.arctan2(cn, np.sum(a * b, axis=-1))
    safe = np.where(cn > 0, cn, 1.0)
    term = np.where(cn > 0, np.einsum("nkc,nc->nk", c, n) * theta / safe, 0.0)
    return -term.sum(axis=1) / (2.0 * np.pi)


def clip_polygon(polygon, normal, point):
    """The part of a convex polygon (K, 3) with (p − point)·normal ≥ 0 (Sutherland–Hodgman)."""
    out = []
    k = len(polygon)
    d = (polygon - point) @ normal
    for i in range(k):
        j = (i + 1) % k
        if d[i] >= 0:
            out.append(polygon[i])
        if (d[i] >= 0) != (d[j] >= 0):
            t = d[i] / (d[i] - d[j])
            out.append(polygon[i] + t * (polygon[j] - polygon[i]))
    return np.asarray(out).reshape(-1, 3)


def _gauss_legendre_01(m):
    x, w = np.polynomial.legendre.leggauss(m)
    return 0.5 * (x + 1.0), 0.5 * w


_GL6 = _gauss_legendre_01(6)


def _triangle_rule(v0, v1, v2):
    """Points (T, m², 3) and weights (T, m²) of m×m Gauss–Legendre on the collapsed square
    x = (1−s) v0 + s((1−t) v1 + t v2), dA = 2A·s ds dt, for T triangles at once."""
    g, w = _GL6
    s, t = np.meshgrid(g, g, indexing="ij")
    s, t = s.ravel(), t.ravel()
    ws = np.outer(w, w).ravel() * s
    x = ((1 - s)[None, :, None] * v0[:, None] + (s * (1 - t))[None, :, None] * v1[:, None]
         + (s * t)[None, :, None] * v2[:, None])
    area2 = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=-1)
    return x, ws[None, :] * area2[:, None]


def _square_pieces(polygon, normal):
    """Triangles covering a convex polygon, from its pieces in a grid of squares as wide as the
    polygon is thin (aligned with its principal axes): a long thin polygon would otherwise be a fan
    of slivers that isotropic refinement needs many levels to resolve."""
    c = polygon.mean(axis=0)
    _, _, vt = np.linalg.svd(polygon - c)
    e1 = vt[0] - (vt[0] @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    u, v = (polygon - c) @ e1, (polygon - c) @ e2
    side = min(np.ptp(u), np.ptp(v))
    n_u = max(1, min(64, int(np.ceil(np.ptp(u) / side - 1e-9))))
    n_v = max(1, min(64, int(np.ceil(np.ptp(v) / side - 1e-9))))
    tris = []
    for a in range(n_u):
        piece_u = polygon
        lo, hi = u.min() + np.ptp(u) * a / n_u, u.min() + np.ptp(u) * (a + 1) / n_u
        if a > 0:
            piece_u = clip_polygon(piece_u, e1, c + lo * e1)
        if a < n_u - 1 and len(piece_u):
            piece_u = clip_polygon(piece_u, -e1, c + hi * e1)
        for b in range(n_v):
            piece = piece_u
            lo, hi = v.min() + np.ptp(v) * b / n_v, v.min() + np.ptp(v) * (b + 1) / n_v
            if b > 0 and len(piece):
                piece = clip_polygon(piece, e2, c + lo * e2)
            if b < n_v - 1 and len(piece):
                piece = clip_polygon(piece, -e2, c + hi * e2)
            for k in range(1, len(piece) - 1):
                tris.append((piece[0], piece[k], piece[k + 1]))
    v0, v1, v2 = (np.asarray([t[i] for t in tris]) for i in range(3))
    keep = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1) > 0
    return v0[keep], v1[keep], v2[keep]


def _adaptive_integral(v0, v1, v2, f, rtol, max_rounds=80):
    """∫ f dA over triangles, refining (splitting into 4) those holding the largest error estimates
    until their sum is below rtol × |∫|; the estimate of a split triangle is |Σ children − parent|."""

    def estimate(a, b, c):
        x, w = _triangle_rule(a, b, c)
        return np.sum(f(x.reshape(-1, 3)).reshape(w.shape) * w, axis=1)

    value = estimate(v0, v1, v2)
    error = np.full(len(v0), np.inf)
    for _ in range(max_rounds):
        total = value.sum()
        if error.sum() <= rtol * abs(total) or (total == 0 and np.isfinite(error).all()):
            break
        finite = np.isfinite(error)
        worst = error[finite].max(initial=0.0)
        split = ~finite | (error >= 0.2 * worst)
        a, b, c, parent = v0[split], v1[split], v2[split], value[split]
        ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
        c0 = np.concatenate([a, ab, ca, ab])
        c1 = np.concatenate([ab, b, bc, bc])
        c2 = np.concatenate([ca, bc, c, ca])
        children = estimate(c0, c1, c2)
        err = np.abs(children.reshape(4, -1).sum(axis=0) - parent)
        keep = ~split
        v0 = np.concatenate([v0[keep], c0])
        v1 = np.concatenate([v1[keep], c1])
        v2 = np.concatenate([v2[keep], c2])
        value = np.concatenate([value[keep], children])
        error = np.concatenate([error[keep], np.tile(err / 4.0, 4)])
    return value.sum()


def _as_polygon(p, name):
    p = np.asarray(p, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise ValueError(f"{name} must be a (k, 3) array of k ≥ 3 vertices, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} has non-finite coordinates")
    normal, area = polygon_normal_area(p)
    if area <= 0:
        raise ValueError(f"{name} has zero area")
    size = np.linalg.norm(p.max(axis=0) - p.min(axis=0))
    if np.max(np.abs((p - p[0]) @ normal)) > 1e-6 * size:
        raise ValueError(f"{name} is not planar")
    return p, normal, area, size


def form_factor(polygon_from, polygon_to, rtol=1e-6) -> float:
    """Unoccluded area-averaged form factor F from one planar polygon to another (contract §4).

    F = 1/A_from ∫_{A_from} F(x → polygon_to) dA, the inner form factor by Lambert's contour formula
    (exact), the outer integral adaptively to `rtol` relative (see the module docstring); Howell's
    closed forms are met to a few 1e-7 at any proportions (a plate 1000 times closer than it is
    wide takes seconds: its edges' boundary layer is that thin). Polygons are (k, 3) vertex arrays, planar and convex.
    Each is one-sided, its front given by its counter-clockwise vertex order (contract §2); a
    polygon whose front faces wholly away from the other is turned round, so the vertex order
    need not be chosen to make the two face each other (it decides only for a polygon that straddles
    the other's plane). Only the part of each polygon in front of the other's plane counts.
    """
    p, n_p, area_p, size_p = _as_polygon(polygon_from, "polygon_from")
    q, n_q, _, size_q = _as_polygon(polygon_to, "polygon_to")
    tol = 1e-9 * max(size_p, size_q)
    d_q = (q - p.mean(axis=0)) @ n_p
    d_p = (p - q.mean(axis=0)) @ n_q
    if np.all(np.abs(d_q) <= tol) or np.all(np.abs(d_p) <= tol):
        return 0.0  # coplanar: neither sees the other
    if d_q.max() <= tol:
        n_p = -n_p
    if d_p.max() <= tol:
        n_q = -n_q
        q = q[::-1]
    p_front = clip_polygon(p, n_q, q[0])
    q_front = clip_polygon(q, n_p, p[0])
    if len(p_front) < 3 or len(q_front) < 3:
        return 0.0
    if polygon_normal_area(p_front)[1] <= 0 or polygon_normal_area(q_front)[1] <= 0:
        return 0.0
    v0, v1, v2 = _square_pieces(p_front, n_p)
    integral = _adaptive_integral(v0, v1, v2, lambda x: point_form_factor(x, n_p, q_front), rtol)
    return float(max(integral, 0.0) / area_p)


# --- JAX kernels (float32 on the accelerator) -------------------------------------------------------

def _lambert(x, n, poly):
    """Lambert's contour formula, F(x → poly), broadcasting x (..., 3), n (..., 3), poly (..., K, 3).

    Written edge by edge on components so that XLA fuses it into one loop (10× faster on CPU than
    the vectorised cross products).
    """
    k_count = poly.shape[-2]
    ax = [poly[..., k, 0] - x[..., 0] for k in range(k_count)]
    ay = [poly[..., k, 1] - x[..., 1] for k in range(k_count)]
    az = [poly[..., k, 2] - x[..., 2] for k in range(k_count)]
    total = 0.0
    for k in range(k_count):
        m = (k + 1) % k_count
        cx = ay[k] * az[m] - az[k] * ay[m]
        cy = az[k] * ax[m] - ax[k] * az[m]
        cz = ax[k] * ay[m] - ay[k] * ax[m]
        cn2 = cx * cx + cy * cy + cz * cz
        inv = jax.lax.rsqrt(jnp.maximum(cn2, jnp.finfo(cn2.dtype).tiny))
        theta = jnp.arctan2(cn2 * inv, ax[k] * ax[m] + ay[k] * ay[m] + az[k] * az[m])
        total = total + jnp.where(cn2 > 0, (cx * n[..., 0] + cy * n[..., 1] + cz * n[..., 2]) * theta * inv, 0.0)
    return -total / (2.0 * math.pi)


def _clip_quad(poly, normal, point):
    """Clip polygons (..., 4, 3) to (p − point)·normal ≥ 0; returns (..., 5, 3), the clipped
    polygon with its last vertex repeated to fill 5 (Sutherland–Hodgman with a fixed output size)."""
    d = jnp.sum((poly - point[..., None, :]) * normal[..., None, :], axis=-1)  # (..., 4)
    poly = jnp.broadcast_to(poly, d.shape + (3,))
    d_next = jnp.roll(d, -1, axis=-1)
    p_next = jnp.roll(poly, -1, axis=-2)
    inside = d >= 0
    crosses = inside != (d_next >= 0)
    denom = jnp.where(crosses, d - d_next, 1.0)
    cut = poly + (d / denom)[..., None] * (p_next - poly)
    # candidates in contour order: vertex k (if inside), then the crossing on edge k (if any)
    cand = jnp.stack([poly, cut], axis=-2).reshape(poly.shape[:-2] + (8, 3))
    valid = jnp.stack([inside, crosses], axis=-1).reshape(d.shape[:-1] + (8,))
    slot = jnp.cumsum(valid, axis=-1) - 1
    count = slot[..., -1] + 1
    last = jnp.maximum(count - 1, 0)
    outs = []
    for s in range(5):
        take = valid & (slot == jnp.minimum(s, last)[..., None])
        outs.append(jnp.sum(jnp.where(take[..., None], cand, 0.0), axis=-2))
    return jnp.stack(outs, axis=-2)


class PatchArrays(NamedTuple):
    """What the kernels read of a set of patches (or of points, as patches of zero size)."""

    corners: jax.Array  # (N, 4, 3)
    normal: jax.Array  # (N, 3)
    centroid: jax.Array  # (N, 3)
    points: jax.Array  # (N, Q, 3) quadrature points
    weights: jax.Array  # (N, Q) quadrature weights, summing to 1 over the patch
    is_triangle: jax.Array  # (N,) bool
    sphere_center: jax.Array  # (N, 3)
    sphere_radius: jax.Array  # (N,) > 0: lift ray end points onto this sphere


def quadrature(corners, order):
    """Gauss–Legendre order×order points and area weights of the bilinear map of each patch's
    corners (P, 4, 3): x(s,t) = (1−s)(1−t)c0 + s(1−t)c1 + st c2 + (1−s)t c3; weights sum to 1."""
    g, w = _gauss_legendre_01(order)
    s, t = np.meshgrid(g, g, indexing="ij")
    s, t, w2 = s.ravel(), t.ravel(), np.outer(w, w).ravel()
    c0, c1, c2, c3 = (corners[:, k][:, None, :] for k in range(4))
    S, T = s[None, :, None], t[None, :, None]
    x = (1 - S) * (1 - T) * c0 + S * (1 - T) * c1 + S * T * c2 + (1 - S) * T * c3
    ds = (1 - T) * (c1 - c0) + T * (c2 - c3)
    dt = (1 - S) * (c3 - c0) + S * (c2 - c1)
    jac = np.linalg.norm(np.cross(ds, dt), axis=-1) * w2[None, :]
    total = jac.sum(axis=1, keepdims=True)
    return x, jac / np.where(total > 0, total, 1.0)


def patch_arrays(mesh: PatchMesh, order=2, dtype=jnp.float32, pad_to=1) -> PatchArrays:
    x, w = quadrature(mesh.corners, order)
    return _pad(PatchArrays(mesh.corners, mesh.normal, mesh.centroid, x, w, mesh.is_triangle,
                            mesh.sphere_center, mesh.sphere_radius), pad_to, dtype)


def point_arrays(points, normals, sphere_center=None, sphere_radius=None, dtype=jnp.float32, pad_to=1,
                 order=2):
    """Points as patches of zero size (for gathering at vertices); `order` only sets the number of
    (repeated, zero-weight) quadrature slots, so the compiled kernels of patches serve points too."""
    points = np.asarray(points, np.float64)
    n = len(points)
    q = order * order
    sc = np.zeros((n, 3)) if sphere_center is None else sphere_center
    sr = np.zeros(n) if sphere_radius is None else sphere_radius
    w = np.zeros((n, q))
    w[:, 0] = 1.0
    return _pad(PatchArrays(np.repeat(points[:, None], 4, axis=1), normals, points,
                            np.repeat(points[:, None], q, axis=1), w, np.zeros(n, bool), sc, sr), pad_to, dtype)


def _pad(arrays, multiple, dtype):
    n = arrays.corners.shape[0]
    total = -(-n // multiple) * multiple

    def pad(a):
        a = np.asarray(a)
        if total > n:
            a = np.concatenate([a, np.zeros((total - n,) + a.shape[1:], a.dtype)])
        return jnp.asarray(a, dtype if np.issubdtype(a.dtype, np.floating) else a.dtype)

    return PatchArrays(*(pad(a) for a in arrays))


@partial(jax.jit, static_argnames=())
def _unoccluded_tile(src: PatchArrays, dst: PatchArrays, front_tol):
    """F_ij without occlusion for i in src (I), j in dst (J): (I, J)."""
    clipped = _clip_quad(dst.corners[None, :], src.normal[:, None], src.centroid[:, None])  # (I, J, 5, 3)
    height = jnp.sum((src.points[:, None] - dst.centroid[None, :, None]) * dst.normal[None, :, None], axis=-1)
    lam = _lambert(src.points[:, None, :, :], src.normal[:, None, None, :], clipped[:, :, None, :, :])
    seen = (height > front_tol) & (lam > 0)  # x in front of j (one-sided j), j in front of x
    return jnp.sum(jnp.where(seen, lam, 0.0) * src.weights[:, None, :], axis=-1)


def unoccluded_form_factors(src: PatchArrays, dst: PatchArrays, n_src, n_dst, front_tol, tile=256,
                            progress=False, desc="form factors", skip=()):
    """Dense (n_src, n_dst) float32 matrix of unoccluded form factors, tile by tile; tiles (i0, j0)
    in `skip` are known to be 0."""
    out = np.zeros((n_src, n_dst), np.float32)
    rows = range(0, n_src, tile)
    bar = _bar(progress, len(rows) * len(range(0, n_dst, tile)), desc)
    tol = jnp.asarray(front_tol, src.corners.dtype)
    for i0 in rows:
        s = jax.tree_util.tree_map(lambda a: a[i0:i0 + tile], src)
        for j0 in range(0, n_dst, tile):
            if (i0, j0) in skip:
                if bar:
                    bar.update(1)
                continue
            d = jax.tree_util.tree_map(lambda a: a[j0:j0 + tile], dst)
            block = np.asarray(_unoccluded_tile(s, d, tol))
            out[i0:i0 + tile, j0:j0 + tile] = block[: min(tile, n_src - i0), : min(tile, n_dst - j0)]
            if bar:
                bar.update(1)
    if bar:
        bar.close()
    return out


def _bar(progress, total, desc):
    if not progress or total <= 1:
        return None
    from gi_oracle.progress import progress as progress_bar

    return progress_bar(total=total, desc=desc)


# --- visibility by shadow rays ------------------------------------------------------------------

RAYS_PER_CALL = 8192  # shadow rays per call of the compiled ray caster (one compilation for all)
MATRIX_SOURCE_RAY_BUDGET = 8.0e6  # fewer rays per emitter pair where emitter pairs would need more


def _sample_patch(corners, is_triangle, normal, sphere_center, sphere_radius, u):
    """Points on patches (N,) at unit-square samples u (N, R, 2), area-uniform on triangles, and
    the normals there; a patch of a tessellated sphere is lifted onto the true sphere, which is
    what rays see."""
    c = corners
    tri = is_triangle[:, None, None]
    s, t = u[..., 0:1], u[..., 1:2]
    quad = ((1 - s) * (1 - t) * c[:, None, 0] + s * (1 - t) * c[:, None, 1] + s * t * c[:, None, 2]
            + (1 - s) * t * c[:, None, 3])
    r = jnp.sqrt(s)
    triangle = (1 - r) * c[:, None, 0] + r * (1 - t) * c[:, None, 1] + r * t * c[:, None, 2]
    x = jnp.where(tri, triangle, quad)
    center = sphere_center[:, None]
    radius = sphere_radius[:, None, None]
    radial = x - center
    rn = jnp.sqrt(jnp.sum(radial * radial, axis=-1, keepdims=True))
    unit = radial / jnp.where(rn > 0, rn, 1.0)
    on_sphere = radius > 0
    x = jnp.where(on_sphere, center + radius * unit, x)
    n = jnp.where(on_sphere, unit, normal[:, None])
    return x, n


def _strata(key, n, rays):
    """Jittered stratified unit-square samples (n, rays, 2) on a √rays × √rays grid (rays a square)."""
    side = int(round(math.sqrt(rays)))
    k = jnp.arange(rays)
    cell = jnp.stack([k % side, k // side], axis=-1).astype(jnp.float32)
    return (cell[None] + jax.random.uniform(key, (n, rays, 2))) / side


@partial(jax.jit, static_argnames=("rays",))
def _shadow_rays(a, b, eps, key, rays):
    """Shadow rays (origin, direction, t_max), each (N·rays, ...), between stratified points of the
    patches a and b (tuples of per-pair corners, is_triangle, normal, sphere centre and radius)."""
    k1, k2, k3 = jax.random.split(key, 3)
    n = a[0].shape[0]
    ua = _strata(k1, n, rays)
    # pair the strata of the two patches in a random order (a Latin pairing per pair)
    perm = jnp.argsort(jax.random.uniform(k3, (n, rays)), axis=-1)
    ub = jnp.take_along_axis(_strata(k2, n, rays), perm[..., None], axis=1)
    xa, na = _sample_patch(*a, ua)
    xb, nb = _sample_patch(*b, ub)
    o = xa + eps * na
    d = xb + eps * nb - o
    dist = jnp.sqrt(jnp.sum(d * d, axis=-1))
    d = d / jnp.where(dist > 0, dist, 1.0)[..., None]
    return o.reshape(-1, 3), d.reshape(-1, 3), jnp.maximum(dist - eps, 0.0).reshape(-1)


@jax.jit
def _occluded(scene, o, d, t_max):
    from .intersection import occluded

    return occluded(scene, o, d, t_max)


def cast_shadow_rays(scene, o, d, t_max):
    """occluded(scene, o, d, t_max) for any number of rays, RAYS_PER_CALL at a time (NumPy bool)."""
    n = len(o)
    out = np.zeros(n, bool)
    dtype = scene.tri_v0.dtype
    for s in range(0, n, RAYS_PER_CALL):
        m = min(RAYS_PER_CALL, n - s)
        pad = lambda x: np.concatenate([x[s:s + m], np.repeat(x[s + m - 1:s + m], RAYS_PER_CALL - m, 0)])
        r = _occluded(scene, jnp.asarray(pad(o), dtype), jnp.asarray(pad(d), dtype), jnp.asarray(pad(t_max), dtype))
        out[s:s + m] = np.asarray(r)[:m]
    return out


def _patch_fields(arrays: PatchArrays, idx):
    return tuple(np.asarray(x)[idx] for x in (arrays.corners, arrays.is_triangle, arrays.normal,
                                              arrays.sphere_center, arrays.sphere_radius))


def visibility(scene, a_arr, b_arr, ia, ib, rays, seed=0, progress=False, desc="visibility"):
    """V (len(ia),): the fraction of `rays` unoccluded shadow rays between patches a_arr[ia] and
    b_arr[ib] (module docstring), RAYS_PER_CALL rays at a time."""
    ia = np.asarray(ia, np.int64)
    ib = np.asarray(ib, np.int64)
    n = len(ia)
    out = np.ones(n, np.float32)
    if n == 0:
        return out
    chunk = max(1, RAYS_PER_CALL // rays)
    key = jax.random.PRNGKey(seed)
    eps = jnp.asarray(scene.epsilon)
    starts = range(0, n, chunk)
    bar = _bar(progress, len(starts), desc)
    for c, s in enumerate(starts):
        m = min(chunk, n - s)
        sel_a = np.concatenate([ia[s:s + m], np.repeat(ia[s + m - 1], chunk - m)])
        sel_b = np.concatenate([ib[s:s + m], np.repeat(ib[s + m - 1], chunk - m)])
        o, d, t_max = _shadow_rays(_patch_fields(a_arr, sel_a), _patch_fields(b_arr, sel_b), eps,
                                   jax.random.fold_in(key, c), rays)
        blocked = np.asarray(_occluded(scene, o, d, t_max)) if o.shape[0] == RAYS_PER_CALL else \
            cast_shadow_rays(scene, np.asarray(o), np.asarray(d), np.asarray(t_max))
        out[s:s + m] = 1.0 - blocked.reshape(chunk, rays).mean(axis=1)[:m]
        if bar:
            bar.update(1)
    if bar:
        bar.close()
    return out


def occluder_scene(scene, dtype=jnp.float32):
    """The scene's shadow-ray scene, less the triangles lying in a face of its convex hull.

    A segment between two points of a convex set lies in it, so it can meet a triangle in a face of
    the hull only at the boundary; every shadow ray here runs between points of the hull (offset
    inwards), so those triangles never block one. Returns (scene, has_occluders).
    """
    from scipy.spatial import ConvexHull, QhullError

    from . import bvh as bvh_builder
    from .intersection import BRUTE_FORCE_MAX_TRIANGLES
    from .scene import BVH, astype

    v0, v1, v2 = (np.asarray(a, np.float64) for a in (scene.tri_v0, scene.tri_v1, scene.tri_v2))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    real = area > 0
    radius = np.asarray(scene.sphere_radius, np.float64)
    centers = np.asarray(scene.sphere_center, np.float64)
    pts = [v0[real], v1[real], v2[real]]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    for c, r in zip(centers, radius):
        if r > 0:
            pts.append(c + r * corners)
    pts = np.concatenate(pts)
    keep = real.copy()
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) if len(pts) else 1.0
    try:
        hull = ConvexHull(pts)
        eq = hull.equations  # n·x + d = 0 on a face, n outward
        tol = 1e-6 * extent
        on_face = np.zeros(len(v0), bool)
        for e in eq:
            dist = np.stack([v0 @ e[:3] + e[3], v1 @ e[:3] + e[3], v2 @ e[:3] + e[3]])
            on_face |= np.all(np.abs(dist) <= tol, axis=0)
        keep &= ~on_face
    except (QhullError, ValueError):
        pass  # flat or tiny scenes: keep every triangle
    has_spheres = bool(np.any(radius > 0))
    idx = np.nonzero(keep)[0]
    has_occluders = len(idx) > 0 or has_spheres
    if len(idx) == 0:
        tv0 = tv1 = tv2 = np.zeros((1, 3))
        tm = np.zeros(1, np.int32)
        tvel = np.zeros((1, 3))
    else:
        tv0, tv1, tv2 = v0[idx], v1[idx], v2[idx]
        tm = np.asarray(scene.tri_material)[idx]
        tvel = np.asarray(scene.tri_velocity)[idx]
    if len(tv0) > BRUTE_FORCE_MAX_TRIANGLES:
        order, lo, hi, first, count = bvh_builder.build_bvh(tv0, tv1, tv2)
        tv0, tv1, tv2, tm, tvel = tv0[order], tv1[order], tv2[order], tm[order], tvel[order]
    else:
        lo, hi, first, count = bvh_builder.empty_bvh()
    shadow = scene._replace(tri_v0=tv0, tri_v1=tv1, tri_v2=tv2, tri_material=np.asarray(tm, np.int32),
                            tri_velocity=tvel,
                            bvh=BVH(lo, hi, np.asarray(first, np.int32), np.asarray(count, np.int32)))
    return astype(shadow, dtype), has_occluders


# --- the scene's form-factor matrix ------------------------------------------------------------

def patch_bounds(mesh: PatchMesh, pad=0.0):
    """Axis-aligned bounds (lo, hi) of each patch, and of its sphere for a sphere's patch (whose
    ray end points are lifted onto the sphere), widened by `pad`."""
    lo = mesh.corners.min(axis=1)
    hi = mesh.corners.max(axis=1)
    on_sphere = mesh.sphere_radius > 0
    r = mesh.sphere_radius[:, None]
    lo = np.where(on_sphere[:, None], np.minimum(lo, mesh.sphere_center - r), lo)
    hi = np.where(on_sphere[:, None], np.maximum(hi, mesh.sphere_center + r), hi)
    return lo - pad, hi + pad


def occluder_bounds(shadow):
    """Bounds (K, 3), (K, 3) of the triangles and spheres of a shadow-ray scene."""
    v = np.stack([np.asarray(shadow.tri_v0), np.asarray(shadow.tri_v1), np.asarray(shadow.tri_v2)], axis=1)
    real = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 0
    lo, hi = [v[real].min(axis=1)], [v[real].max(axis=1)]
    r = np.asarray(shadow.sphere_radius)
    c = np.asarray(shadow.sphere_center)
    lo.append((c - r[:, None])[r > 0])
    hi.append((c + r[:, None])[r > 0])
    return np.concatenate(lo).astype(np.float64), np.concatenate(hi).astype(np.float64)


def merge_boxes(lo, hi):
    """Unions of overlapping boxes (the triangles of one block become one box): fewer, as tight."""
    lo, hi = np.array(lo), np.array(hi)
    while len(lo) > 1:
        overlap = np.all((lo[:, None] <= hi[None]) & (hi[:, None] >= lo[None]), axis=2)
        np.fill_diagonal(overlap, False)
        if not overlap.any():
            break
        i, j = np.argwhere(overlap)[0]
        lo[i], hi[i] = np.minimum(lo[i], lo[j]), np.maximum(hi[i], hi[j])
        lo, hi = np.delete(lo, j, axis=0), np.delete(hi, j, axis=0)
    return lo, hi


def may_be_occluded(center_a, radius_a, center_b, radius_b, occ_lo, occ_hi, chunk=65536):
    """False where no occluder can block any segment between two patches: every such segment lies
    within r = max(r_a, r_b) of the segment between their centres (r_a bounds patch a around its
    centre), so the pair is clear when that segment misses every occluder box widened by r (slab
    test). Such a pair needs no shadow ray."""
    out = np.zeros(len(center_a), bool)
    if len(occ_lo) == 0:
        return out
    for s in range(0, len(center_a), chunk):
        a = center_a[s:s + chunk, None, :]
        d = center_b[s:s + chunk, None, :] - a
        r = np.maximum(radius_a[s:s + chunk], radius_b[s:s + chunk])[:, None, None]
        lo, hi = occ_lo[None] - r, occ_hi[None] + r
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0, t1 = (lo - a) * inv, (hi - a) * inv
        parallel = d == 0
        inside = (a >= lo) & (a <= hi)
        t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
        t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
        enter = np.max(t_near, axis=2)
        leave = np.min(t_far, axis=2)
        out[s:s + chunk] = np.any((enter <= leave) & (leave >= 0) & (enter <= 1), axis=1)
    return out


def patch_spheres(mesh: PatchMesh, pad=0.0):
    """Centre and radius of a ball holding each patch (its whole sphere for a sphere's patch)."""
    center = mesh.centroid.copy()
    radius = np.linalg.norm(mesh.corners - center[:, None], axis=2).max(axis=1)
    on_sphere = mesh.sphere_radius > 0
    center[on_sphere] = mesh.sphere_center[on_sphere]
    radius[on_sphere] = mesh.sphere_radius[on_sphere]
    return center, radius + pad


def blind_tiles(mesh: PatchMesh, tile, tol):
    """(I, J) tiles in which no patch j lies in front of any patch i's plane: F = 0 there."""
    p = mesh.num_patches
    out = set()
    for i0 in range(0, p, tile):
        n = mesh.normal[i0:i0 + tile]
        c = mesh.centroid[i0:i0 + tile]
        for j0 in range(0, p, tile):
            corners = mesh.corners[j0:j0 + tile].reshape(-1, 3)
            height = corners @ n.T - np.sum(n * c, axis=1)[None, :]
            if height.max() <= tol:
                out.add((i0, j0))
    return out


def form_factor_matrix(mesh: PatchMesh, scene, *, order=2, rays=1, source_rays=16, sources=None,
                       tile=256, seed=0, progress=False, dtype=jnp.float32):
    """F (P, P) float32: unoccluded form factors (order×order Gauss on each source patch, Lambert's
    formula to each target) times shadow-ray visibility (module docstring). `sources`: (P,) bool,
    patches whose pairs get `source_rays` rays (emitters); `scene` is the loaded scene's Scene.

    A pair that no occluder can come between (`may_be_occluded`) is visible without a ray; tiles of
    patches that all face away from each other (one wall's own patches) are not computed.
    """
    p = mesh.num_patches
    arrays = patch_arrays(mesh, order, dtype, pad_to=tile)
    extent = _extent(mesh)
    F = unoccluded_form_factors(arrays, arrays, p, p, FRONT_TOLERANCE * extent, tile, progress,
                                skip=blind_tiles(mesh, tile, FRONT_TOLERANCE * extent))
    np.fill_diagonal(F, 0.0)  # a planar patch does not see itself
    shadow, has_occluders = occluder_scene(scene, dtype)
    if not has_occluders:
        return F
    eps = float(np.asarray(scene.epsilon))
    center, radius = patch_spheres(mesh, 2 * eps)
    occ_lo, occ_hi = occluder_bounds(shadow)
    sources = np.zeros(p, bool) if sources is None else np.asarray(sources, bool)
    # where most patches emit (a furnace), their pairs are no longer the few that make the shadows
    while source_rays > rays and 0.5 * np.count_nonzero(sources) * p * source_rays > MATRIX_SOURCE_RAY_BUDGET:
        source_rays = max(rays, (math.isqrt(source_rays) - 1) ** 2)
    for rows in range(0, p, 4 * tile):  # pairs i < j that see each other, a band of rows at a time
        r1 = min(p, rows + 4 * tile)
        seen = (F[rows:r1] > 0) | (F[:, rows:r1].T > 0)
        i, j = np.nonzero(np.triu(seen, k=rows + 1))  # j > i
        i = i + rows
        near = may_be_occluded(center[i], radius[i], center[j], radius[j], occ_lo, occ_hi)
        i, j = i[near], j[near]
        src = sources[i] | sources[j]
        for mask, r in ((~src, rays), (src, source_rays)):
            if not np.any(mask):
                continue
            v = visibility(shadow, arrays, arrays, i[mask], j[mask], r, seed=seed + rows * 7 + r,
                           progress=progress, desc=f"visibility ({r} rays/pair)")
            F[i[mask], j[mask]] *= v
            F[j[mask], i[mask]] *= v
    return F


# --- points inside closed objects (the floor under a block) ----------------------------------

BURIED_TILT_DEG = 60.0


@jax.jit
def _back_face_hits(scene, o, d):
    from .intersection import closest_hit, surface_at

    hit = closest_hit(scene, o, d)
    sp = surface_at(scene, o, d, hit)
    return jnp.isfinite(hit.t) & (jnp.sum(d * sp.normal, axis=-1) > 0)


def buried(scene, points, normals, dtype=jnp.float32, chunk=RAYS_PER_CALL):
    """True for points inside a closed object (a patch of the floor under a block): every one of
    five rays from x + ε n (along n, and four tilted by 60° around it) first meets the back of a
    surface. Such points are never seen and receive nothing; they are left out of a patch's
    radiosity and of the vertices' averages."""
    from .scene import astype

    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    n = len(points)
    if n == 0:
        return np.zeros(0, bool)
    helper = np.where(np.abs(normals[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    c, s_ = math.cos(math.radians(BURIED_TILT_DEG)), math.sin(math.radians(BURIED_TILT_DEG))
    dirs = np.stack([normals] + [c * normals + s_ * t for t in (t1, -t1, t2, -t2)], axis=1)  # (n, 5, 3)
    eps = float(np.asarray(scene.epsilon))
    o = np.repeat((points + eps * normals)[:, None], 5, axis=1).reshape(-1, 3)
    d = dirs.reshape(-1, 3)
    full = astype(scene, dtype)
    out = np.zeros(len(o), bool)
    for k in range(0, len(o), chunk):
        m = min(chunk, len(o) - k)
        oo = np.concatenate([o[k:k + m], np.repeat(o[k + m - 1:k + m], chunk - m, 0)])
        dd = np.concatenate([d[k:k + m], np.repeat(d[k + m - 1:k + m], chunk - m, 0)])
        out[k:k + m] = np.asarray(_back_face_hits(full, jnp.asarray(oo, dtype), jnp.asarray(dd, dtype)))[:m]
    return out.reshape(n, 5).all(axis=1)


def exposed_fraction(mesh: PatchMesh, scene, samples=4, dtype=jnp.float32):
    """Share of each patch not buried inside a closed object, from samples × samples points."""
    g = (np.arange(samples) + 0.5) / samples
    s, t = np.meshgrid(g, g, indexing="ij")
    s, t = s.ravel()[None, :, None], t.ravel()[None, :, None]
    c = mesh.corners
    quad = (1 - s) * (1 - t) * c[:, None, 0] + s * (1 - t) * c[:, None, 1] + s * t * c[:, None, 2] + (1 - s) * t * c[:, None, 3]
    r = np.sqrt(s)
    tri = (1 - r) * c[:, None, 0] + r * (1 - t) * c[:, None, 1] + r * t * c[:, None, 2]
    x = np.where(mesh.is_triangle[:, None, None], tri, quad)
    normal = np.repeat(mesh.normal[:, None], x.shape[1], axis=1)
    on_sphere = mesh.sphere_radius > 0
    if np.any(on_sphere):
        radial = x - mesh.sphere_center[:, None]
        unit = radial / np.maximum(np.linalg.norm(radial, axis=-1, keepdims=True), 1e-300)
        x = np.where(on_sphere[:, None, None], mesh.sphere_center[:, None] + mesh.sphere_radius[:, None, None] * unit, x)
        normal = np.where(on_sphere[:, None, None], unit, normal)
    inside = buried(scene, x.reshape(-1, 3), normal.reshape(-1, 3), dtype).reshape(x.shape[:2])
    return 1.0 - inside.mean(axis=1)


def _extent(mesh):
    pts = mesh.corners.reshape(-1, 3)
    return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) or 1.0


def point_lights_irradiance(points, normals, weights, scene, dtype=jnp.float32, lift=None):
    """Mean over each set of points (N, Q, 3) of the point lights' irradiance I·cos θ/d² (or I·cos θ
    without falloff) with a shadow ray to each light: (N, 3)."""
    lights = scene.lights
    count = int(np.asarray(lights.count))
    n, q = points.shape[:2]
    if count == 0:
        return np.zeros((n, 3))
    shadow, has_occluders = occluder_scene(scene, dtype)
    eps = float(np.asarray(scene.epsilon))
    total = np.zeros((n, 3))
    for k in range(count):
        pos = np.asarray(lights.position)[k]
        intensity = np.asarray(lights.intensity)[k]
        to_light = pos - points
        dist = np.linalg.norm(to_light, axis=-1)
        d = to_light / np.where(dist > 0, dist, 1.0)[..., None]
        cos = np.maximum(np.sum(d * normals[:, None, :], axis=-1), 0.0)
        falloff = 1.0 / np.maximum(dist, 1e-30) ** 2 if bool(np.asarray(lights.inverse_square)[k]) else 1.0
        lit = cos > 0
        if has_occluders:  # the shadow ray starts ε off the surface (contract §4)
            o = points + eps * normals[:, None, :]
            ray = pos - o
            length = np.linalg.norm(ray, axis=-1)
            blocked = cast_shadow_rays(shadow, o.reshape(-1, 3), (ray / np.maximum(length, 1e-300)[..., None]).reshape(-1, 3),
                                       np.maximum(length - eps, 0.0).reshape(-1))
            lit &= ~blocked.reshape(lit.shape)
        e = np.where(lit, cos * falloff, 0.0)
        total += np.sum(e * weights, axis=1)[:, None] * intensity[None, :]
    return total


# --- solvers ----------------------------------------------------------------------------------

class SolveResult(NamedTuple):
    radiosity: jax.Array  # (P, C)
    residual: jax.Array  # () max |E + ρ F B − B| / max |B|
    iterations: jax.Array  # () sweeps (Jacobi, Gauss–Seidel) or shots (progressive)


@jax.jit
def residual(F, rho, E, B):
    """Relative residual of the radiosity equation: max |E + ρ ⊙ F B − B| / max |B|."""
    r = E + rho * (F @ B) - B
    return jnp.max(jnp.abs(r)) / jnp.maximum(jnp.max(jnp.abs(B)), jnp.finfo(B.dtype).tiny)


@partial(jax.jit, static_argnames=("max_iterations",))
def jacobi(F, rho, E, tol=DEFAULT_TOLERANCE, max_iterations=10000) -> SolveResult:
    """Jacobi iteration B ← E + ρ ⊙ (F B) from B = E, until the change is below tol × max |B|.

    Converges for ρ < 1 (ρ F is a contraction when rows sum to at most 1), error × max ρ per sweep.
    """

    def cond(state):
        _, k, change = state
        return (k < max_iterations) & (change > tol)

    def body(state):
        B, k, _ = state
        new = E + rho * (F @ B)
        change = jnp.max(jnp.abs(new - B)) / jnp.maximum(jnp.max(jnp.abs(new)), jnp.finfo(B.dtype).tiny)
        return new, k + 1, change

    B, k, _ = jax.lax.while_loop(cond, body, (E, jnp.int32(0), jnp.asarray(jnp.inf, E.dtype)))
    return SolveResult(B, residual(F, rho, E, B), k)


@partial(jax.jit, static_argnames=("max_iterations",))
def gauss_seidel(F, rho, E, tol=DEFAULT_TOLERANCE, max_iterations=10000) -> SolveResult:
    """Gauss–Seidel: each sweep sets B_i = (E_i + ρ_i Σ_{j≠i} F_ij B_j) / (1 − ρ_i F_ii) in turn,
    using the B_j already updated in the sweep; stops when a sweep changes B by under tol × max |B|."""
    p = F.shape[0]
    diag = jnp.diagonal(F)

    def row(i, B):
        f = jax.lax.dynamic_index_in_dim(F, i, keepdims=False)
        gathered = f @ B - diag[i] * B[i]
        return B.at[i].set((E[i] + rho[i] * gathered) / (1.0 - rho[i] * diag[i]))

    def cond(state):
        _, k, change = state
        return (k < max_iterations) & (change > tol)

    def body(state):
        B, k, _ = state
        new = jax.lax.fori_loop(0, p, row, B)
        change = jnp.max(jnp.abs(new - B)) / jnp.maximum(jnp.max(jnp.abs(new)), jnp.finfo(B.dtype).tiny)
        return new, k + 1, change

    B, k, _ = jax.lax.while_loop(cond, body, (E, jnp.int32(0), jnp.asarray(jnp.inf, E.dtype)))
    return SolveResult(B, residual(F, rho, E, B), k)


class ShootingState(NamedTuple):
    radiosity: jax.Array  # (P, C) B
    unshot: jax.Array  # (P, C) ΔB
    shots: jax.Array  # ()


def _shoot(FT, rho, area, state: ShootingState) -> ShootingState:
    """One Southwell step: the patch with the most unshot power ΔB_i A_i shoots it to every j."""
    power = jnp.sum(state.unshot, axis=-1) * area
    i = jnp.argmax(power)
    shot = state.unshot[i]
    delta = rho * jax.lax.dynamic_index_in_dim(FT, i, keepdims=False)[:, None] * shot[None, :]  # ρ_j F_ji ΔB_i
    unshot = (state.unshot + delta).at[i].set(delta[i])
    return ShootingState(state.radiosity + delta, unshot, state.shots + 1)


def unshot_fraction(state: ShootingState, area):
    """Σ ΔB_j A_j / Σ B_j A_j: how much of the radiosity is still to be shot."""
    total = jnp.sum(state.radiosity * area[:, None])
    return jnp.sum(state.unshot * area[:, None]) / jnp.maximum(total, jnp.finfo(total.dtype).tiny)


def ambient_term(state: ShootingState, rho, area):
    """Cohen et al. 1988: ambient = (Σ ΔB_j A_j / Σ A_j) / (1 − ρ̄), ρ̄ the area-weighted mean ρ."""
    a = area[:, None]
    rho_mean = jnp.sum(rho * a, axis=0) / jnp.sum(area)
    unshot_mean = jnp.sum(state.unshot * a, axis=0) / jnp.sum(area)
    return unshot_mean / jnp.maximum(1.0 - rho_mean, 1e-6)


def displayed(state: ShootingState, rho, area):
    """B_i + ρ_i · ambient: the progressive solution as shown after each pass."""
    return state.radiosity + rho * ambient_term(state, rho, area)[None, :]


@partial(jax.jit, static_argnames=("max_shots",))
def progressive_refinement(F, rho, E, area, tol=DEFAULT_TOLERANCE, max_shots=1000000) -> SolveResult:
    """Southwell progressive refinement (shooting) from B = ΔB = E until the unshot fraction
    Σ ΔB A / Σ B A is below tol (module docstring); `iterations` counts the shots."""
    FT = F.T

    def cond(state):
        return (state.shots < max_shots) & (unshot_fraction(state, area) > tol)

    state = jax.lax.while_loop(cond, lambda s: _shoot(FT, rho, area, s), ShootingState(E, E, jnp.int32(0)))
    return SolveResult(state.radiosity, residual(F, rho, E, state.radiosity), state.shots)


@jax.jit
def shoot_pass(F, rho, area, state: ShootingState, shots):
    """`shots` Southwell steps from `state` (one pass of the lecture's "slow pictures")."""
    FT = F.T
    return jax.lax.fori_loop(0, shots, lambda _, s: _shoot(FT, rho, area, s), state)


def progressive_passes(F, rho, E, area, shots_per_pass):
    """Displayed radiosity (B + ρ·ambient) before any shot and after each pass, pass k making
    shots_per_pass[k] shots: a list of (P, C) NumPy arrays, and the final ShootingState."""
    F, rho, E, area = (jnp.asarray(a, jnp.float32) for a in (F, rho, E, area))
    state = ShootingState(E, E, jnp.int32(0))
    out = [np.asarray(displayed(state, rho, area))]
    for shots in shots_per_pass:
        state = shoot_pass(F, rho, area, state, jnp.int32(shots))
        out.append(np.asarray(displayed(state, rho, area)))
    return out, state


def solve(F, rho, E, area=None, solver="gauss-seidel", tol=DEFAULT_TOLERANCE, max_iterations=None) -> SolveResult:
    """Solve B = E + ρ F B by `solver` (one of SOLVERS); arrays (P, P), (P, C), (P, C), (P,)."""
    F = jnp.asarray(F)
    rho = jnp.asarray(rho, F.dtype)
    E = jnp.asarray(E, F.dtype)
    if solver == "jacobi":
        return jacobi(F, rho, E, tol, max_iterations or 10000)
    if solver == "gauss-seidel":
        return gauss_seidel(F, rho, E, tol, max_iterations or 10000)
    if solver == "progressive":
        area = jnp.asarray(np.ones(F.shape[0]) if area is None else area, F.dtype)
        return progressive_refinement(F, rho, E, area, tol, max_iterations or 200 * F.shape[0] + 1000)
    raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")


# --- a scene's system and its solution --------------------------------------------------------

class RadiositySystem(NamedTuple):
    """The linear system of a meshed scene: B = E + ρ F B (NumPy arrays)."""

    mesh: PatchMesh
    form_factors: np.ndarray  # (P, P) float32
    reflectance: np.ndarray  # (P, C) ρ
    emission: np.ndarray  # (P, C) E: π·Le plus ρ × point lights' irradiance
    emitted: np.ndarray  # (P, C) π·Le alone
    light_irradiance: np.ndarray  # (P, C) point lights' direct irradiance (0 without point lights)
    sources: np.ndarray  # (P,) bool: patches that emit
    exposed: np.ndarray  # (P,) share of each patch outside closed objects (1 almost everywhere)
    seconds: float  # time to compute the form factors

    @property
    def area(self):
        """Exposed area of each patch, A_i · exposed_i: what emits, receives and reciprocity weighs."""
        return self.mesh.area * self.exposed


def build_system(loaded, mesh: PatchMesh, *, order=2, rays=1, source_rays=16, seed=0, progress=False,
                 dtype=jnp.float32) -> RadiositySystem:
    """Form factors, reflectances and emission of a LoadedScene meshed as `mesh`.

    A patch partly inside a closed object (the floor under a block) has its row divided by its
    exposed share f_i (from 4 × 4 points tested by `buried`): its shadow rays from buried points
    are all blocked, so F_ij/f_i is the form factor of its exposed part, whose radiosity B_i then
    is; the others see that part only, through their own shadow rays.
    """
    scene = loaded.scene
    mats = scene.materials
    rho = np.clip(np.asarray(mats.albedo, np.float64)[mesh.material], 0.0, 1.0)
    emitted = np.pi * np.asarray(mats.emission, np.float64)[mesh.material]
    sources = np.any(emitted > 0, axis=1)
    t0 = time.perf_counter()
    F = form_factor_matrix(mesh, scene, order=order, rays=rays, source_rays=source_rays, sources=sources,
                           seed=seed, progress=progress, dtype=dtype)
    exposed = np.ones(mesh.num_patches)
    if occluder_scene(scene, dtype)[1]:
        exposed = exposed_fraction(mesh, scene, dtype=dtype)
        part = (exposed > 0) & (exposed < 1)
        F[part] /= exposed[part, None].astype(np.float32)
    irradiance = np.zeros_like(rho)
    if int(np.asarray(scene.lights.count)):
        x, w = quadrature(mesh.corners, order)
        irradiance = point_lights_irradiance(x, mesh.normal, w, scene, dtype)
    seconds = time.perf_counter() - t0
    emission = emitted + rho * irradiance
    return RadiositySystem(mesh, F, rho, emission, emitted, irradiance, sources, exposed, seconds)


# --- radiosity at the mesh's vertices (for Gouraud display) -----------------------------------

VERTEX_MODES = ("gather", "average")
GATHER_RAY_BUDGET = 2.0e7  # shadow rays the vertex gather may cast; fewer rays per pair above it


def vertex_adjacency(mesh: PatchMesh):
    """(patch, vertex) pairs of the mesh, each once (a triangle's repeated corner counts once)."""
    p = mesh.num_patches
    pid = np.repeat(np.arange(p), 4)
    vid = mesh.vertex_ids.ravel().astype(np.int64)
    key = np.unique(pid * mesh.num_vertices + vid)
    return key // mesh.num_vertices, key % mesh.num_vertices


def vertex_average(mesh: PatchMesh, values, weights=None):
    """Area-weighted mean of per-patch values (P, ...) over the patches around each vertex."""
    pid, vid = vertex_adjacency(mesh)
    w = mesh.area[pid] if weights is None else np.asarray(weights)[pid]
    values = np.asarray(values, np.float64)
    total = np.zeros((mesh.num_vertices,) + values.shape[1:])
    np.add.at(total, vid, w.reshape((-1,) + (1,) * (values.ndim - 1)) * values[pid])
    wsum = np.zeros(mesh.num_vertices)
    np.add.at(wsum, vid, w)
    return total / np.where(wsum > 0, wsum, 1.0).reshape((-1,) + (1,) * (values.ndim - 1))


def vertex_radiosity(system: RadiositySystem, B, scene, mode="gather", source_rays=16, seed=1,
                     progress=False, dtype=jnp.float32, order=2):
    """Radiosity (V, C) at the mesh's vertices, for Gouraud shading.

    "average": the area-weighted mean of the patches around the vertex.
    "gather" (default): the direct part is gathered again at the vertex itself from the emitting
    patches, B_v = E_v + ρ_v (Σ_{j emits} F(x_v → j) V(x_v, j) B_j + point lights + H_v^indirect),
    with F(x_v → j) by Lambert's formula and V by `source_rays` shadow rays to stratified points of
    j; the indirect irradiance H^indirect_i = Σ_{j emits not} F_ij B_j is averaged from the patches
    around the vertex (Wallace, Elmquist & Haines 1989 sample the form factors at the vertices the
    same way). x_v is the vertex moved 1 % of the way towards the centroids of its patches, so that
    a vertex on an edge is judged from its own surface.
    """
    mesh = system.mesh
    B = np.asarray(B, np.float64)
    if mode not in VERTEX_MODES:
        raise ValueError(f"unknown vertex mode {mode!r}; choose one of {', '.join(VERTEX_MODES)}")
    weights = system.area
    if mode == "average":
        return _fill_unseen(mesh, vertex_average(mesh, B, weights), vertex_weight(mesh, weights) > 0)
    F = system.form_factors
    src = np.nonzero(system.sources)[0]
    H = F.astype(np.float64) @ B
    H_direct_patch = F[:, src].astype(np.float64) @ B[src] if len(src) else np.zeros_like(B)
    indirect = vertex_average(mesh, H - H_direct_patch, weights)
    normal = vertex_average(mesh, mesh.normal)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
    toward = vertex_average(mesh, mesh.centroid) - mesh.vertices
    x = mesh.vertices + 0.01 * toward
    rho = vertex_average(mesh, system.reflectance)
    emitted = vertex_average(mesh, system.emitted)
    pid, vid = vertex_adjacency(mesh)
    lift_c = np.zeros((mesh.num_vertices, 3))
    lift_r = np.zeros(mesh.num_vertices)
    lift_c[vid] = mesh.sphere_center[pid]
    lift_r[vid] = mesh.sphere_radius[pid]
    seen = vertex_weight(mesh, weights) > 0
    shadow, has_occluders = occluder_scene(scene, dtype)
    if has_occluders:
        seen &= ~buried(scene, x, normal, dtype)
    direct = np.zeros_like(indirect)
    if len(src):
        tile = 256
        pts = point_arrays(x, normal, lift_c, lift_r, dtype, pad_to=tile, order=order)
        xq, wq = quadrature(mesh.corners[src], order)
        dst = _pad(PatchArrays(mesh.corners[src], mesh.normal[src], mesh.centroid[src], xq, wq,
                               mesh.is_triangle[src], mesh.sphere_center[src], mesh.sphere_radius[src]),
                   tile, dtype)
        Fv = unoccluded_form_factors(pts, dst, mesh.num_vertices, len(src), FRONT_TOLERANCE * _extent(mesh),
                                     tile, progress, desc="vertex form factors").astype(np.float64)
        Fv[~seen] = 0.0
        if has_occluders:
            iv, js = np.nonzero(Fv > 0)
            eps = float(np.asarray(scene.epsilon))
            center, radius = patch_spheres(mesh, 2 * eps)
            occ_lo, occ_hi = occluder_bounds(shadow)
            near = may_be_occluded(x[iv], np.full(len(iv), 2 * eps), center[src[js]], radius[src[js]], occ_lo, occ_hi)
            iv, js = iv[near], js[near]
            rays = source_rays
            while rays > 1 and len(iv) * rays > GATHER_RAY_BUDGET:
                rays = (int(math.isqrt(rays)) - 1) ** 2
            v = visibility(shadow, pts, dst, iv, js, max(rays, 1), seed=seed, progress=progress,
                           desc="vertex visibility")
            Fv[iv, js] *= v
        direct = Fv @ B[src]
    lights = np.zeros_like(indirect)
    if int(np.asarray(scene.lights.count)):
        lights = point_lights_irradiance(x[:, None], normal, np.ones((len(x), 1)), scene, dtype)
    return _fill_unseen(mesh, emitted + rho * (direct + lights + indirect), seen)


def vertex_weight(mesh: PatchMesh, weights):
    """Σ of the patches' weights around each vertex."""
    pid, vid = vertex_adjacency(mesh)
    total = np.zeros(mesh.num_vertices)
    np.add.at(total, vid, np.asarray(weights, np.float64)[pid])
    return total


def _fill_unseen(mesh: PatchMesh, values, seen, rounds=8):
    """Values at vertices nobody sees (inside a closed object) from their seen neighbours, so that
    Gouraud shading of the visible part of a patch is not darkened by a buried corner."""
    values = np.array(values, np.float64)
    seen = np.array(seen, bool)
    pid, vid = vertex_adjacency(mesh)
    for _ in range(rounds):
        if seen.all():
            break
        ok = seen[vid]
        psum = np.zeros((mesh.num_patches,) + values.shape[1:])
        pcount = np.zeros(mesh.num_patches)
        np.add.at(psum, pid[ok], values[vid[ok]])
        np.add.at(pcount, pid[ok], 1.0)
        has = pcount[pid] > 0
        vsum = np.zeros_like(values)
        vcount = np.zeros(mesh.num_vertices)
        sel = has & ~seen[vid]
        np.add.at(vsum, vid[sel], psum[pid[sel]] / pcount[pid[sel], None])
        np.add.at(vcount, vid[sel], 1.0)
        new = (vcount > 0) & ~seen
        values[new] = vsum[new] / vcount[new, None]
        seen = seen | new
    return values


class RadiositySolution:
    """A scene's view-independent radiosity: patch and vertex radiosity, and how it was found.

    `view(camera, width, height, shading)` renders it from any camera without solving again
    (reference/radiosity_view.py).
    """

    def __init__(self, loaded, system, radiosity, vertex_radiosity, result, solver, seconds_solve,
                 vertex_mode):
        self.loaded = loaded
        self.system = system
        self.mesh = system.mesh
        self.radiosity = np.asarray(radiosity)
        self.vertex_radiosity = np.asarray(vertex_radiosity)
        self.residual = float(result.residual)
        self.iterations = int(result.iterations)
        self.solver = solver
        self.seconds_form_factors = system.seconds
        self.seconds_solve = seconds_solve
        self.vertex_mode = vertex_mode
        self._locator = None

    @property
    def radiance(self):
        """Patch radiance L = B/π."""
        return self.radiosity / np.pi

    @property
    def vertex_radiance(self):
        return self.vertex_radiosity / np.pi

    def view(self, camera=None, width=None, height=None, shading="gouraud", dtype=jnp.float32, pixel_grid=3):
        """Image (H, W, 3) float32 of the solution seen by `camera` (default the scene's), each pixel
        the mean over pixel_grid × pixel_grid positions in it (1: the pixel centre)."""
        from .radiosity_view import view_solution

        return view_solution(self, camera, width, height, shading, dtype, pixel_grid=pixel_grid)


def solve_scene(loaded, patch_size=None, solver="gauss-seidel", *, tol=DEFAULT_TOLERANCE, order=2, rays=1,
                source_rays=16, vertex_mode="gather", seed=0, progress=False, dtype=jnp.float32,
                mesh=None) -> RadiositySolution:
    """Mesh a LoadedScene, compute its form factors, solve, and gather the vertex radiosity."""
    from .meshing import mesh_scene

    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    mesh = mesh if mesh is not None else mesh_scene(loaded, patch_size)
    system = build_system(loaded, mesh, order=order, rays=rays, source_rays=source_rays, seed=seed,
                          progress=progress, dtype=dtype)
    t0 = time.perf_counter()
    result = solve(system.form_factors, system.reflectance, system.emission, system.area, solver, tol)
    B = np.asarray(jax.block_until_ready(result.radiosity), np.float64)
    seconds = time.perf_counter() - t0
    Bv = vertex_radiosity(system, B, loaded.scene, vertex_mode, source_rays, seed + 1, progress, dtype, order)
    return RadiositySolution(loaded, system, B, Bv, result, solver, seconds, vertex_mode)
