"""Statistical tests of a rendered image against a reference, usable on any renderer's output.

A Monte Carlo image x is an estimate of the true image μ: in each pixel x = μ + noise, the noise
of zero mean and variance σ²_x. The reference μ̂ is itself an estimate with variance σ²_μ̂ (zero for
a deterministic method). These tests ask whether x − μ̂ is noise, or something more.

- `pixel_z_test`: the render test of Mitsuba 3 (`test_renders.py`). With the variances known,
  z = (x − μ̂) / √(σ²_x + σ²_μ̂) is standard normal in each pixel and channel; its two-sided p-value
  is p = 2(1 − Φ(|z|)). A value passes when p > α_px, where α_px = 1 − (1 − α)^(1/N) is the Šidák
  correction over the N values; the image passes when at least `required_share` (99.75 %) of its
  values pass.
- `block_bias_test`: for a submission whose variance is unknown. The residual r = x − μ̂ is
  averaged over B×B blocks; in block b, a one-sample Student's t-test of
  H0: |E[r̄_b]| ≤ δ_b (the block's mean error is within the tolerance δ_b) uses
  t_b = (|r̄_b| − δ_b) / (s_b / √n_b), s_b the sample standard deviation of r in the block, n_b its
  pixel count, one-sided p_b = 1 − F_t(t_b; n_b − 1), Šidák-corrected over the blocks and
  channels. Averaging over a block makes the test blind to zero-mean noise and to how a renderer
  spreads radiance over neighbouring pixels (its pixel filter), and sensitive to bias.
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
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import ndimage, stats

from .statistics import sidak_alpha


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
    """Per-pixel z-test of `image` against `reference`, given the variance of each (see module doc).

    z = (x − μ̂)/√(σ²_x + σ²_μ̂), p = 2(1 − Φ(|z|)); a value passes when p > 1 − (1 − α)^(1/N).
    `min_std` keeps z finite where both variances are zero; `mask` (bool, broadcastable) selects
    the values tested."""
    x = np.asarray(image, np.float64)
    mu = np.asarray(reference, np.float64)
    var = np.broadcast_to(np.asarray(variance, np.float64), x.shape)
    if reference_variance is not None:
        var = var + np.asarray(reference_variance, np.float64)
    std = np.maximum(np.sqrt(np.maximum(var, 0.0)), min_std)
    z = (x - mu) / std
    p = 2.0 * stats.norm.sf(np.abs(z))
    selected = np.ones(x.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), x.shape)
    n = int(selected.sum())
    if n == 0:
        raise ValueError("no values to test")
    a_px = sidak_alpha(alpha, n)
    ok = (p > a_px) | ~selected
    share = float(ok[selected].mean())
    passed = share >= required_share
    message = (f"{100 * share:.2f} % of {n} pixel values are consistent with the reference and its variance "
               f"(z-test at α = {alpha} Šidák-corrected to {a_px:.2e} per value; {100 * required_share:.2f} % needed)")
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
    """Block-wise t-test of H0: |E[x − μ̂]| ≤ δ_b (see module doc).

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
    p = stats.t.sf(t, n_safe - 1)
    count = int(tested.sum())
    if count == 0:
        raise ValueError("no block has enough pixels to test")
    a_b = sidak_alpha(alpha, count)
    ok = (p > a_b) | ~tested
    share = float(ok[tested].mean())
    passed = share >= required_share
    message = (f"{100 * share:.2f} % of {count} blocks of {block}×{block} pixels (per channel) have a mean "
               f"error within tolerance (t-test at α = {alpha}, Šidák-corrected to {a_b:.2e} per block; "
               f"{100 * required_share:.2f} % needed)")
    return BlockBiasTest(passed, share, required_share, alpha, a_b, block, mean, delta, t, p, ok, tested, message)


def high_pass(a):
    """d = a − box₃(a) per channel: removes the picture up to linear trends, keeps pixel noise
    (variance (8/9)·σ² for independent noise)."""
    a = np.asarray(a, np.float64)
    size = (3, 3) + (1,) * (a.ndim - 2)
    return a - ndimage.uniform_filter(a, size=size, mode="reflect")


def noise_ratio(image, reference, per_sample_variance, *, reference_variance=None, mask=None, cap=8.0):
    """ρ = mean min(d² / ((8/9)·box₅(s²)), cap), d the high-pass residual of x − μ̂ and s² a
    per-sample variance image: ≈ 1/n for the oracle's estimator at n spp (plus 1/n_ref for the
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
