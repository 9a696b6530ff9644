"""What a submission's pixels hold beyond their block means: detail at the pixel scale
(`low_resolution`) and shading (`not_shaded`), docs/grading_output.md §Points mean work.

The block test sees means over blocks of several pixels, so an image rendered at a fraction of the
scene's resolution and scaled up, or one flat colour per material, passes it. Two tests look
inside the blocks.

Detail (`detail_test`). Both images are weighted by the reference's local brightness (so a bright
emitter's edge counts as much as a wall's) and taken to the frequency domain by an orthonormal
DCT-II (its even extension has no seam at the border). In the fine band B of radial frequencies
0.35 ≤ |f| < 0.45 cycles per pixel the submission's gain over the reference is

    g = Σ_B X_k R_k / Σ_B (R_k² − v̄),

v̄ the reference's own noise per coefficient (the mean of its weighted variance of the pixel mean):
Monte Carlo noise in either image is independent of the other, so it leaves the numerator's
expectation alone, and the denominator is the reference's signal. g ≈ 1 for a render of the
reference's sampling (a box filter), 0.18–0.8 for other renderers' reconstruction filters (a
Gaussian of σ = 0.5 px against the oracle's point-sampled Whitted images of `shadows` and
`whitted_1980`: 0.26–0.28, σ = 0.6: 0.18–0.20, a tent of radius 1: 0.34–0.35; Mitsuba 3's own
render of the Cornell box with its default Gaussian filter: 0.51, tent 0.68, Lanczos 0.82), and
≤ 0.08 for a render 2× down- and up-sampled by a smooth resampler (box then bilinear, bilinear,
bicubic, Lanczos; 4×: ≤ 0.01). The test is one-sided, H₀: g ≥ DETAIL_MIN_GAIN, at the
grade's α, with the standard error of g from the residuals X_k − g R_k (a sandwich estimate: it
holds whatever the submission's noise). It is judged only where the coarse band (0 < |f| < 0.05)
has the reference's content (gain within COARSE_GAIN): there the picture is right and a missing
fine band means missing resolution, not another picture.

Nearest-neighbour (box) up-sampling keeps edges sharp, so the gain does not see it: its pixels
come in runs of k equal values. Among the pairs of neighbouring pixels across which the reference
changes by more than its noise (and the file's rounding), a correct render has none equal; a k×
replicated one has 1 − 1/k of them (`REPLICATED_SHARE`). Either way the diagnosis gives the factor:
the median length of the runs (replicated), or 0.5 / f½ with f½ the frequency where the gain falls
to ½ (blurred).

Shading (`flat_test`). The submission's exactly equal colours are its regions; where a few of
them (each at least FLAT_MIN_SHARE of the pixels and FLAT_MIN_PIXELS) cover FLAT_COVERAGE of the image while the
reference's radiance varies within them by FLAT_SHADING (rms, relative, its own noise and the
file's rounding taken out), the image is flat colours, not a render of the scene's light. A
correct render's flat regions (the background, a shadow lit by the ambient term alone) are flat
in the reference too.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import fft, ndimage, special

__all__ = ["Detail", "Flat", "detail_test", "flat_test", "DETAIL_BAND", "DETAIL_MIN_GAIN"]

DETAIL_BAND = (0.35, 0.45)  # cycles per pixel, radial: the finest band short of the noisy corners
DETAIL_MIN_GAIN = 0.12  # least gain there: above 2× down-up's (≤ 0.08), below σ = 0.6's (≥ 0.18)
COARSE_BAND = (0.0, 0.05)  # exclusive of the mean
COARSE_GAIN = (0.7, 1.4)  # the picture is right at this scale
PROFILE_STEP = 0.025  # bands of the gain profile that f½ is read from
REPLICATED_SHARE = 0.2  # share of the reference's edges with equal pixels either side (k×: 1 − 1/k)
MIN_EDGES = 50  # least neighbour pairs across a reference edge for the replication test
WEIGHT_SIGMA = 4.0  # px: the reference's local brightness that weights both images
FLAT_COVERAGE = 0.8
FLAT_MIN_SHARE = 0.005  # a region: at least this share of the pixels ...
FLAT_MIN_PIXELS = 64  # ... and this many (an 8× replicated pixel is 64)
FLAT_SHADING = 0.1


class Detail(NamedTuple):
    """The detail test: gain g in DETAIL_BAND and its standard error, the coarse band's gain,
    z = (DETAIL_MIN_GAIN − g)/se, the share of equal neighbours across reference edges, whether
    it could be judged, the verdict ('' | 'blurred' | 'replicated') and the factor."""

    gain: float
    se: float
    coarse_gain: float
    z: float
    replicated_share: float
    testable: bool
    low: str
    factor: float


class Flat(NamedTuple):
    """The shading test: how many colours make the flat regions, the share of pixels they cover,
    the reference's rms relative variation within them, and the verdict."""

    colours: int
    coverage: float
    shading: float
    flat: bool


def detail_test(x, ref, variance=None, *, alpha=0.01, quantum=None, as_handed_in=None) -> Detail:
    """x, ref: (H, W, 3) linear images (the comparison domain, x with any defect undone);
    variance: the reference's variance of the pixel mean, or None (deterministic); quantum: the
    file's rounding in linear radiance per pixel (half a code value), or None; as_handed_in: the
    submission before a defect was undone (a sub-pixel shift undone by interpolation no longer
    has equal neighbours), for the replication test (default x)."""
    x, ref = np.asarray(x, np.float64), np.asarray(ref, np.float64)
    v = None if variance is None else np.broadcast_to(np.asarray(variance, np.float64), ref.shape)
    own = x if as_handed_in is None else np.asarray(as_handed_in, np.float64)
    share, runs, edges = _replication(own, ref, v, quantum)
    lum = ndimage.gaussian_filter(np.abs(ref).mean(axis=-1), WEIGHT_SIGMA, mode="nearest")
    w = (1.0 / (lum + 0.1 * max(float(np.abs(ref).mean()), 1e-12)))[..., None]
    X = fft.dctn(x * w, axes=(0, 1), norm="ortho")
    R = fft.dctn(ref * w, axes=(0, 1), norm="ortho")
    h, wd = ref.shape[:2]
    f = np.hypot((np.arange(h) / (2 * h))[:, None], (np.arange(wd) / (2 * wd))[None, :])
    noise = np.zeros(3) if v is None else (v * w * w).mean(axis=(0, 1))
    g, se, signal_ok = _band_gain(X, R, f, noise, *DETAIL_BAND)
    coarse, _, coarse_ok = _band_gain(X, R, f, noise, *COARSE_BAND, exclude_mean=True)
    right = coarse_ok and COARSE_GAIN[0] <= coarse <= COARSE_GAIN[1]
    testable = bool(signal_ok and right)
    z = (DETAIL_MIN_GAIN - g) / se if testable and se > 0 else float("nan")
    if own is not x and not right:  # the picture as handed in may be the right one at the coarse scale
        own_coarse, _, own_ok = _band_gain(fft.dctn(own * w, axes=(0, 1), norm="ortho"), R, f, noise, *COARSE_BAND,
                                           exclude_mean=True)
        right = own_ok and COARSE_GAIN[0] <= own_coarse <= COARSE_GAIN[1]
    replicated = edges >= MIN_EDGES and share >= REPLICATED_SHARE and right
    blurred = testable and z > special.ndtri(1 - alpha)  # the normal's (1 − α) quantile, as scipy.stats.norm.ppf
    if replicated:
        low, factor = "replicated", float(runs if runs >= 1.5 else 1.0 / max(1.0 - share, 1e-6))
    elif blurred:
        low, factor = "blurred", _factor_from_profile(X, R, f, noise)
    else:
        low, factor = "", 1.0
    return Detail(float(g), float(se), float(coarse), float(z), float(share), testable, low, float(factor))


def _band_gain(X, R, f, noise, lo, hi, exclude_mean=False):
    """(g, its standard error, whether the band holds signal: Σ(R² − v̄) above 4 standard
    deviations of the noise's own sum of squares)."""
    band = (f >= lo) & (f < hi)
    if exclude_mean:
        band &= f > 0
    n = int(band.sum())
    if n == 0:
        return float("nan"), float("nan"), False
    Xb, Rb = X[band], R[band]
    signal = float((Rb ** 2 - noise).sum())
    if not signal > 4.0 * np.sqrt(2.0 * n) * float(noise.sum()) or not signal > 0:
        return float("nan"), float("nan"), False
    g = float((Xb * Rb).sum()) / signal
    se = float(np.sqrt(((Xb - g * Rb) ** 2 * Rb ** 2).sum())) / signal
    return g, se, True


def _factor_from_profile(X, R, f, noise):
    """0.5 / f½, f½ where the gain profile (bands of PROFILE_STEP) first falls to ½."""
    centres, gains = [], []
    for lo in np.arange(PROFILE_STEP, 0.5, PROFILE_STEP):
        g, _, ok = _band_gain(X, R, f, noise, lo, lo + PROFILE_STEP)
        if ok:
            centres.append(lo + PROFILE_STEP / 2)
            gains.append(g)
    prev = (0.0, 1.0)
    for c, g in zip(centres, gains):
        if g <= 0.5:
            c0, g0 = prev
            half = c0 + (c - c0) * (g0 - 0.5) / (g0 - g) if g0 > g else c
            return float(0.5 / max(half, 1e-3))
        prev = (c, g)
    return float(0.5 / centres[-1]) if centres else 1.0


def _replication(x, ref, v, quantum):
    """(share of neighbour pairs across a reference edge whose pixels are equal in x, the median
    length of x's runs of equal pixels ending at such an edge, the number of such pairs), over
    rows and columns."""
    sd = np.zeros(ref.shape) if v is None else np.sqrt(v)
    q = np.zeros(ref.shape) if quantum is None else np.broadcast_to(np.asarray(quantum, np.float64), ref.shape)
    tiny = 1e-3 * max(float(np.abs(ref).mean()), 1e-12)
    equal_total, edges_total, pairs = 0, 0, []
    for axis in (0, 1):
        a = np.moveaxis(x, axis, 0)
        r, s, qq = (np.moveaxis(b, axis, 0) for b in (ref, sd, q))
        dr = np.abs(r[1:] - r[:-1])
        limit = 4.0 * np.sqrt(s[1:] ** 2 + s[:-1] ** 2) + 4.0 * (qq[1:] + qq[:-1]) + tiny
        edge = (dr > limit).any(axis=-1)
        same = np.all(a[1:] == a[:-1], axis=-1)
        equal_total += int((same & edge).sum())
        edges_total += int(edge.sum())
        pairs.append((same, edge))
    share = equal_total / edges_total if edges_total else 0.0
    runs = []
    for same, edge in pairs if share >= REPLICATED_SHARE else ():
        # the run of equal pixels that ends at each edge: count back along the axis
        run = np.ones(same.shape, np.int64)
        for i in range(1, same.shape[0]):
            run[i] = np.where(same[i - 1], run[i - 1] + 1, 1)
        runs.append(run[edge & ~same])
    lengths = np.concatenate(runs) if runs else np.zeros(0)
    return float(share), float(np.median(lengths)) if lengths.size else 1.0, edges_total


def flat_test(x, ref, variance=None, *, quantum=None) -> Flat:
    """x, ref: (H, W, 3) linear images; variance: the reference's variance of the pixel mean or
    None; quantum: half the file's code value in linear radiance, per pixel, or None."""
    x, ref = np.asarray(x, np.float64), np.asarray(ref, np.float64)
    n = x.shape[0] * x.shape[1]
    if np.mean(np.all(x[:, 1:] == x[:, :-1], axis=-1)) < FLAT_COVERAGE / 2:  # most pixels differ from the next
        return Flat(0, 0.0, 0.0, False)
    colours = np.ascontiguousarray(np.asarray(x, np.float32).reshape(n, 3)).view(np.dtype((np.void, 12)))[:, 0]
    _, which, counts = np.unique(colours, return_inverse=True, return_counts=True)
    which = which.reshape(-1)
    big = counts >= max(FLAT_MIN_PIXELS, FLAT_MIN_SHARE * n)
    covered = big[which]
    coverage = float(covered.mean())
    if coverage < FLAT_COVERAGE:
        return Flat(int(big.sum()), coverage, 0.0, False)
    r = ref.reshape(n, 3)
    noise = np.zeros_like(r) if variance is None else np.broadcast_to(np.asarray(variance, np.float64),
                                                                      ref.shape).reshape(n, 3)
    if quantum is not None:  # rounding to code values: uniform over a step, variance step²/12
        noise = noise + (2.0 * np.broadcast_to(np.asarray(quantum, np.float64), ref.shape).reshape(n, 3)) ** 2 / 12
    idx, rr, nn = which[covered], r[covered], noise[covered]
    k = len(counts)
    cnt = np.bincount(idx, minlength=k)[:, None].astype(np.float64)
    sums = np.stack([np.bincount(idx, rr[:, c], minlength=k) for c in range(3)], -1)
    squares = np.stack([np.bincount(idx, rr[:, c] ** 2, minlength=k) for c in range(3)], -1)
    noises = np.stack([np.bincount(idx, nn[:, c], minlength=k) for c in range(3)], -1)
    use = cnt[:, 0] > 1
    mean = sums[use] / cnt[use]
    within = np.maximum(squares[use] / cnt[use] - mean ** 2 - noises[use] / cnt[use], 0.0)
    eps = (0.1 * max(float(np.abs(ref).mean()), 1e-12)) ** 2
    relative = (within / (mean ** 2 + eps)).mean(axis=-1)
    shading = float(np.sqrt(np.sum(cnt[use, 0] * relative) / np.sum(cnt[use, 0])))
    return Flat(int(big.sum()), coverage, shading, shading >= FLAT_SHADING)
