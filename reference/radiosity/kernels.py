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
from .exact import _gauss_legendre_01

FRONT_TOLERANCE = 1e-5  # a point must be this far (× the scene's size) in front of a plane to see it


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


def _seen(src: PatchArrays, dst_centroid, dst_normal, lam, front_tol):
    """Lambert's F(x → j) where x lies in front of j (one-sided j) and j in front of x."""
    height = jnp.sum((src.points[:, None] - dst_centroid[None, :, None]) * dst_normal[None, :, None], axis=-1)
    return jnp.where((height > front_tol) & (lam > 0), lam, 0.0)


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
    lam = _lambert(src.points[:, None, :, :], src.normal[:, None, None, :], dst.corners[None, :, None, :, :])
    seen = _seen(src, dst.centroid, dst.normal, lam, front_tol)
    return jnp.sum(seen * src.weights[:, None, :], axis=-1), straddles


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


def unoccluded_form_factors(src: PatchArrays, dst: PatchArrays, n_src, n_dst, front_tol, tile=256,
                            progress=False, desc="form factors", skip=()):
    """Dense (n_src, n_dst) float32 matrix of unoccluded form factors, tile by tile; tiles (i0, j0)
    in `skip` are known to be 0. Pairs whose target straddles the source's plane are computed
    again with the target clipped, PAIRS_PER_CALL at a time."""
    out = np.zeros((n_src, n_dst), np.float32)
    rows = range(0, n_src, tile)
    bar = _bar(progress, len(rows) * len(range(0, n_dst, tile)), desc)
    tol = jnp.asarray(front_tol, src.corners.dtype)
    # tiles are cut on the host: a slice of a device array would compile once per offset
    src_host, dst_host = (jax.tree_util.tree_map(np.asarray, a) for a in (src, dst))
    straddling = []
    for i0 in rows:
        s = jax.tree_util.tree_map(lambda a: a[i0:i0 + tile], src_host)
        ni = min(tile, n_src - i0)
        for j0 in range(0, n_dst, tile):
            if (i0, j0) in skip:
                if bar:
                    bar.update(1)
                continue
            nj = min(tile, n_dst - j0)
            d = jax.tree_util.tree_map(lambda a: a[j0:j0 + tile], dst_host)
            block, straddles = _unoccluded_tile(s, d, tol)
            out[i0:i0 + ni, j0:j0 + nj] = np.asarray(block)[:ni, :nj]
            a, b = np.nonzero(np.asarray(straddles)[:ni, :nj])
            if len(a):
                straddling.append((a + i0, b + j0))
            if bar:
                bar.update(1)
    if straddling:
        ii = np.concatenate([a for a, _ in straddling])
        jj = np.concatenate([b for _, b in straddling])
        for k in range(0, len(ii), PAIRS_PER_CALL):
            m = min(PAIRS_PER_CALL, len(ii) - k)
            pad = lambda x: jnp.asarray(np.concatenate([x[k:k + m], np.repeat(x[k + m - 1:k + m], PAIRS_PER_CALL - m)]))
            out[ii[k:k + m], jj[k:k + m]] = np.asarray(_clipped_pairs(src, dst, pad(ii), pad(jj), tol))[:m]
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
