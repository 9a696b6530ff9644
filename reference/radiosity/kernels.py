"""Unoccluded form factors of a scene's patches in JAX (float32, in tiles).

Lambert's contour formula (form_factor.py) from order × order Gauss points on each source patch's
bilinear map to each target patch, clipped to the half-space in front of the source: since the
contour formula is exact for every target, each row sums to exactly 1 in a closed convex
enclosure at any order (Σ_j F(x → j) = 1 at every point x).
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..meshing import PatchMesh
from ..execution.spread import spread
from .exact import _gauss_legendre_01

FRONT_TOLERANCE = 1e-5  # a point must be this far (× the scene's size) in front of a plane to see it


def _angle(y, x):
    """atan2(y, x) for y ≥ 0, in [0, π]: Cephes' atanf (a degree-9 odd polynomial on
    [0, tan π/8] after reducing by π/4 and π/2), one division for all the reductions. Within
    2e-7 of the true angle relative, as XLA's atan2, at a fraction of its cost (the contour
    formula's arctangents dominate a tile of form factors). float64 takes XLA's atan2."""
    if jnp.result_type(y) == jnp.float64:
        return jnp.arctan2(y, x)
    ax = jnp.abs(x)
    lo, hi = jnp.minimum(y, ax), jnp.maximum(y, ax)
    big = lo > 0.41421356237309503 * hi  # the ratio beyond tan π/8: atan(r) = π/4 + atan((r − 1)/(r + 1))
    num = jnp.where(big, lo - hi, lo)
    den = jnp.where(big, lo + hi, hi)
    t = num / jnp.where(den > 0, den, 1.0)
    z = t * t
    r = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1) * z * t + t
    r = jnp.where(big, r + 0.25 * math.pi, r)
    r = jnp.where(y > ax, 0.5 * math.pi - r, r)
    return jnp.where(x < 0, math.pi - r, r)


def _lambert(x, n, poly):
    """Lambert's contour formula, F(x → poly), broadcasting x (..., 3), n (..., 3), poly (..., K, 3)."""
    return _contour([x[..., c] for c in range(3)], [n[..., c] for c in range(3)],
                    [[poly[..., k, c] for c in range(3)] for k in range(poly.shape[-2])])


def _contour(x, n, corners):
    """Lambert's contour formula on components: x and n three arrays each, corners K triples, all
    broadcasting to one shape. Written edge by edge so that XLA fuses it into one loop."""
    k_count = len(corners)
    ax = [corners[k][0] - x[0] for k in range(k_count)]
    ay = [corners[k][1] - x[1] for k in range(k_count)]
    az = [corners[k][2] - x[2] for k in range(k_count)]
    total = 0.0
    for k in range(k_count):
        m = (k + 1) % k_count
        cx = ay[k] * az[m] - az[k] * ay[m]
        cy = az[k] * ax[m] - ax[k] * az[m]
        cz = ax[k] * ay[m] - ay[k] * ax[m]
        cn2 = cx * cx + cy * cy + cz * cz
        inv = jax.lax.rsqrt(jnp.maximum(cn2, jnp.finfo(cn2.dtype).tiny))
        theta = _angle(cn2 * inv, ax[k] * ax[m] + ay[k] * ay[m] + az[k] * az[m])
        total = total + jnp.where(cn2 > 0, (cx * n[0] + cy * n[1] + cz * n[2]) * theta * inv, 0.0)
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


@jax.jit
def _unoccluded_tile(src: PatchArrays, dst: PatchArrays, front_tol):
    """F_ij without occlusion for i in src (I), j in dst (J): (I, J), and (I, J) True where j
    straddles i's plane (those pairs need j clipped to the front of i: `_clipped_pairs`).

    Every other j lies wholly on one side of i's plane: in front, clipping leaves it as it is;
    behind, i sees none of it and Lambert's formula is ≤ 0 there. Most pairs are such, so the
    tile skips the clipping (three quarters of its cost).
    """
    offset = jnp.sum(src.normal * src.centroid, axis=-1)
    side = jnp.einsum("jkc,ic->ijk", dst.corners, src.normal) - offset[:, None, None]  # a matrix product
    straddles = jnp.any(side >= 0, axis=-1) & jnp.any(side < 0, axis=-1)  # (I, J)
    # component arrays, made contiguous (the barriers keep XLA from reading them strided again), with
    # the targets j last: the formula's loop then runs over (Q, I, J) in full vectors along j
    points = jax.lax.optimization_barrier(jnp.transpose(src.points, (2, 1, 0)))  # (3, Q, I)
    normal = jax.lax.optimization_barrier(src.normal.T)  # (3, I)
    corners = jax.lax.optimization_barrier(jnp.transpose(dst.corners, (1, 2, 0)))  # (K, 3, J)
    plane = jax.lax.optimization_barrier(jnp.concatenate([dst.centroid.T, dst.normal.T]))  # (6, J)
    x = [points[c][:, :, None] for c in range(3)]
    lam = _contour(x, [normal[c][None, :, None] for c in range(3)],
                   [[corners[k, c] for c in range(3)] for k in range(corners.shape[0])])  # (Q, I, J)
    # Lambert's F(x → j) where x lies in front of j (one-sided j) and j in front of x
    height = sum((x[c] - plane[c]) * plane[3 + c] for c in range(3))
    seen = jnp.where((height > front_tol) & (lam > 0), lam, 0.0)
    return jnp.sum(seen * src.weights.T[:, :, None], axis=0), straddles


@jax.jit
def _clipped_pairs(src: PatchArrays, dst: PatchArrays, i, j, front_tol):
    """F_ij without occlusion for pairs (i[k], j[k]), each j clipped to the front of i's plane."""
    s = jax.tree_util.tree_map(lambda a: a[i], src)
    d = jax.tree_util.tree_map(lambda a: a[j], dst)
    clipped = _clip_quad(d.corners, s.normal, s.centroid)  # (N, 5, 3)
    lam = _lambert(s.points, s.normal[:, None, :], clipped[:, None, :, :])  # (N, Q)
    height = jnp.sum((s.points - d.centroid[:, None]) * d.normal[:, None], axis=-1)
    seen = jnp.where((height > front_tol) & (lam > 0), lam, 0.0)
    return jnp.sum(seen * s.weights, axis=-1)


PAIRS_PER_CALL = 4096  # pairs per call of the clipped kernel
def bucket(tree, minimum=4096):
    """Host copies of arrays (N, ...) padded with zeros to the next power of two ≥ N (at least
    `minimum`): the kernels that index them then compile once for the patches, the vertices and
    the emitters of most scenes, not once for each count."""
    n = jax.tree_util.tree_leaves(tree)[0].shape[0]
    size = max(minimum, 1 << max(0, n - 1).bit_length())

    def pad(a):
        a = np.asarray(a)
        return np.concatenate([a, np.zeros((size - len(a),) + a.shape[1:], a.dtype)])

    return jax.tree_util.tree_map(pad, tree)


def unoccluded_form_factors(src: PatchArrays, dst: PatchArrays, n_src, n_dst, front_tol, tile=256,
                            progress=False, desc="form factors", skip=()):
    """Dense (n_src, n_dst) float32 matrix of unoccluded form factors, tile by tile; tiles (i0, j0)
    in `skip` are known to be 0. Pairs whose target straddles the source's plane are computed
    again with the target clipped, PAIRS_PER_CALL at a time. Tiles run on every local device
    (`spread`)."""
    out = np.zeros((n_src, n_dst), np.float32)
    rows = range(0, n_src, tile)
    bar = _bar(progress, len(rows) * len(range(0, n_dst, tile)), desc)
    tol = np.asarray(front_tol, src.corners.dtype)
    # tiles are cut on the host: a slice of a device array would compile once per offset
    src_host, dst_host = (jax.tree_util.tree_map(np.asarray, a) for a in (src, dst))
    straddling = []

    def tiles():
        for i0 in rows:
            s = jax.tree_util.tree_map(lambda a: a[i0:i0 + tile], src_host)
            for j0 in range(0, n_dst, tile):
                if (i0, j0) in skip:
                    if bar:
                        bar.update(1)
                    continue
                yield (s, jax.tree_util.tree_map(lambda a: a[j0:j0 + tile], dst_host), tol), (i0, j0)

    def store(at, result):
        i0, j0 = at
        ni, nj = min(tile, n_src - i0), min(tile, n_dst - j0)
        block, straddles = result
        out[i0:i0 + ni, j0:j0 + nj] = block[:ni, :nj]
        a, b = np.nonzero(straddles[:ni, :nj])
        if len(a):
            straddling.append((a + i0, b + j0))
        if bar:
            bar.update(1)

    spread(_unoccluded_tile, (), tiles(), store)
    if straddling:
        ii = np.concatenate([a for a, _ in straddling])
        jj = np.concatenate([b for _, b in straddling])

        def calls():
            for k in range(0, len(ii), PAIRS_PER_CALL):
                m = min(PAIRS_PER_CALL, len(ii) - k)
                pad = lambda x: np.concatenate([x[k:k + m], np.repeat(x[k + m - 1:k + m], PAIRS_PER_CALL - m)])
                yield (pad(ii).astype(np.int32), pad(jj).astype(np.int32), tol), (k, m)

        def put(at, values):
            k, m = at
            out[ii[k:k + m], jj[k:k + m]] = values[:m]

        spread(_clipped_pairs, (bucket(src_host), bucket(dst_host)), calls(), put)
    if bar:
        bar.close()
    return out


def _bar(progress, total, desc):
    if not progress or total <= 1:
        return None
    from gi_oracle.progress import progress as progress_bar

    return progress_bar(total=total, desc=desc)



def _extent(mesh):
    pts = mesh.corners.reshape(-1, 3)
    return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) or 1.0
