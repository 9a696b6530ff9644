"""The exact form factor between two polygons (host, NumPy, float64).

F_ij = 1/A_i ∫_{A_i} ∫_{A_j} cos θ_i cos θ_j / (π r²) dA_j dA_i between unoccluded polygons. The
inner integral over polygon j is Lambert's contour formula (data/analytic.md; Baum, Rushmeier &
Winget 1989): for a point x with normal n,

    F(x → j) = −1/(2π) Σ_k n · (a_k × a_{k+1}) / |a_k × a_{k+1}| · ∠(a_k, a_{k+1}),   a_k = p_k − x,

for j counter-clockwise seen from x, after clipping j to the half-space in front of x's plane
(a polygon partly below the horizon is seen only above it). The outer integral is a quadrature over
i: `form_factor` integrates it adaptively (Gauss–Legendre on the collapsed square of each triangle
of the source, refining where the error estimate is largest: near an edge shared with the target,
where the integrand is not smooth), to 1e-6 relative.
"""

import numpy as np

from ..meshing import polygon_normal_area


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
    """Unoccluded area-averaged form factor F from one planar polygon to another (docs/methods.md §radiosity).

    F = 1/A_from ∫_{A_from} F(x → polygon_to) dA, the inner form factor by Lambert's contour formula
    (exact), the outer integral adaptively to `rtol` relative (see the module docstring); Howell's
    closed forms are met to a few 1e-7 at any proportions (a plate 1000 times closer than it is
    wide takes seconds: its edges' boundary layer is that thin). Polygons are (k, 3) vertex arrays, planar and convex.
    Each is one-sided, its front given by its counter-clockwise vertex order (docs/conventions.md §Fronts); a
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
