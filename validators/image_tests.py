"""Statistical tests of a rendered image against a reference, usable on any renderer's output.

A Monte Carlo image x is an estimate of the true image μ: in each pixel x = μ + noise, the noise
of zero mean and variance σ²_x. The reference μ̂ is itself an estimate with variance σ²_μ̂ (zero for
a deterministic method). These tests ask whether x − μ̂ is noise, or something more.

Which variance: σ²_x is the variance of the pixel's *mean*, the per-sample variance s² divided by
the samples per pixel n (σ²_x = s²/n; from Mitsuba's `moment` integrator, (m₂ − m₁²)/(n − 1)).
`pixel_z_test`, `pooled_bias_test` and `compare_renders` want that; `noise_ratio` wants the
per-sample variance s² itself. Neither is a standard deviation.

- `compare_renders`: the one to call. It runs the three tests below at α/3 each (Šidák, so that
  together they keep α) and passes when all do; it warns when the variances look mis-specified.
- `pixel_z_test`: the render test of Mitsuba 3 (`test_renders.py`). With the variances known,
  z = (x − μ̂) / √(σ²_x + σ²_μ̂) is standard normal in each pixel and channel; its two-sided p-value
  is p = 2(1 − Φ(|z|)). A value passes when p > α_px, where α_px = 1 − (1 − α)^(1/N) is the Šidák
  correction over the N values; the image passes when at least `required_share` (99.75 %) of its
  values pass. Blind to a small bias spread over the image (a light 5 % too bright fails only
  the few pixels of the light itself): run the two below as well.
- `pooled_bias_test`: the whole image's error in units of its standard error, per channel,
  Z_c = Σ_p (x − μ̂)_pc / √Σ_p (σ²_x + σ²_μ̂)_pc, standard normal under H0; two-sided, Šidák over
  the channels. It adds up a bias too small to see in any pixel.
- `block_bias_test`: for a submission whose variance is unknown. The residual r = x − μ̂ is
  averaged over B×B blocks; in block b, a one-sample Student's t-test of
  H0: |E[r̄_b]| ≤ δ_b (the block's mean error is within the tolerance δ_b) uses
  t_b = (|r̄_b| − δ_b) / (s_b / √n_b), s_b the sample standard deviation of r in the block, n_b its
  pixel count, one-sided p_b = 1 − F_t(t_b; n_b − 1), Šidák-corrected over the blocks and
  channels. Averaging over a block makes the test blind to zero-mean noise and to how a renderer
  spreads radiance over neighbouring pixels (its pixel filter), and sensitive to bias.
- `smallest_bias_caught`, `render_samples_needed`: the power of `compare_renders`, stated: the
  smallest bias it catches from given variances, and the spp a wanted sensitivity needs.
- `noise_ratio`: how noisy x is, in units of a per-sample variance image s² (the variance of one
  sample of the oracle's estimator). From the high-pass residual d = r − box₃(r), whose variance is
  (8/9)·σ² for independent pixel noise, ρ = mean_p min(d²_p / ((8/9)·s̄²_p), c), s̄² = box₅(s²) (a
  local average, so that a noisy s² does not inflate 1/s²), c = 8 a cap on single fireflies. For the
  oracle's own estimator at n samples per pixel ρ ≈ 1/n, so 1/ρ is the submission's "equivalent
  spp". A mean, not a median, because Monte Carlo noise at low spp is heavy-tailed (mostly dark
  samples, a few bright ones); the reference's edges, where another renderer's pixel filter differs
  from the oracle's, are left out (where the reference's own high-pass exceeds 3 of its standard
  deviations).

Inputs are NumPy arrays (H, W, 3) (or any matching shapes); nothing here knows about files or scenes.
A walk-through with two Mitsuba 3 renders is docs/renderer_authors.md. The normal and Student tails
are `statistics.normal_sf` / `normal_isf` / `student_t_sf` (scipy.special, what scipy.stats computes,
bit for bit), so that a grade does not import scipy.stats, slow to import.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage

from .statistics import StatisticsInputError, normal_isf, normal_sf, sidak_alpha, student_t_sf


class PixelZTest(NamedTuple):
    passed: bool
    share: float  # share of values with p > alpha_pixel
    required_share: float
    alpha: float  # family-wise significance
    alpha_pixel: float  # Šidák-corrected per-value significance
    z: np.ndarray  # z statistic per value
    p_value: np.ndarray
    pixel_passed: np.ndarray  # bool per value
    message: str


def pixel_z_test(image, reference, variance, reference_variance=None, *, alpha=0.01, required_share=0.9975,
                 min_std=1e-8, mask=None) -> PixelZTest:
    """Per-pixel z-test of `image` against `reference` at family-wise level α (see module doc).

    `variance` and `reference_variance` are the variances of each pixel's *mean* (σ² = s²/spp),
    not a per-sample variance nor a standard deviation: either is accepted silently and makes the
    test blind (a 20 % brighter light passes); `compare_renders` warns about it.
    z = (x − μ̂)/√(σ²_x + σ²_μ̂), p = 2(1 − Φ(|z|)); a value passes when p > 1 − (1 − α)^(1/N)
    (Šidák over the N values), the image when `required_share` of them do.
    `min_std` keeps z finite where both variances are zero; `mask` (bool, broadcastable) selects
    the values tested. Alone it misses a small bias spread over the image: see `compare_renders`."""
    x = np.asarray(image, np.float64)
    mu = np.asarray(reference, np.float64)
    var = np.broadcast_to(np.asarray(variance, np.float64), x.shape)
    if reference_variance is not None:
        var = var + np.asarray(reference_variance, np.float64)
    std = np.maximum(np.sqrt(np.maximum(var, 0.0)), min_std)
    z = (x - mu) / std
    p = 2.0 * normal_sf(np.abs(z))
    selected = np.ones(x.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), x.shape)
    n = int(selected.sum())
    if n == 0:
        raise StatisticsInputError("no values to test: the mask selects none")
    a_px = sidak_alpha(alpha, n)
    ok = (p > a_px) | ~selected
    share = float(ok[selected].mean())
    passed = share >= required_share
    message = (f"{100 * share:.2f} % of {n} pixel values are consistent with the reference and its variance "
               f"(z-test at α = {alpha:.4g} Šidák-corrected to {a_px:.2e} per value; {100 * required_share:.2f} % needed)")
    return PixelZTest(passed, share, required_share, alpha, a_px, z, p, ok, message)


class BlockBiasTest(NamedTuple):
    passed: bool
    share: float  # share of tested blocks (× channels) consistent with H0
    required_share: float
    alpha: float
    alpha_block: float
    block: int  # block side in pixels
    mean_error: np.ndarray  # r̄_b, (By, Bx, C)
    tolerance: np.ndarray  # δ_b
    t: np.ndarray
    p_value: np.ndarray
    block_passed: np.ndarray  # bool (By, Bx, C); untested blocks count as passed
    tested: np.ndarray  # bool (By, Bx, C)
    message: str


def block_sums(a, block):
    """Sums of `a` (H, W, ...) over block×block tiles (the last partial tiles included)."""
    h, w = a.shape[:2]
    by, bx = -(-h // block), -(-w // block)
    pad = [(0, by * block - h), (0, bx * block - w)] + [(0, 0)] * (a.ndim - 2)
    a = np.pad(a, pad)
    return a.reshape(by, block, bx, block, *a.shape[2:]).sum(axis=(1, 3))


def block_bias_test(image, reference, *, block=16, tolerance=0.0, weight=None, alpha=0.01,
                    required_share=1.0, min_pixels=8) -> BlockBiasTest:
    """Block-wise t-test of H0: |E[x − μ̂]| ≤ δ_b at family-wise level α, Šidák over the blocks
    and channels (see module doc). It takes no variance: it estimates each block's spread from the
    residuals themselves, so it still holds when the variances given elsewhere are wrong.

    tolerance: δ, a scalar or an array broadcastable to the blocks (By, Bx, C) — the error allowed
    for reasons that are not bias (quantisation, float round-off, a different but valid sampler).
    weight: 0/1 per pixel (H, W) or value (H, W, C): pixels to leave out (NaN, clipped) get 0.
    A block with fewer than `min_pixels` pixels is not tested."""
    x = np.asarray(image, np.float64)
    mu = np.asarray(reference, np.float64)
    r = x - mu
    if weight is None:
        w = np.ones(r.shape)
    else:
        weight = np.asarray(weight, np.float64)
        w = np.broadcast_to(weight.reshape(weight.shape + (1,) * (r.ndim - weight.ndim)), r.shape)
    r = np.where(w > 0, r, 0.0)
    n = block_sums(w, block)
    s1 = block_sums(r * w, block)
    s2 = block_sums(r * r * w, block)
    tested = n >= min_pixels
    n_safe = np.maximum(n, 2)
    mean = s1 / n_safe
    sample_var = np.maximum(s2 - n_safe * mean ** 2, 0.0) / (n_safe - 1)
    se = np.sqrt(sample_var / n_safe)
    delta = np.broadcast_to(np.asarray(tolerance, np.float64), mean.shape)
    excess = np.abs(mean) - delta
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(se > 0, excess / se, np.where(excess > 0, np.inf, -np.inf))
    p = student_t_sf(t, n_safe - 1)
    count = int(tested.sum())
    if count == 0:
        raise StatisticsInputError(f"no block has {min_pixels} pixels to test: use a smaller block than {block}")
    a_b = sidak_alpha(alpha, count)
    ok = (p > a_b) | ~tested
    share = float(ok[tested].mean())
    passed = share >= required_share
    message = (f"{100 * share:.2f} % of {count} blocks of {block}×{block} pixels (per channel) have a mean "
               f"error within tolerance (t-test at α = {alpha:.4g}, Šidák-corrected to {a_b:.2e} per block; "
               f"{100 * required_share:.2f} % needed)")
    return BlockBiasTest(passed, share, required_share, alpha, a_b, block, mean, delta, t, p, ok, tested, message)


class PooledBiasTest(NamedTuple):
    passed: bool
    z: np.ndarray  # Z_c per channel
    p_value: np.ndarray
    alpha: float
    alpha_channel: float  # Šidák-corrected per channel
    relative_bias: np.ndarray  # Σ(x − μ̂)/Σμ̂ per channel, for the message
    message: str


def _values(a, shape, name):
    a = np.asarray(a, np.float64)
    try:
        return np.broadcast_to(a, shape)
    except ValueError:
        raise StatisticsInputError(f"{name} has shape {a.shape}; it must match the image, {shape}") from None


def pooled_bias_test(image, reference, variance, reference_variance=None, *, alpha=0.01,
                     mask=None) -> PooledBiasTest:
    """Whole-image bias test at family-wise level α: per channel c,
    Z_c = Σ_p (x − μ̂)_pc / √Σ_p (σ²_x + σ²_μ̂)_pc, standard normal under H0 (the central limit
    theorem over the pixels), two-sided, Šidák over the channels. `variance` and
    `reference_variance` are the variances of each pixel's *mean* (s²/spp), as for `pixel_z_test`.
    A bias of b in every pixel of n is found once b√n exceeds a few σ: a light 5 % too bright, which
    no single pixel shows. `mask` (bool, broadcastable) selects the values summed."""
    x = np.asarray(image, np.float64)
    mu = _values(reference, x.shape, "reference")
    var = _values(variance, x.shape, "variance")
    if reference_variance is not None:
        var = var + _values(reference_variance, x.shape, "reference_variance")
    keep = np.ones(x.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), x.shape)
    axes = tuple(range(min(2, x.ndim)))
    r = np.where(keep, x - mu, 0.0)
    total_var = np.where(keep, np.maximum(var, 0.0), 0.0).sum(axis=axes)
    total = r.sum(axis=axes)
    if not np.all(keep.any(axis=axes)):
        raise StatisticsInputError("no values to test: the mask selects none in a channel")
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(total_var > 0, total / np.sqrt(total_var), np.where(total == 0, 0.0, np.inf))
        rel = total / np.where(keep, mu, 0.0).sum(axis=axes)
    z, rel = np.atleast_1d(z), np.atleast_1d(rel)
    p = 2.0 * normal_sf(np.abs(z))
    a_c = float(sidak_alpha(alpha, z.size))
    passed = bool(np.all(p > a_c))
    worst = int(np.argmax(np.abs(z)))
    message = (f"pooled error {100 * rel[worst]:+.2f} % (channel {worst}): Z = {z[worst]:+.2f}, "
               f"p = {p[worst]:.3g} {'>' if passed else '≤'} α = {a_c:.2e} (α = {alpha:.4g} Šidák over "
               f"{z.size} channels)")
    return PooledBiasTest(passed, z, p, alpha, a_c, rel, message)


def _local_variance(var):
    """max(σ², box₃(σ²)) per channel: a variance estimated as 0 from few samples borrows its neighbours'."""
    size = (3, 3) + (1,) * (var.ndim - 2)
    return np.maximum(var, ndimage.uniform_filter(var, size=size, mode="nearest"))


class VarianceWarning(UserWarning):
    """The variances given to `compare_renders` look mis-specified (mean z² far from 1)."""


class RenderComparison(NamedTuple):
    passed: bool
    pixel: PixelZTest
    block: BlockBiasTest
    pooled: PooledBiasTest
    mean_z2: float  # mean z² over the values that pass the pixel test: ≈ 1 when the variances are right
    variance_warning: str | None
    alpha: float  # family-wise, over the three tests
    message: str


def compare_renders(image, reference, var_image, var_reference=None, *, alpha=0.01, block=16,
                    required_share=0.9975, mask=None, variance_band=(0.25, 4.0), local_variance=True,
                    warn=True) -> RenderComparison:
    """Is `image` the same picture as `reference`, up to the noise their variances say? Three tests
    at α₃ = 1 − (1 − α)^(1/3) each (Šidák, family-wise level α), passing only when all do:
    `pixel_z_test` (a value far outside its noise), `block_bias_test` on `block`×`block` tiles
    (a local bias, whatever the variances) and `pooled_bias_test` (a bias spread over the image).

    `var_image` and `var_reference` are the variances of each pixel's *mean*, s²/spp (from
    Mitsuba's `moment` integrator with a box filter: (m₂ − m₁²)/(spp − 1)); `var_reference` may be
    None for a noise-free reference. Variances estimated from the samples need some samples per
    pixel (16 or more; at 1 spp they are 0), and even then a pixel none of whose samples reached
    the light reads 0; with `local_variance` each variance is taken as the larger of its own and
    its 3×3 neighbourhood's mean (it never shrinks, so the tests only become more lenient).

    Mis-specified variances (a per-sample variance, a standard deviation, a variance of the wrong
    spp) show as a mean z² far from 1 over the values that pass the pixel test; outside
    `variance_band` the result carries `variance_warning` and, with `warn`, a VarianceWarning is
    issued. The default band lets σ be off by a factor of 2 either way: a stratified sampler's
    sample variance overestimates the variance of its mean (mean z² ≈ 0.5–0.7 for the oracle's
    jittered path tracer at 32 spp), which makes the tests lenient, not wrong.
    `mask` (bool, broadcastable to the image) selects the values tested."""
    x = np.asarray(image, np.float64)
    if x.ndim < 2:
        raise StatisticsInputError(f"image has shape {x.shape}; pass an image (H, W) or (H, W, C)")
    mu = _values(reference, x.shape, "reference")
    var_x = _values(var_image, x.shape, "var_image")
    var_r = None if var_reference is None else _values(var_reference, x.shape, "var_reference")
    for name, a in (("image", x), ("reference", mu), ("var_image", var_x), ("var_reference", var_r)):
        if a is not None and not np.all(np.isfinite(a)):
            raise StatisticsInputError(f"{name} has {np.count_nonzero(~np.isfinite(a))} values that are not finite")
    for name, a in (("var_image", var_x), ("var_reference", var_r)):
        if a is not None and np.any(a < 0):
            raise StatisticsInputError(f"{name} has negative values: pass variances (of the pixel mean), "
                                       "not residuals")
    if local_variance:
        var_x = _local_variance(var_x)
        var_r = None if var_r is None else _local_variance(var_r)
    a3 = float(sidak_alpha(alpha, 3))
    selected = np.ones(x.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), x.shape)
    pixel = pixel_z_test(x, mu, var_x, var_r, alpha=a3, required_share=required_share, mask=selected)
    weight = selected.astype(np.float64)
    blocks = block_bias_test(x, mu, block=min(block, *x.shape[:2]), weight=weight, alpha=a3)
    pooled = pooled_bias_test(x, mu, var_x, var_r, alpha=a3, mask=selected)

    total = var_x if var_r is None else var_x + var_r
    agree = pixel.pixel_passed & selected & (total > 0)
    mean_z2 = float(np.mean(pixel.z[agree] ** 2)) if agree.any() else float("nan")
    low, high = variance_band
    variance_warning = None
    if np.isfinite(mean_z2) and not low <= mean_z2 <= high:
        way = ("too large (a per-sample variance, or a standard deviation, where the variance of the "
               "pixel mean s²/spp is wanted?)" if mean_z2 < low else
               "too small (divided by spp twice?), or the images differ by more than noise")
        variance_warning = (f"mean z² = {mean_z2:.3g} over the {int(agree.sum())} values that agree, "
                            f"outside [{low:g}, {high:g}]: the variances look {way}")
        if warn:
            warnings.warn(variance_warning, VarianceWarning, stacklevel=2)
    passed = pixel.passed and blocks.passed and pooled.passed
    verdict = "the renders agree" if passed else "the renders differ"
    message = (f"{verdict} (α = {alpha:.4g}, {a3:.4g} per test): pixels: {pixel.message}; blocks: {blocks.message}; "
               f"pooled: {pooled.message}" + (f"; WARNING: {variance_warning}" if variance_warning else ""))
    return RenderComparison(bool(passed), pixel, blocks, pooled, mean_z2, variance_warning, alpha, message)


def _pooled_critical(alpha, power, channels):
    """z_{1−α_c/2} + z_power: the pooled Z a bias must reach to be caught with probability `power`,
    α_c the level compare_renders holds each channel's pooled test to."""
    a_c = float(sidak_alpha(float(sidak_alpha(alpha, 3)), channels))
    return float(normal_isf(a_c / 2) + normal_isf(1.0 - power))


def _pooled_sums(reference, var_image, var_reference, local_variance):
    mu = np.asarray(reference, np.float64)
    var_x = _values(var_image, mu.shape, "var_image")
    var_r = np.zeros(mu.shape) if var_reference is None else _values(var_reference, mu.shape, "var_reference")
    if local_variance:
        var_x, var_r = _local_variance(var_x), _local_variance(var_r)
    axes = tuple(range(min(2, mu.ndim)))
    return np.atleast_1d(mu.sum(axis=axes)), np.atleast_1d(var_x.sum(axis=axes)), np.atleast_1d(var_r.sum(axis=axes))


def smallest_bias_caught(reference, var_image, var_reference=None, *, alpha=0.01, power=0.9,
                         local_variance=True):
    """The smallest relative bias b (every pixel b·100 % too bright, per channel) that
    `compare_renders` catches with probability `power`, through its pooled test:
        b = (z_{1−α_c/2} + z_power) · √Σ(σ²_x + σ²_μ̂) / Σ μ̂,
    α_c = Šidák(Šidák(α, 3), channels), the variances taken as compare_renders takes them. A light
    k % too bright in a scene it alone lights is a bias of k %. The variances scale as 1/spp, so b
    as 1/√spp (`render_samples_needed` inverts it)."""
    mu, var_x, var_r = _pooled_sums(reference, var_image, var_reference, local_variance)
    return _pooled_critical(alpha, power, mu.size) * np.sqrt(var_x + var_r) / np.abs(mu)


def render_samples_needed(bias, reference, var_image, spp, var_reference=None, *, alpha=0.01, power=0.9,
                          local_variance=True):
    """The samples per pixel the image needs (its variances `var_image` measured at `spp`, the
    reference's kept) for `compare_renders` to catch a relative bias `bias` with probability `power`,
    per channel: the spp' solving b·Σμ̂ = (z_{1−α_c/2} + z_power)·√(Σσ²_x·spp/spp' + Σσ²_μ̂);
    inf where the reference's own noise alone hides the bias (render the reference longer)."""
    mu, var_x, var_r = _pooled_sums(reference, var_image, var_reference, local_variance)
    room = (float(bias) * np.abs(mu) / _pooled_critical(alpha, power, mu.size)) ** 2 - var_r
    with np.errstate(divide="ignore"):
        needed = spp * var_x / np.where(room > 0, room, 1.0)
        return np.where(room > 0, np.ceil(needed * (1 - 1e-12)), np.inf)  # 64.00000000001 is 64


def high_pass(a):
    """d = a − box₃(a) per channel: removes the picture up to linear trends, keeps pixel noise
    (variance (8/9)·σ² for independent noise)."""
    a = np.asarray(a, np.float64)
    size = (3, 3) + (1,) * (a.ndim - 2)
    return a - ndimage.uniform_filter(a, size=size, mode="reflect")


CHI2_1_MEDIAN = 0.45494  # the median of a χ²₁ variable, in units of its mean
_PADDING = {"nearest": "edge", "reflect": "symmetric"}  # scipy.ndimage's boundary modes, as numpy.pad names them


def local_median(a, size=5, mode="nearest"):
    """The median of each channel over the size×size pixels around each pixel (scipy.ndimage's
    median_filter with size=(size, size, 1), the same values, a third of its time: a partial sort
    of the windows at once)."""
    r, k = size // 2, size * size
    padded = np.pad(a, ((r, r), (r, r), (0, 0)), mode=_PADDING[mode])
    out = np.empty(a.shape, np.result_type(a))
    for c in range(a.shape[2]):
        windows = sliding_window_view(padded[..., c], (size, size)).reshape(a.shape[0], a.shape[1], k)
        out[..., c] = np.partition(windows, k // 2, axis=-1)[..., k // 2]
    return out


def local_noise_variance(residual, mode="nearest"):
    """σ² of a residual's pixel noise, per pixel and channel: med₅ₓ₅(d²) / (0.45494·8/9), d its high
    pass (variance (8/9)·σ²) and 0.45494 the median of χ²₁ (a median: robust to edges and fireflies)."""
    return local_median(high_pass(residual) ** 2, 5, mode) / (CHI2_1_MEDIAN * 8.0 / 9.0)


def noise_ratio(image, reference, per_sample_variance, *, reference_variance=None, mask=None, cap=8.0):
    """ρ = mean min(d² / ((8/9)·box₅(s²)), cap), d the high-pass residual of x − μ̂ and s² a
    *per-sample* variance image (the variance of one sample, not of the pixel mean: s² = spp·σ²_x);
    `reference_variance` is the variance of the reference's pixel mean. ρ is ≈ 1/n for the
    oracle's estimator at n spp (plus 1/n_ref for the
    reference's own noise). Left out: pixels where s² = 0, pixels outside `mask`, and, given the
    reference's variance σ²_μ̂, the reference's edges (|high_pass(μ̂)| > 3·√((8/9)σ²_μ̂), dilated by
    a pixel). Returns nan when no pixel is left."""
    d = high_pass(np.asarray(image, np.float64) - np.asarray(reference, np.float64))
    s2 = np.asarray(per_sample_variance, np.float64)
    size = (5, 5) + (1,) * (s2.ndim - 2)
    s2_local = ndimage.uniform_filter(s2, size=size, mode="reflect")
    keep = (s2 > 0) & (s2_local > 0)
    if reference_variance is not None:
        edge = high_pass(reference) ** 2 > 9.0 * (8.0 / 9.0) * np.asarray(reference_variance, np.float64)
        edge = ndimage.maximum_filter(edge.any(axis=-1) if edge.ndim == 3 else edge, size=3)
        keep &= ~(edge[..., None] if d.ndim == 3 else edge)
    if mask is not None:
        m = np.asarray(mask, bool)
        keep &= np.broadcast_to(m.reshape(m.shape + (1,) * (d.ndim - m.ndim)), d.shape)
    if not keep.any():
        return float("nan")
    ratio = d[keep] ** 2 / ((8.0 / 9.0) * s2_local[keep])
    return float(np.mean(np.minimum(ratio, cap)))
