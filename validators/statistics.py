"""Statistical tests for Monte Carlo code, usable on any implementation (functions are passed in).

- `chi2_test`: Pearson's chi-square goodness-of-fit test of a sampler against its claimed pdf, the
  test pbrt-v4 and Mitsuba run on every warp and BSDF (Mitsuba 3's `chi2.py`).
- `chi2_samples_needed`: the power of `chi2_test`, stated: the samples it needs to tell a pdf from
  a wrong one.
- `t_test`: Student's one-sample t-test of a Monte Carlo estimator against a closed form (Nori).
- `directional_albedo`, `energy_conservation_test`, `reciprocity_test`: energy ρ(ωo) ≤ 1 and
  Helmholtz reciprocity f(ωi, ωo) = f(ωo, ωi) of a BSDF given as a function.

Samplers, as renderers write them (one convention for `chi2_test` and `directional_albedo`): the
sampler is called once on u, float32 uniform numbers in [0, 1) of shape (n, sample_dim), one row per
sample (`sample_dim=3` hands a BSDF a third number to pick its lobe with), and returns one point per
row, (n, d). A sample the sampler loses (zero weight: a microfacet reflection below the horizon)
is a row of NaN; the pdf then integrates to less than 1, and the lost samples are counted against
that missing mass n(1 − ∫pdf). Input that cannot be tested (a wrong shape, a scalar or RGB pdf, a
chart the samples miss) raises `StatisticsInputError`, a ValueError whose one line says what to pass.

Significance: every test takes α (default 0.01) and the number of runs it is one of; it rejects
at the Šidák-corrected level α_run = 1 − (1 − α)^(1/runs), so a suite of `runs` correct tests
fails with probability α in all.

Host-side NumPy/SciPy: the functions under test may be JAX, NumPy or a student's code; they are
called on NumPy arrays and their results read back with `np.asarray`. A walk-through on Mitsuba 3
is docs/renderer_authors.md. scipy.stats, slow to import, is imported by the tests that need it: the
normal and Student tails an image test takes (`normal_sf`, `normal_isf`, `student_t_sf`) are
scipy.special's functions, the very ones scipy.stats evaluates, and Spearman's rank correlation
(`rank_correlation`) is computed here, so a grade does not load it.
"""

import math
from typing import Callable, NamedTuple

import numpy as np


def normal_sf(z):
    """P(Z > z) = Φ(−z) for a standard normal Z (scipy.special.ndtr, as scipy.stats.norm.sf computes it)."""
    from scipy import special

    return special.ndtr(-np.asarray(z, np.float64))


def normal_isf(q):
    """z with P(Z > z) = q for a standard normal Z, −Φ⁻¹(q) (scipy.special.ndtri, as scipy.stats.norm.isf)."""
    from scipy import special

    return -special.ndtri(np.asarray(q, np.float64))


def student_t_sf(t, dof):
    """P(T > t) for Student's T with `dof` degrees of freedom, F(−t) by symmetry (scipy.special.stdtr,
    as scipy.stats.t.sf computes it)."""
    from scipy import special

    return special.stdtr(np.asarray(dof, np.float64), -np.asarray(t, np.float64))


def sidak_alpha(alpha, runs):
    """Per-run significance α_run = 1 − (1 − α)^(1/runs) that keeps the family-wise rate at α
    over `runs` independent tests (Šidák 1967)."""
    if runs < 1:
        raise ValueError(f"runs must be at least 1, got {runs}")
    return -np.expm1(np.log1p(-alpha) / runs)


def rank_correlation(a, b):
    """Spearman's ρ of two samples: Pearson's correlation of their ranks, tied values sharing the
    mean of their ranks (as scipy.stats.spearmanr)."""
    ra, rb = _mean_ranks(a), _mean_ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float(np.sum(ra * rb) / np.sqrt(np.sum(ra * ra) * np.sum(rb * rb)))  # (no BLAS: no threads woken)


def _mean_ranks(a):
    """The ranks 1 … n of a's values, a run of equal values each taking the mean of the run's ranks."""
    a = np.ravel(np.asarray(a, np.float64))
    order = np.argsort(a)  # (any order of equal values: they share their rank)
    ordered = a[order]
    first = np.flatnonzero(np.concatenate([[True], ordered[1:] != ordered[:-1]]))  # where each run starts
    end = np.append(first[1:], a.size)
    ranks = np.empty(a.size)
    ranks[order] = np.repeat((first + 1 + end) / 2.0, end - first)
    return ranks


class StatisticsInputError(ValueError):
    """Input a statistical test cannot use (a wrong shape, a scalar or RGB pdf, a chart that misses
    the samples); the message says what to pass instead."""


def _evaluate(fn, x, chunk=1 << 16):
    """fn(x) over the first axis of x, in chunks of a few fixed sizes (powers of two, padded), so
    that a JAX function compiles once per size rather than once per call."""
    x = np.asarray(x)
    m = len(x)
    size = chunk if m >= chunk else max(256, 1 << int(np.ceil(np.log2(max(m, 1)))))
    padded = np.concatenate([x, np.repeat(x[-1:], (-m) % size, axis=0)]) if m else x
    out = [np.asarray(fn(padded[i:i + size]), np.float64) for i in range(0, len(padded), size)]
    return np.concatenate(out)[:m] if out else np.zeros((0,))


def uniform_numbers(n, sample_dim=2, seed=0):
    """u, (n, sample_dim) float32 uniform in [0, 1): what `chi2_test` and `directional_albedo` hand
    a sampler. Never rounded up to 1 (a float32 sampler must not see u = 1), with float32's full
    precision near 0, where the tails of steep warps live (not the 2⁻²⁴ grid of a float32 generator)."""
    sample_dim = int(sample_dim)
    if sample_dim < 1:
        raise StatisticsInputError(f"sample_dim must be at least 1 (random numbers per sample), got {sample_dim}")
    return np.minimum(np.random.default_rng(seed).random((int(n), sample_dim)).astype(np.float32),
                      np.float32(1.0 - 2.0 ** -24))


def _as_points(out, n, dim, what="sample(u)", where=""):
    """The sampler's output as (n, dim) float64, or a one-line StatisticsInputError saying what to return."""
    if isinstance(out, (tuple, list)) and not isinstance(out, np.ndarray) and len(out) and np.ndim(out[0]) > 0:
        raise StatisticsInputError(
            f"{what} returned a {type(out).__name__} of {len(out)} arrays; return the points alone, shape "
            f"({n}, {dim}) (e.g. lambda u: my_sampler(u)[0]){where}")
    x = np.asarray(out, np.float64)
    if x.ndim == 2 and x.shape == (dim, n) and n != dim:
        raise StatisticsInputError(f"{what} returned shape {x.shape}; return one point per row, "
                                   f"shape ({n}, {dim}) (transpose it){where}")
    if x.ndim != 2 or x.shape[0] != n:
        raise StatisticsInputError(f"{what} returned shape {x.shape} for u of shape ({n}, …); return one "
                                   f"point per row of u, shape ({n}, {dim}){where}")
    if x.shape[1] != dim:
        raise StatisticsInputError(f"{what} returned points of {x.shape[1]} coordinates, shape {x.shape}; "
                                   f"the chart takes {dim}, shape ({n}, {dim}){where}")
    return x


def _checked_pdf(pdf):
    """pdf(x) as one float64 density per point, or a one-line StatisticsInputError."""
    def density(x):
        v = np.asarray(pdf(x), np.float64)
        m = len(x)
        if v.shape == (m,):
            return v
        if v.shape == (m, 1):
            return v[:, 0]
        if v.ndim == 0:
            raise StatisticsInputError(
                f"pdf(x) returned a scalar for {m} points; return one density per point, shape ({m},) "
                "(np.full(len(x), c) for a constant density)")
        if v.ndim == 2 and v.shape[0] == m:
            raise StatisticsInputError(
                f"pdf(x) returned shape {v.shape}, {v.shape[1]} values per point; return one density per "
                f"point, shape ({m},): the pdf of the sampled point, not an RGB weight f·cos/pdf")
        raise StatisticsInputError(f"pdf(x) returned shape {v.shape} for {m} points; return shape ({m},)")
    return density


def _lost_rows(x):
    """(lost, broken): rows that are all NaN (a sample the sampler lost), rows partly NaN or ±inf."""
    lost = np.all(np.isnan(x), axis=-1)
    return lost, ~lost & ~np.all(np.isfinite(x), axis=-1)


# --- charts: where the histogram's cells live -------------------------------------------------

def _basis(n):
    """Duff et al. 2017 orthonormal basis (t, b) of unit n, in NumPy."""
    n = np.asarray(n, np.float64)
    s = 1.0 if n[2] >= 0 else -1.0
    a = -1.0 / (s + n[2])
    c = n[0] * n[1] * a
    return (np.array([1.0 + s * n[0] * n[0] * a, s * c, -s * n[0]]),
            np.array([c, s + n[1] * n[1] * a, -n[1]]))


class SphericalChart(NamedTuple):
    """Directions binned by (cos θ, φ) around `axis`, cos θ in `cos_theta`, φ in [0, 2π).

    dω = d(cos θ) dφ, so the Jacobian is 1 and equal cells have equal solid angle. A range
    narrower than [−1, 1] zooms on a lobe; the rest of the sphere is then one extra cell.
    """
    axis: tuple = (0.0, 0.0, 1.0)
    cos_theta: tuple = (-1.0, 1.0)

    @property
    def bounds(self):
        return np.array([self.cos_theta, (0.0, 2.0 * np.pi)])

    def _frame(self):
        n = np.asarray(self.axis, np.float64)
        n = n / np.linalg.norm(n)
        t, b = _basis(n)
        return t, b, n

    def to_chart(self, w):
        t, b, n = self._frame()
        w = np.asarray(w, np.float64)
        phi = np.arctan2(w @ b, w @ t) % (2.0 * np.pi)
        return np.stack([w @ n, phi], axis=-1)

    def from_chart(self, p):
        t, b, n = self._frame()
        cos_theta, phi = p[..., 0], p[..., 1]
        sin_theta = np.sqrt(np.clip(1.0 - cos_theta * cos_theta, 0.0, 1.0))
        return ((sin_theta * np.cos(phi))[..., None] * t + (sin_theta * np.sin(phi))[..., None] * b
                + cos_theta[..., None] * n)

    def jacobian(self, p):
        return np.ones(p.shape[:-1])


def hemisphere_chart(normal=(0.0, 0.0, 1.0)):
    """The hemisphere around `normal` (cos θ ∈ [0, 1]); directions below it fall in the extra cell."""
    return SphericalChart(tuple(normal), (0.0, 1.0))


class PlanarChart(NamedTuple):
    """Points x = origin + p₀·edge1 + p₁·edge2 of a plane (2-D or 3-D), binned by (p₀, p₁) in
    `bounds`; the Jacobian dA/dp = |edge1 × edge2|. Points outside the bounds fall in the extra cell.
    """
    origin: tuple
    edge1: tuple
    edge2: tuple
    bounds: tuple = ((0.0, 1.0), (0.0, 1.0))

    def _axes(self):
        return (np.asarray(self.origin, np.float64), np.asarray(self.edge1, np.float64),
                np.asarray(self.edge2, np.float64))

    def to_chart(self, x):
        o, e1, e2 = self._axes()
        m = np.stack([e1, e2], axis=-1)  # (dim, 2): least squares is exact for points in the plane
        p, *_ = np.linalg.lstsq(m, (np.asarray(x, np.float64) - o).reshape(-1, o.size).T, rcond=None)
        return p.T.reshape(np.shape(x)[:-1] + (2,))

    def from_chart(self, p):
        o, e1, e2 = self._axes()
        return o + p[..., 0:1] * e1 + p[..., 1:2] * e2

    def jacobian(self, p):
        _, e1, e2 = self._axes()
        if e1.size == 2:
            area = abs(e1[0] * e2[1] - e1[1] * e2[0])
        else:
            area = np.linalg.norm(np.cross(e1, e2))
        return np.full(p.shape[:-1], area)


def unit_square_chart():
    """[0,1)² itself (pixel offsets, raw warps)."""
    return PlanarChart((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))


def disk_chart(radius=1.0, center=(0.0, 0.0)):
    """The square [−r, r]² around a 2-D disk, in Cartesian cells (the disk's rim cuts them)."""
    r = float(radius)
    return PlanarChart((center[0] - r, center[1] - r), (2 * r, 0.0), (0.0, 2 * r))


def triangle_chart(v0, v1, v2, angle=0.3):
    """The bounding rectangle of a 3-D triangle, in orthonormal in-plane axes turned `angle`
    radians from v1 − v0, so that no edge runs along a row of cells (a sliver of the triangle thinner
    than the quadrature's nodes could hide in such a row) nor along their diagonals."""
    v0, v1, v2 = (np.asarray(v, np.float64) for v in (v0, v1, v2))
    n = np.cross(v1 - v0, v2 - v0)
    n = n / np.linalg.norm(n)
    a = (v1 - v0) / np.linalg.norm(v1 - v0)
    e1 = np.cos(angle) * a + np.sin(angle) * np.cross(n, a)
    e2 = np.cross(n, e1)
    q = np.stack([v0, v1, v2]) - v0
    a, b = q @ e1, q @ e2
    # widen a little so no vertex sits on the rim of the chart
    pad_a, pad_b = 0.01 * np.ptp(a), 0.01 * np.ptp(b)
    lo_a, hi_a, lo_b, hi_b = a.min() - pad_a, a.max() + pad_a, b.min() - pad_b, b.max() + pad_b
    origin = v0 + lo_a * e1 + lo_b * e2
    return PlanarChart(tuple(origin), tuple((hi_a - lo_a) * e1), tuple((hi_b - lo_b) * e2))


# --- integration of the pdf over the cells ----------------------------------------------------

# five-point Gauss–Lobatto rule on [−1, 1]: exact to degree 7, with nodes on the ends
_LOBATTO_X = np.array([-1.0, -np.sqrt(3.0 / 7.0), 0.0, np.sqrt(3.0 / 7.0), 1.0])
_LOBATTO_W = np.array([0.1, 49.0 / 90.0, 32.0 / 45.0, 49.0 / 90.0, 0.1])


def _gauss_legendre_2d(f, lo, hi, order, lobatto=False):
    """Tensor Gauss–Legendre rule of `order` points per axis on each rectangle [lo, hi] (K, 2), or
    with `lobatto` the five-point Gauss–Lobatto rule, whose nodes include the corners and edges."""
    x, w = (_LOBATTO_X, _LOBATTO_W) if lobatto else np.polynomial.legendre.leggauss(order)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    half = hi - lo
    px = lo[:, None, None, 0] + half[:, None, None, 0] * x[None, :, None]
    py = lo[:, None, None, 1] + half[:, None, None, 1] * x[None, None, :]
    px, py = np.broadcast_arrays(px, py)
    values = f(np.stack([px, py], axis=-1).reshape(-1, 2)).reshape(px.shape)
    return np.einsum("kij,i,j->k", values, w, w) * half[:, 0] * half[:, 1]


def integrate_cells(density, lo, hi, tolerance, order=4, max_depth=12, min_depth=0):
    """∫∫ density over each rectangle [lo_k, hi_k], by adaptive quadtree Gauss–Legendre.

    Three estimates per rectangle: the order-q Gauss–Legendre rule on the whole, the five-point
    Gauss–Lobatto rule on the whole and the order-q rule on its four quarters. The last is accepted
    when both others agree with it to within the rectangle's share of `tolerance` (an absolute error
    per cell, halved at each subdivision), else each quarter is refined in turn, to `max_depth`.
    The Lobatto rule, with other nodes and nodes on the rim, keeps a discontinuity from passing
    unseen where it sits at the same place relative to the nodes of the whole and of the quarters
    (a straight edge along a row of cells) or cuts a sliver off a corner.
    Smooth densities converge at once; a discontinuity (the rim of a disk, a triangle's edge) is
    chased down to the cells it cuts. `min_depth` (per cell or one for all) forces that many
    subdivisions first: a sliver of the support that slips between all the nodes is found that way.
    Returns (integral per cell, accepted error estimate per cell).
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    tolerance = np.broadcast_to(np.asarray(tolerance, np.float64), lo.shape[:1])
    min_depth = np.broadcast_to(np.asarray(min_depth), lo.shape[:1])
    total = np.zeros(len(lo))
    error = np.zeros(len(lo))
    owner = np.arange(len(lo))
    whole = _gauss_legendre_2d(density, lo, hi, order)
    for depth in range(max_depth + 1):
        other = _gauss_legendre_2d(density, lo, hi, order, lobatto=True)
        mid = 0.5 * (lo + hi)
        # quarters: (lo, mid), (mid_x lo_y, hi_x mid_y), (lo_x mid_y, mid_x hi_y), (mid, hi)
        q_lo = np.concatenate([lo, np.stack([mid[:, 0], lo[:, 1]], -1),
                               np.stack([lo[:, 0], mid[:, 1]], -1), mid])
        q_hi = np.concatenate([mid, np.stack([hi[:, 0], mid[:, 1]], -1),
                               np.stack([mid[:, 0], hi[:, 1]], -1), hi])
        quarters = _gauss_legendre_2d(density, q_lo, q_hi, order).reshape(4, -1)
        fine = quarters.sum(axis=0)
        estimate = np.maximum(np.abs(fine - whole), np.abs(fine - other))
        done = ((estimate <= tolerance) & (depth >= min_depth[owner])) | (depth >= max_depth)
        np.add.at(total, owner[done], fine[done])
        np.add.at(error, owner[done], estimate[done])
        if done.all():
            break
        keep = np.tile(~done, 4)
        lo, hi, whole = q_lo[keep], q_hi[keep], quarters.reshape(-1)[keep]
        owner = np.tile(owner, 4)[keep]
        tolerance = np.tile(tolerance, 4)[keep] / 2.0
    return total, error


# --- chi-square goodness of fit ---------------------------------------------------------------

def _clamp_to_bounds(p, bounds, rel=1e-5):
    """Pull coordinates that rounding put just past the chart's rim (cos θ = 1.0000001, φ = 2π)
    into its edge cells: the cells are half-open, the domain is closed."""
    span = bounds[:, 1] - bounds[:, 0]
    lo, hi = bounds[:, 0], bounds[:, 1]
    top = np.nextafter(hi, lo)
    p = np.where((p >= hi) & (p <= hi + rel * span), top, p)
    return np.where((p < lo) & (p >= lo - rel * span), lo, p)


class Chi2Result(NamedTuple):
    """Outcome of `chi2_test`. `observed` and `expected` are the (res₀, res₁) histograms over the
    chart; `observed_outside` counts the samples outside it and the lost ones (of them, `lost`),
    against `expected_outside` = n(1 − ∫pdf over the chart), for a diagnosis."""
    passed: bool
    statistic: float
    dof: int
    p_value: float
    alpha: float            # the Šidák-corrected level the p-value was held against
    pdf_integral: float     # ∫ pdf over the chart: 1 when the chart covers the support
    message: str
    observed: np.ndarray
    expected: np.ndarray
    observed_outside: int
    expected_outside: float
    lost: int = 0           # samples the sampler marked lost (rows of NaN)


def pool_and_chi2(observed, expected, min_expected=5.0):
    """Pearson's statistic X² = Σ (O − E)²/E over cells, after pooling the cells with E < 5.

    As Mitsuba's `chi2.py`: cells are sorted by expected count and those under `min_expected` are
    merged in that order into pools of at least `min_expected` (the left-over pool joins the last
    cell kept), so the χ² approximation of X² holds. Returns (X², dof = cells − 1).
    """
    observed = np.asarray(observed, np.float64).ravel()
    expected = np.asarray(expected, np.float64).ravel()
    order = np.argsort(expected, kind="stable")
    observed, expected = observed[order], expected[order]
    cells_o, cells_e = [], []
    pool_o = pool_e = 0.0
    small = expected < min_expected
    for o, e in zip(observed[small], expected[small]):
        pool_o, pool_e = pool_o + o, pool_e + e
        if pool_e >= min_expected:
            cells_o.append(pool_o)
            cells_e.append(pool_e)
            pool_o = pool_e = 0.0
    cells_o.extend(observed[~small])
    cells_e.extend(expected[~small])
    if pool_e > 0 or pool_o > 0:
        if cells_e:
            # join the last pool to the smallest cell kept
            cells_o[0] += pool_o
            cells_e[0] += pool_e
        else:
            cells_o.append(pool_o)
            cells_e.append(pool_e)
    cells_o, cells_e = np.asarray(cells_o), np.asarray(cells_e)
    statistic = float(np.sum((cells_o - cells_e) ** 2 / cells_e))
    return statistic, len(cells_e) - 1


def chi2_test(sample: Callable, pdf: Callable, chart, *, n_samples=1_000_000, resolution=(32, 64),
              seed=0, alpha=0.01, runs=1, order=4, max_depth=12, min_expected=5.0,
              max_suspects=64, max_outside_support=1e-5, sample_dim=2) -> Chi2Result:
    """Pearson's chi-square goodness-of-fit test of a sampler against its pdf, at level α
    Šidák-corrected over `runs` (α_run = 1 − (1 − α)^(1/runs)).

    H₀: the points `sample(u)` have the density `pdf(x)` (per steradian or per unit area, in the
    measure of the chart), u float32 uniform on [0,1) of shape (n_samples, sample_dim). The chart's
    rectangle is cut into resolution[0] × resolution[1] cells; the expected count of a cell is
        E_k = N ∫∫_cell pdf(x(p)) |∂x/∂p| dp
    (adaptive Gauss–Legendre, to a small fraction of a standard deviation √E_k; up to
    `max_suspects` cells where more than ten times the samples fell than the quadrature expects are
    integrated again, finer), the observed O_k is the histogram. One more cell holds what is not in
    the chart: the samples outside it and the lost ones (rows of NaN), against N(1 − ∫pdf) expected.
    Cells with E < `min_expected` (5) are pooled; X² = Σ (O − E)²/E is χ²-distributed with
    (cells − 1) degrees of freedom under H₀, and H₀ is rejected when p = P(χ² ≥ X²) < α_run.

    Samplers as renderers write them: `sample(u) -> x` (n, d), d the chart's (3 for a direction,
    2 or 3 for a point of a plane); a BSDF that picks its lobe with a third number takes
    `sample_dim=3` (u[:, 2]); a sample it loses (zero weight, below the horizon) is a row of NaN.
    `pdf(x) -> (n,)` is the density of the sampled point (the lobes' mixture, zero where nothing is
    sampled), never an RGB weight. Either may be JAX or NumPy.

    It fails at once, without the statistic, when a row is partly NaN or infinite, when the pdf is
    zero at more than a fraction `max_outside_support` of the (not lost) samples (the sampler leaves
    the pdf's support; the allowance is for float32 rounding on its rim, a direction on the
    horizon, not for lost samples: mark those NaN), or when the pdf integrates to more than 1 over
    the chart. It raises StatisticsInputError, saying what to pass, on wrong shapes, a scalar or
    RGB pdf, or when most samples fall outside a chart where the pdf puts little of its mass.

    `chart` is any object with `bounds` ((lo₀, hi₀), (lo₁, hi₁)), `to_chart(x) -> p`,
    `from_chart(p) -> x` and `jacobian(p) = |∂x/∂p|`: `SphericalChart`, `hemisphere_chart`,
    `PlanarChart`, `unit_square_chart`, `disk_chart`, `triangle_chart`.
    Sources: Pearson 1900; pbrt-v4 `src/pbrt/util/sampling_test.cpp`; Mitsuba 3 `python/.../chi2.py`.
    """
    alpha_run = float(sidak_alpha(alpha, runs))
    res = tuple(int(r) for r in resolution)
    bounds = np.asarray(chart.bounds, np.float64)
    n = int(n_samples)
    dim = np.asarray(chart.from_chart(bounds.mean(axis=1)[None])).shape[-1]
    pdf = _checked_pdf(pdf)

    u = uniform_numbers(n, sample_dim, seed)
    x = _as_points(sample(u), n, dim)
    lost, broken = _lost_rows(x)
    found = ~lost & ~broken
    n_lost = int(np.count_nonzero(lost))

    # expected counts, to a tolerance of 1/20 of the standard deviation of a cell's count
    edges = [np.linspace(bounds[i, 0], bounds[i, 1], res[i] + 1) for i in range(2)]
    gx, gy = np.meshgrid(np.arange(res[0]), np.arange(res[1]), indexing="ij")
    lo = np.stack([edges[0][gx.ravel()], edges[1][gy.ravel()]], axis=-1)
    hi = np.stack([edges[0][gx.ravel() + 1], edges[1][gy.ravel() + 1]], axis=-1)

    def density(p):
        return _evaluate(pdf, chart.from_chart(p)).reshape(p.shape[:-1]) * chart.jacobian(p)

    rough = np.maximum(_gauss_legendre_2d(density, lo, hi, order), 0.0)
    tolerance = 0.05 * np.sqrt(np.maximum(n * rough, 1.0)) / n
    integral_cells, error_cells = integrate_cells(density, lo, hi, tolerance, order, max_depth)

    p = _clamp_to_bounds(chart.to_chart(x[found]), bounds)
    inside = np.all((p >= bounds[:, 0]) & (p < bounds[:, 1]), axis=-1)
    observed, _, _ = np.histogram2d(p[inside, 0], p[inside, 1], bins=edges)
    outside_chart = int(np.count_nonzero(~inside))
    observed_outside = outside_chart + n_lost

    # samples where the quadrature saw (almost) no mass: at the rim of the support, where a sliver
    # can slip between all the nodes. Integrate those cells again, subdivided first.
    suspect = np.flatnonzero(observed.ravel() > 10.0 * n * integral_cells)
    suspect = suspect[np.argsort(n * integral_cells[suspect] - observed.ravel()[suspect])][:max_suspects]
    if suspect.size:
        integral_cells[suspect], error_cells[suspect] = integrate_cells(
            density, lo[suspect], hi[suspect], tolerance[suspect], order, max_depth, min_depth=4)
    integration_error = float(error_cells.sum())
    expected = (n * integral_cells).reshape(res)
    pdf_integral = float(integral_cells.sum())
    expected_outside = n * (1.0 - pdf_integral)

    # most samples where the pdf says there is little: the chart (or the frame) is not the sampler's
    share_out, mass_out = outside_chart / n, max(1.0 - pdf_integral, 0.0)
    if share_out > 0.5 and share_out > mass_out + 0.25:
        raise StatisticsInputError(
            f"{100 * share_out:.0f} % of the samples fell outside the chart (bounds {bounds.tolist()}), where "
            f"the pdf puts {100 * mass_out:.1f} % of its mass: pass a chart that covers the sampler's points "
            "(SphericalChart() for directions on the whole sphere), with sample and pdf in one frame")

    def result(passed, statistic, dof, p_value, message):
        return Chi2Result(bool(passed), float(statistic), int(dof), float(p_value), alpha_run,
                          pdf_integral, message, observed, expected, observed_outside,
                          float(expected_outside), n_lost)

    if broken.any():
        first = x[np.flatnonzero(broken)[0]].tolist()
        return result(False, np.inf, 0, 0.0,
                      f"{np.count_nonzero(broken)} samples are partly NaN or infinite (first: {first}); "
                      "a lost sample is a whole row of NaN")
    # samples where the claimed pdf is zero: the sampler leaves the pdf's support (a few in a
    # million may be rounding on the rim of the support: a float32 direction on the horizon)
    density_at_samples = _evaluate(pdf, x[found]).reshape(-1)
    bad = np.flatnonzero(~(density_at_samples > 0))
    if bad.size > max_outside_support * n:
        return result(False, np.inf, 0, 0.0,
                      f"{bad.size} of {n} samples fall where the pdf is zero or undefined "
                      f"(first: {x[found][bad[0]].tolist()}); a sample the sampler loses (zero weight, "
                      "below the horizon) is a row of NaN, counted against 1 − ∫pdf "
                      f"(max_outside_support = {max_outside_support:g} only forgives rounding)")
    allowance = 1e-3 + 3.0 * integration_error
    if pdf_integral > 1.0 + allowance:
        return result(False, np.inf, 0, 0.0,
                      f"the pdf integrates to {pdf_integral:.6f} over the chart: Δ = {pdf_integral - 1:+.3g} "
                      f"above 1, past the allowance {allowance:.3g} (1e-3 and 3× the quadrature's error)")
    # the mass outside the chart is a cell of its own, unless it is no more than the quadrature's
    # error (the chart covers the support) and no sample went there or was lost
    obs, exp = observed.ravel(), expected.ravel()
    outside_is_noise = expected_outside <= max(3.0 * n * integration_error, 1e-9 * n)
    if not (outside_is_noise and observed_outside == 0):
        obs, exp = np.append(obs, observed_outside), np.append(exp, max(expected_outside, 0.0))
    statistic, dof = pool_and_chi2(obs, np.maximum(exp, 0.0), min_expected)
    if dof < 1:
        return result(False, statistic, dof, 0.0, "fewer than two cells after pooling: refine the chart")
    from scipy import stats

    p_value = float(stats.chi2.sf(statistic, dof))
    passed = p_value >= alpha_run
    lost_text = (f"; outside the chart or lost {observed_outside} vs {expected_outside:.1f} expected "
                 f"({n_lost} lost)" if observed_outside or expected_outside >= 1 else "")
    message = (f"X² = {statistic:.2f}, dof = {dof}, p = {p_value:.4g} "
               f"{'≥' if passed else '<'} α_run = {alpha_run:.4g}; ∫pdf = {pdf_integral:.6f}{lost_text}")
    return result(passed, statistic, dof, p_value, message)


def _cell_masses(pdf, chart, resolution, order=4, max_depth=12, tolerance=1e-7):
    """∫pdf over each cell of `chart` at `resolution` (flat), and the mass outside the chart."""
    res = tuple(int(r) for r in resolution)
    bounds = np.asarray(chart.bounds, np.float64)
    edges = [np.linspace(bounds[i, 0], bounds[i, 1], res[i] + 1) for i in range(2)]
    gx, gy = np.meshgrid(np.arange(res[0]), np.arange(res[1]), indexing="ij")
    lo = np.stack([edges[0][gx.ravel()], edges[1][gy.ravel()]], axis=-1)
    hi = np.stack([edges[0][gx.ravel() + 1], edges[1][gy.ravel() + 1]], axis=-1)
    pdf = _checked_pdf(pdf)

    def density(p):
        return _evaluate(pdf, chart.from_chart(p)).reshape(p.shape[:-1]) * chart.jacobian(p)

    cells, _ = integrate_cells(density, lo, hi, np.full(len(lo), tolerance), order, max_depth)
    return cells, max(1.0 - float(cells.sum()), 0.0)


def chi2_samples_needed(pdf, sampled_pdf, chart, *, resolution=(32, 64), alpha=0.01, runs=1, power=0.9,
                        min_expected=5.0):
    """How many samples `chi2_test` needs to reject, with probability `power`, a sampler whose
    points follow `sampled_pdf` while `pdf` is claimed (e.g. the pdf of a roughness 10 % off).

    Under that alternative X² is noncentral χ² with noncentrality λ = n·w², w² = Σ_k (q_k − p_k)²/p_k
    over the cells (and the outside cell) of the chart at `resolution`, p and q the two pdfs' cell
    masses (Cohen's effect size); the answer is the least n with P(χ²(dof, λ) > χ²_{1−α_run}(dof)) ≥
    power, dof the cells expecting `min_expected` or more at that n. Returns (n, w²); n is inf where
    the pdfs agree on every cell (no resolution of this chart tells them apart)."""
    alpha_run = float(sidak_alpha(alpha, runs))
    p, p_out = _cell_masses(pdf, chart, resolution)
    q, q_out = _cell_masses(sampled_pdf, chart, resolution)
    p, q = np.append(p, p_out), np.append(q, q_out)
    keep = p > 0
    w2 = float(np.sum((q[keep] - p[keep]) ** 2 / p[keep]))
    if not w2 > 0:
        return math.inf, w2

    def caught(n):
        dof = max(int(np.count_nonzero(n * p >= min_expected)), 2) - 1
        from scipy import stats

        return stats.ncx2.sf(stats.chi2.isf(alpha_run, dof), dof, n * w2) >= power

    hi = 16
    while not caught(hi):
        hi *= 2
        if hi > 1e13:
            return math.inf, w2
    lo = hi // 2
    while hi - lo > max(1, lo // 1000):
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if caught(mid) else (mid, hi)
    return int(hi), w2


# --- Student's t-test -------------------------------------------------------------------------

class TTestResult(NamedTuple):
    """Outcome of `t_test`: the estimate x̄ ± its standard error, against the closed form."""
    passed: bool
    mean: float
    standard_error: float
    expected: float
    statistic: float
    dof: int
    p_value: float
    alpha: float
    message: str


def t_test(estimates, expected, *, alpha=0.01, runs=1) -> TTestResult:
    """Student's one-sample, two-sided t-test of Monte Carlo estimates against a closed form μ.

    H₀: E[X] = μ. With n independent estimates, mean x̄ and sample standard deviation s,
    t = (x̄ − μ)/(s/√n) follows Student's t with n − 1 degrees of freedom; H₀ is rejected when
    p = 2·P(T ≥ |t|) < α_run (Šidák over `runs`). For the many samples of Monte Carlo, t is all
    but normal; the test needs the estimator's variance to be finite. (Student 1908; Nori's ttest.)
    A zero-variance estimator passes when x̄ equals μ to float32 rounding (relative 1e-6).
    """
    x = np.asarray(estimates, np.float64).ravel()
    n = x.size
    if n < 2:
        raise ValueError("a t-test needs at least two estimates")
    alpha_run = float(sidak_alpha(alpha, runs))
    mean = float(x.mean())
    se = float(x.std(ddof=1) / np.sqrt(n))
    if not np.isfinite(mean) or not np.isfinite(se):
        return TTestResult(False, mean, se, float(expected), np.nan, n - 1, 0.0, alpha_run,
                           "estimates are not finite")
    if se == 0.0:
        close = np.isclose(mean, expected, rtol=1e-6, atol=0.0)  # float32 rounding
        return TTestResult(bool(close), mean, se, float(expected), 0.0 if close else np.inf, n - 1,
                           1.0 if close else 0.0, alpha_run,
                           f"zero-variance estimate {mean!r} vs {float(expected)!r}")
    t = (mean - expected) / se
    from scipy import stats

    p_value = float(2.0 * stats.t.sf(abs(t), n - 1))
    passed = p_value >= alpha_run
    message = (f"x̄ = {mean:.6g} ± {se:.3g} vs μ = {float(expected):.6g}: t = {t:.3f}, "
               f"p = {p_value:.4g} {'≥' if passed else '<'} α_run = {alpha_run:.4g}")
    return TTestResult(passed, mean, se, float(expected), float(t), n - 1, p_value, alpha_run, message)


# --- energy and reciprocity of a BSDF ---------------------------------------------------------

def _cosine_hemisphere(u):
    """Malley's method in NumPy: (ω, pdf = cos θ/π) around +z."""
    u = np.asarray(u, np.float64)
    r = np.sqrt(u[..., 0])
    phi = 2.0 * np.pi * u[..., 1]
    z = np.sqrt(np.maximum(1.0 - u[..., 0], 0.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1), z / np.pi


def _uniform_sphere(u):
    u = np.asarray(u, np.float64)
    z = 1.0 - 2.0 * u[..., 0]
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = 2.0 * np.pi * u[..., 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1), np.full(z.shape, 1.0 / (4.0 * np.pi))


class AlbedoEstimate(NamedTuple):
    albedo: float
    standard_error: float
    n_samples: int


def directional_albedo(f: Callable, wo, *, n_samples=100_000, seed=0, sample: Callable = None,
                       transmission=False, sample_dim=2) -> AlbedoEstimate:
    """ρ(ωo) = ∫ f(ωi, ωo) |cos θi| dωi, by Monte Carlo, with its standard error.

    f(wi, wo) is the BSDF (cosine not included) in the shading frame, normal +z, called on
    (n, 3) arrays; it may return one value per direction (n,) or RGB (n, 3), and the channel with
    the largest albedo is reported. The estimator is f |cos θi| / pdf(ωi) with ωi from
    `sample(u) -> (wi, pdf)`, u float32 uniform of shape (n, sample_dim) as for `chi2_test`
    (`sample_dim=3`: a third number to pick a lobe with); a lost sample (a row of NaN in wi)
    contributes 0, as it does in a renderer. The default is the cosine-weighted hemisphere (pdf
    cos θ/π, estimator π f), or the uniform sphere when `transmission` is true so that the lower
    hemisphere is counted too. A glossy lobe is best sampled by its own sampler (pass it in). Delta
    BSDFs (mirror, smooth glass) have no density and are not for this function.
    """
    n = int(n_samples)
    if sample is None:
        sample = _uniform_sphere if transmission else _cosine_hemisphere
    u = uniform_numbers(n, sample_dim, seed)
    out = sample(u)
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        raise StatisticsInputError("sample(u) must return (wi, pdf): the directions (n, 3) and their pdf (n,)")
    wi = _as_points(out[0], n, 3, "sample(u)[0]")
    pdf = np.asarray(out[1], np.float64)
    if pdf.shape not in ((n,), (n, 1)):
        raise StatisticsInputError(f"sample(u)[1], the pdf, has shape {pdf.shape}; return one density "
                                   f"per direction, shape ({n},)")
    pdf = pdf.reshape(n)
    lost, broken = _lost_rows(wi)
    if broken.any():
        raise StatisticsInputError(f"{np.count_nonzero(broken)} directions are partly NaN or infinite "
                                   f"(first: {wi[np.flatnonzero(broken)[0]].tolist()}); a lost sample is a "
                                   "whole row of NaN")
    wi = np.where(lost[:, None], np.array([0.0, 0.0, 1.0]), wi)  # any direction: its weight is 0
    wo = np.broadcast_to(np.asarray(wo, np.float64), wi.shape).copy()
    value = np.asarray(f(wi, wo), np.float64)
    value = value.reshape(value.shape[0], -1)  # RGB or scalar
    usable = ~lost & (pdf > 0)
    weight = np.where(usable, np.abs(wi[:, 2]) / np.where(usable, pdf, 1.0), 0.0)
    estimates = np.where(usable[:, None], value, 0.0) * weight[:, None]
    mean = estimates.mean(axis=0)
    se = estimates.std(axis=0, ddof=1) / np.sqrt(len(estimates))
    k = int(np.argmax(mean))  # the channel closest to breaking energy conservation
    return AlbedoEstimate(float(mean[k]), float(se[k]), len(estimates))


class EnergyResult(NamedTuple):
    passed: bool
    albedo: np.ndarray          # ρ(ωo) per outgoing direction tested
    standard_error: np.ndarray
    worst_direction: np.ndarray
    alpha: float
    message: str


def energy_conservation_test(f: Callable, wos=None, *, n_samples=100_000, seed=0, sample=None,
                             transmission=False, alpha=0.01, runs=1, rtol=1e-5, sample_dim=2) -> EnergyResult:
    """One-sided z-test of ρ(ωo) ≤ 1 over a set of outgoing directions (energy conservation).

    For each ωo, H₀: ρ(ωo) ≤ 1 is rejected when z = (ρ̂ − 1)/σ̂ > Φ⁻¹(1 − α_run), with the
    Šidák correction over the directions times `runs`; `rtol` forgives the rounding of a float32
    BSDF (a zero-variance estimate of ρ = 1 may read 1 + 1e-7). Default ωo: 8 elevations from
    grazing to normal incidence. A lossless BSDF (ρ = 1) passes, as it should. `sample` and
    `sample_dim` are `directional_albedo`'s (lost samples as rows of NaN).
    """
    if wos is None:
        cos_o = np.linspace(0.05, 1.0, 8)
        wos = np.stack([np.sqrt(1.0 - cos_o ** 2), np.zeros_like(cos_o), cos_o], axis=-1)
    wos = np.atleast_2d(np.asarray(wos, np.float64))
    alpha_run = float(sidak_alpha(alpha, runs * len(wos)))
    from scipy import stats

    z_crit = stats.norm.isf(alpha_run)
    est = [directional_albedo(f, wo, n_samples=n_samples, seed=seed + i, sample=sample,
                              transmission=transmission, sample_dim=sample_dim) for i, wo in enumerate(wos)]
    albedo = np.array([e.albedo for e in est])
    se = np.array([e.standard_error for e in est])
    bound = 1.0 + z_crit * se + rtol
    ok = np.isfinite(albedo) & (albedo <= bound)
    worst = int(np.argmax(albedo - bound))
    message = (f"max ρ(ωo) = {albedo[worst]:.5f} ± {se[worst]:.2g} at ωo = {np.round(wos[worst], 4)}: "
               f"Δ = {albedo[worst] - 1:+.3g} against the bound 1 + {z_crit:.2f}σ + rtol = {bound[worst]:.5f} "
               f"(one-sided z-test at α = {alpha_run:.3g} per direction, Šidák over {len(wos)} × {runs})")
    return EnergyResult(bool(ok.all()), albedo, se, wos[worst], alpha_run, message)


class ReciprocityResult(NamedTuple):
    passed: bool
    max_relative_error: float
    worst_pair: tuple
    message: str


def reciprocity_test(f: Callable, *, n_pairs=10_000, seed=0, rtol=1e-5, atol=1e-7,
                     transmission=False) -> ReciprocityResult:
    """Helmholtz reciprocity f(ωi, ωo) = f(ωo, ωi) on random direction pairs.

    Pairs are uniform on the upper hemisphere (the whole sphere with `transmission`; a refractive
    BSDF obeys the generalised f(ωi, ωo)/η_o² = f(ωo, ωi)/η_i², which this plain test does not
    model). Passes when |f(ωi, ωo) − f(ωo, ωi)| ≤ atol + rtol·max(|f|) for every pair and channel.
    """
    rng = np.random.default_rng(seed)
    a, _ = _uniform_sphere(rng.random((int(n_pairs), 2)))
    b, _ = _uniform_sphere(rng.random((int(n_pairs), 2)))
    if not transmission:
        a[:, 2], b[:, 2] = np.abs(a[:, 2]), np.abs(b[:, 2])
    fab = np.asarray(f(a, b), np.float64).reshape(len(a), -1)
    fba = np.asarray(f(b, a), np.float64).reshape(len(a), -1)
    scale = np.maximum(np.abs(fab), np.abs(fba))
    err = np.abs(fab - fba)
    bad = ~(err <= atol + rtol * scale)
    rel = np.where(scale > 0, err / np.where(scale > 0, scale, 1.0), 0.0)
    rel = np.where(np.isfinite(err), rel, np.inf)
    worst = np.unravel_index(int(np.argmax(np.where(bad, np.inf, rel))), rel.shape)[0]
    passed = not bad.any()
    message = (f"max |f(ωi,ωo) − f(ωo,ωi)|/|f| = {float(rel.max()):.3g} against rtol = {rtol:g} "
               f"(atol = {atol:g}); {int(bad.any(axis=1).sum())} of {len(a)} pairs break reciprocity")
    return ReciprocityResult(bool(passed), float(rel.max()), (a[worst], b[worst]), message)
