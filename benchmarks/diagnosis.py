"""The diagnosis: which defect of the vocabulary explains a submission's error (docs/grading_output.md §Vocabulary).

Each hypothesis is tried against the reference: does flipping, swapping R and B, decoding sRGB,
rescaling or shifting the submission, rendering the oracle without shadows / reflection /
refraction or with paths cut after k bounces, zooming it as another field of view would, fitting
it as the lights' own renders times a factor each, rescaling one material (per channel, from the
oracle's material-index buffer) or undoing a fitted tone operator (benchmarks/tone.py), explain
most of its error? Errors are measured after a Gaussian blur of σ = 1 px (so noise weighs little):
E(a, b) = mean((a − b)² / (b² + ε)). A hypothesis T is accepted when it
removes more than half of the error above the noise floor E_noise:
E(x) − E(T x) > ½ (E(x) − E_noise), with E(x) > 2 E_noise. Accepted hypotheses are applied one
after the other (greedy, at most three; a fitted operator, a material or a camera ends the search,
for what they leave is their fit's residue). The oracle's variants cost a render each, so they are
looked at only when no cheap hypothesis explains nearly all of the error. A tone operator fits
what a gamma curve or a factor fits, so it is named only when it leaves at most 25 % of the excess
error E(x) − E_noise and less than half of what the best other hypothesis leaves, which must
leave more than noise; the free curve per channel (binned isotonic regression), which fits
anything, only where the others leave 5 % of the excess unexplained.

The hypotheses are data: `HYPOTHESES`, one `Hypothesis` each (its name, what it excludes, how it
proposes a fitted `Candidate`, its words). A new defect is one entry there and its sentence in
VOCABULARY.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import numpy as np
from scipy import ndimage

from gi_oracle.images import srgb_decode, srgb_encode
from gi_oracle.validators.image_tests import local_noise_variance
from gi_oracle.validators.statistics import rank_correlation

from . import tone
from .references import BOUNCE_CUTS

__all__ = ["VOCABULARY", "HYPOTHESES", "Hypothesis", "Candidate", "PairMemo", "search_defects", "undoable_defects",
           "undo_defects", "found_words", "ends_with_a_fit", "Fit"]

VOCABULARY = {
    "wrong_resolution": "The image does not have the scene's width and height.",
    "unreadable": "The file is not an image the grader can read, or its header was refused.",
    "nan_or_inf": "Some pixels are NaN or infinite: look for a division by zero, sqrt of a negative "
                  "number or an uninitialised value.",
    "vertical_flip": "The image is upside down: row 0 is the top of the picture (y = 1 − 2(j+0.5)/H).",
    "horizontal_flip": "The image is mirrored left-right: check the camera's right vector, f × up.",
    "channel_order_bgr": "Red and blue are swapped: the file wants R, G, B in that order.",
    "gamma_encoded": "The values are sRGB (gamma) encoded where linear radiance was due (or encoded twice).",
    "not_gamma_encoded": "Linear values were written to a PNG/PPM, which should hold sRGB-encoded values.",
    "exposure_scale": "The picture is right but uniformly too bright or too dark (a global factor).",
    "misaligned": "The image is shifted against the reference's pixels (docs/conventions.md §Camera).",
    "missing_shadows": "Shadows are missing: cast a shadow ray to each light before adding its term.",
    "missing_reflection": "Mirror reflections are missing (kr · reflected ray).",
    "missing_refraction": "Refraction is missing (kt · transmitted ray by Snell's law).",
    "tone_mapped": "The image is a tone-mapped, display-referred picture (a monotone non-linear curve of the "
                   "radiance, such as Filmic, AgX, Reinhard or ACES): write linear radiance, with no view transform.",
    "missing_indirect": "Indirect light is missing: your paths stop too early (after k bounces); let them go on "
                        "(Russian roulette ends them without bias).",
    "wrong_material": "The error sits on one material: check its albedo (or emission) and how it is read.",
    "wrong_camera": "The picture is the scene seen through another camera (field of view): check how the camera is read.",
    "wrong_light": "One light's intensity is off by a factor while the others match: check its units and how it is read.",
    "too_noisy": "The image is too noisy: use more samples per pixel.",
    "blank_image": "The image is (nearly) all one value: nothing of the scene was rendered.",
    "not_shaded": "The image is flat colours, one per region, without shading: not a render of the scene's light.",
    "low_resolution": "The image was rendered smaller than the scene's resolution and scaled up: it lacks the "
                      "detail of its pixels.",
    "biased": "The image differs from the reference by more than noise, in a way none of the other "
              "diagnoses explains.",
}
TONE_PREFERENCE = 2.0  # a fitted tone curve must leave half the excess error of any simpler explanation ...
TONE_LEFT = 0.05  # ... which must leave this share of the excess unexplained; and the curve at most
TONE_LEAVES = 0.25  # this share
TONE_SIMPLER = 1.5  # a simpler operator is named when its excess error is within this factor of the best's
TONE_RANK = 0.9  # and the image must keep the reference's order of pixels (a flipped image is no curve of it)
MATERIAL_SHARE = 0.005  # least share of the pixels a material must cover to be judged alone
MATERIAL_REST = 0.03  # the other materials' ratio must stay within this of 1 (the error is confined) ...
MATERIAL_BLEED = 0.25  # ... or within this share of the material's own error (the light it reflects onto them)


def _srgb_decode_extended(v):
    """sRGB decoding continued above 1 (values a renderer encoded without clipping)."""
    v = np.maximum(v, 0.0)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def _smooth(a):
    return ndimage.gaussian_filter(a, sigma=(1.0, 1.0, 0), mode="nearest")


class Fit:
    """E(a, b) = mean((G∗a − G∗b)² / ((G∗b)² + ε)) inside a margin, G a Gaussian of σ = 1 px."""

    def __init__(self, shape, margin):
        h, w = shape[:2]
        self.mask = np.zeros((h, w, 1), bool)
        m = min(margin, h // 4, w // 4)
        self.mask[m:h - m, m:w - m] = True

    def error(self, a_s, b_s):
        return self.error_to(b_s)(a_s)

    def error_to(self, b_s):
        """E(·, b_s) as a function of a_s (and of the pixels compared, the margin's by default), b's
        denominator computed once (for a search of shifts or zooms)."""
        den = b_s ** 2 + self.eps(b_s)

        def error(a_s, mask=None):
            inside = self.mask if mask is None else mask
            return float(_channel_mean((a_s - b_s) ** 2 / den)[inside[..., 0]].mean())
        return error

    @staticmethod
    def eps(b_s):
        """E's ε: (a tenth of b's mean)², so dark pixels weigh as the image's tenth-brightest do."""
        return (0.1 * max(float(np.mean(b_s)), 1e-6)) ** 2

    def weights(self, b_s):
        """E's weight of each pixel and channel, inside the margin: 1/(b² + ε), 0 outside."""
        return np.broadcast_to(self.mask, b_s.shape) / (b_s ** 2 + self.eps(b_s))

    def noise_floor(self, a, b, b_s, var=None):
        """Expected E from pixel noise alone: the noise variance, from the local median of the
        high-pass residual (robust to edges; `var`: local_noise_variance(a − b) where already had),
        shrunk by the blur's Σ G² = 1/(4πσ²)."""
        var = local_noise_variance(a - b) if var is None else var
        eps = (0.1 * max(float(np.mean(b_s)), 1e-6)) ** 2
        e = var / (4 * np.pi) / (b_s ** 2 + eps)
        return float(_channel_mean(e)[self.mask[..., 0]].mean())


def _channel_mean(e):
    """The mean over the last axis (the channels), added in order: np.mean's values, without its
    slow reduction over a short axis (a quarter of its time)."""
    total = e[..., 0]
    for c in range(1, e.shape[-1]):
        total = total + e[..., c]
    return total / e.shape[-1]


def _shifted(a_s, dy, dx, spectrum=None):
    """a_s (H, W, C) moved by (dy, dx) pixels: integers by rolling, fractions by the Fourier shift
    theorem (`spectrum`: `_spectrum(a_s)`, where the caller shifts it often)."""
    if float(dy).is_integer() and float(dx).is_integer():
        return np.roll(a_s, (int(dy), int(dx)), axis=(0, 1))
    f = _spectrum(a_s) if spectrum is None else spectrum
    h, w = a_s.shape[:2]
    moved = np.fft.irfft2(f * _shift_phase(h, w, dy, dx), s=(h, w), axes=(1, 2))
    return np.ascontiguousarray(np.moveaxis(moved, 0, -1))


def _spectrum(a):
    """The real image a's spectrum over its two first axes, channels first: (C, H, W // 2 + 1)."""
    return np.fft.rfft2(np.moveaxis(a, -1, 0), axes=(1, 2))


def _shift_phase(h, w, dy, dx):
    """e^(−2πi(k_y·dy + k_x·dx)) over the half spectrum of a real H×W image. The shifted image is
    the real part of the shifted spectrum's inverse, the inverse of its Hermitian part; the two
    differ where a frequency is its own negative (the Nyquist row and column of an even side), and
    there the phase is its real part: cos(π·dy), cos(π·dx), cos(π(dy + dx)) at their corner."""
    py = np.exp(-2j * np.pi * dy * np.fft.fftfreq(h))
    px = np.exp(-2j * np.pi * dx * np.fft.fftfreq(w)[: w // 2 + 1])
    if h % 2 == 0:
        py[h // 2] = np.cos(np.pi * dy)
    if w % 2 == 0:
        px[w // 2] = np.cos(np.pi * dx)
    phase = np.outer(py, px)  # (the phases of ndimage.fourier_shift, made per axis: a fifth of its time)
    if h % 2 == 0 and w % 2 == 0:
        phase[h // 2, w // 2] = np.cos(np.pi * (dy + dx))
    return phase


def _exposure_factor(x_s, r_s, mask, display):
    """k with x ≈ k·μ̂, regressing x on μ̂ (unbiased under zero-mean noise in x), relative weights."""
    eps = (0.1 * max(float(np.mean(r_s)), 1e-6)) ** 2
    w = np.broadcast_to(mask, x_s.shape) / (r_s ** 2 + eps)
    if display:
        w = w * ((x_s < 0.95) & (r_s < 0.95))
    den = float(np.sum(w * r_s * r_s))
    return float(np.sum(w * x_s * r_s) / den) if den > 0 else 1.0


def tone_curve(x_s, r_s, mask, bins=64):
    """Per channel, the increasing curve f with x ≈ f(μ̂): the medians of the smoothed x in
    quantile bins of μ̂, made increasing (binned isotonic regression of x on μ̂; regressing on the
    reference, the image with little noise, keeps the curve from flattening), as (μ̂, x) knots."""
    knots = []
    for c in range(x_s.shape[-1]):
        xs, rs = x_s[..., c][mask[..., 0]], r_s[..., c][mask[..., 0]]
        order = np.argsort(rs, kind="stable")
        groups = np.array_split(order, min(bins, len(order)))
        rm = np.array([np.median(rs[g]) for g in groups])
        xm = np.array([np.median(xs[g]) for g in groups])
        ru, which = np.unique(rm, return_inverse=True)
        if len(ru) < 4:
            return None
        xu = np.bincount(which, weights=xm) / np.bincount(which)
        knots.append((ru, np.maximum.accumulate(xu)))
    return knots


def _same_order(x_s, r_s, mask):
    """A curve keeps the order of the pixels: Spearman's rank correlation of the smoothed x and μ̂
    at least TONE_RANK in every channel (a correct or tone-mapped render ≥ 0.95, a flipped one < 0.45)."""
    m = mask[..., 0]
    for c in range(x_s.shape[-1]):
        a, b = x_s[..., c][m], r_s[..., c][m]
        if np.ptp(a) <= 0 or np.ptp(b) <= 0 or not rank_correlation(a, b) >= TONE_RANK:
            return False
    return True


def apply_tone_curve(ref, knots):
    """μ̂ through the fitted curve f, per channel (held at the end knots beyond them)."""
    out = np.empty_like(ref)
    for c, (ru, xu) in enumerate(knots):
        out[..., c] = np.interp(ref[..., c], ru, xu)
    return out


def undo_tone_curve(x, knots):
    """x through the fitted curve's inverse, per channel (what score_if_fixed grades)."""
    out = np.empty_like(x)
    for c, (ru, xu) in enumerate(knots):
        xs, first = np.unique(xu, return_index=True)
        out[..., c] = np.interp(x[..., c], xs, ru[first])
    return out


def _material_candidates(cur_x, cur_ref, cur_x_s, cur_ref_s, ids, names, fit):
    """For each material covering enough of the image, (x with that material's pixels divided by
    its per-channel ratio Σx/Σμ̂, info) when the other materials match (ratio within MATERIAL_REST
    of 1, or within MATERIAL_BLEED of the material's own error, the indirect light it changes): the
    error is confined to it. Pixels within 1 px of another material are left out of the
    ratios (edges mix materials)."""
    out = []
    inner = fit.mask[..., 0]
    for m in np.unique(ids):
        if m < 0:
            continue
        own = ids == m
        core = ndimage.binary_erosion(own, iterations=1) & inner
        rest = ndimage.binary_erosion(~own & (ids >= 0), iterations=1) & inner
        if core.sum() < MATERIAL_SHARE * ids.size or rest.sum() < MATERIAL_SHARE * ids.size:
            continue
        num, den = cur_x_s[core].sum(axis=0), cur_ref_s[core].sum(axis=0)
        rest_ratio = cur_x_s[rest].sum(axis=0) / np.maximum(cur_ref_s[rest].sum(axis=0), 1e-12)
        if not np.all(den > 0):
            continue
        ratio = num / den
        # The rest matches, but for the light a changed material throws on it (colour bleeding).
        if not np.all(np.abs(rest_ratio - 1) <= np.maximum(MATERIAL_REST, MATERIAL_BLEED * np.abs(ratio - 1))):
            continue
        if not np.all(ratio > 0) or np.all(np.abs(ratio - 1) <= MATERIAL_REST):
            continue
        fixed = np.where(own[..., None], cur_x / ratio, cur_x)
        name = str(names[m]) if names is not None and m < len(names) else f"material {m}"
        out.append((fixed, {"material": name, "index": int(m), "ratio": [float(r) for r in ratio],
                            "rest_ratio": [float(r) for r in rest_ratio]}))
    return out


class PairMemo:
    """What was computed for the pair of images (the submission and the reference, as a step of the
    search has them) looked at last, kept for a second look at the same pair: the grade of the image
    with its defects undone (score_if_fixed) looks first at the pair the first grade's search ended
    on, value for value where the defect was a flip. One pair only: no other can come again, and a
    step's candidates are images."""

    def __init__(self):
        self._pair = None  # (x, ref, {what: value})

    def of(self, x, ref):
        """The values kept for the pair (x, ref), a dict to fill (another pair's are let go)."""
        if self._pair is not None:
            a, b, kept = self._pair
            if a.shape == x.shape and b.shape == ref.shape and (a is x or np.array_equal(a, x)) and \
                    (b is ref or np.array_equal(b, ref)):
                return kept
        self._pair = (x, ref, {})
        return self._pair[2]

    def local_noise(self, x, ref):
        """local_noise_variance(x − ref), computed once for the pair."""
        return _local_noise(self.of(x, ref), x, ref)


def _local_noise(kept, x, ref):
    """local_noise_variance(x − ref), computed once for the pair whose values `kept` holds."""
    if "local_noise" not in kept:
        kept["local_noise"] = local_noise_variance(x - ref)
    return kept["local_noise"]


class Candidate(NamedTuple):
    """A fitted variant of the comparison: the submission x and the reference ref as a hypothesis
    changes them, both after the blur E is measured on (x_s, ref_s), their error E, and what was
    fitted (`info`: a factor, a shift, a curve ...)."""

    diagnosis: str
    error: float
    x: np.ndarray
    ref: np.ndarray
    x_s: np.ndarray
    ref_s: np.ndarray
    info: dict | None = None


@dataclasses.dataclass
class Step:
    """One step of the greedy search: the submission and reference with the defects accepted so far
    undone (blurred: x_s, ref_s), their error e0 and noise floor, and the candidates proposed so far.
    `variant(name)`: the oracle's render without a feature, or None (clipped as the file is;
    `raw_variant(name)`: as rendered, or what is no image, such as `light_names`); `ids`: the oracle's material
    index per pixel (−1: background), or None, and `names` the materials' names."""

    x: np.ndarray
    ref: np.ndarray
    x_s: np.ndarray
    ref_s: np.ndarray
    e0: float
    floor: float
    display: str | bool
    opts: object
    fit: Fit
    variant: Callable
    raw_variant: Callable
    ids: np.ndarray | None
    names: object
    kept: dict = dataclasses.field(default_factory=dict)  # what was computed for (x, ref): PairMemo.of
    candidates: list = dataclasses.field(default_factory=list)

    def candidate(self, x=None, ref=None, info=None):
        """The candidate of replacing x and/or ref (None: kept as they are), named by `_proposals`."""
        nx = self.x if x is None else x
        nr = self.ref if ref is None else ref
        nx_s = self.x_s if x is None else _smooth(nx)
        nr_s = self.ref_s if ref is None else _smooth(nr)
        return Candidate("", self.fit.error(nx_s, nr_s), nx, nr, nx_s, nr_s, info)


# When a hypothesis is tried in a step: "cheap" ones always; "render" ones (the oracle's variants,
# a render each) only when no cheap one explains nearly all of the error; "curve" last, against all.
STAGES = ("cheap", "render", "curve")
RENDER_UNLESS_EXPLAINED = 0.9  # share of the excess error a cheap hypothesis explains to spare the renders


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """A defect of the vocabulary as data. `propose(step)` yields its fitted candidates; it is not
    tried again once accepted, nor once one of `excludes` was. `stage`: when it is tried (STAGES).
    `accept(step, candidate)`, where given, judges its best candidate instead of the global rule;
    `words(info)`, where given, says what was found (else the vocabulary's sentence). `undo(x, info)`,
    for a defect of the submission's own values, fixes the image score_if_fixed grades; None for
    what the renderer failed to compute."""

    diagnosis: str
    propose: Callable
    excludes: tuple = ()
    stage: str = "cheap"
    accept: Callable | None = None
    words: Callable | None = None
    undo: Callable | None = None
    ends_search: bool = False  # a fitted operator: what it leaves is its own misfit, not another defect


def _undone_by_the_search(x, info):
    """The fitted candidate changed the image itself: the search's final image is fixed."""
    return x


def _reversed(axis):
    """x reversed along an axis: rows (upside down), columns (mirrored) or channels (B, G, R)."""
    index = (slice(None),) * axis + (slice(None, None, -1),)
    return lambda step: [step.candidate(step.x[index])]


GAMMA_TABLE_STEP = 1.0 / 1024  # the largest half step of a gamma lookup table undone (1024 entries or more)


def _table_offset(dec_s, ref_s, fit):
    """The constant per channel, at most GAMMA_TABLE_STEP, that E's least squares adds to a decoded
    image (dec_s, ref_s: blurred as E has them): an encoder's lookup table that rounds its input down
    to its steps (LuxCore's GAMMA_CORRECTION: 4096 entries) leaves the decoded values half a step
    low, which weighs on the darkest materials alone."""
    w = fit.weights(ref_s)
    c = np.sum(w * (ref_s - dec_s), axis=(0, 1)) / np.maximum(np.sum(w, axis=(0, 1)), 1e-30)
    return np.clip(c, -GAMMA_TABLE_STEP, GAMMA_TABLE_STEP)


def _propose_gamma(step):
    # Encoded values in [0, 1] were clipped for display: compare with the clipped reference.
    clipped = step.display or float(step.x.max()) <= 1.0 + 1e-4
    ref_for = np.clip(step.ref, 0.0, 1.0) if clipped and not step.display else None
    dec = srgb_decode(step.x) if clipped else _srgb_decode_extended(step.x)
    decoded = [step.candidate(dec, ref_for, info={"curve": "sRGB"}),
               step.candidate(np.maximum(step.x, 0) ** 2.2, ref_for, info={"curve": "gamma 2.2"})]
    yield from decoded
    if not step.display:  # (a float file: an encoder's table, not the file's own code values)
        for c in decoded:
            offset = _table_offset(c.x_s, c.ref_s, step.fit)
            if np.any(offset != 0):
                yield step.candidate(c.x + offset, ref_for, info={"curve": c.info["curve"],
                                                                  "table_offset": offset.tolist()})
    if step.display == "srgb":  # a file encoded by a pure power 2.2 where the sRGB curve was due
        yield step.candidate(srgb_encode(np.clip(step.x, 0, 1)) ** 2.2,
                             info={"curve": "gamma 2.2", "instead_of": "the sRGB curve"})


def _propose_not_gamma(step):
    if step.display == "srgb":  # (a PNG marked linear, gAMA 1.0, holds linear values by right)
        yield step.candidate(srgb_encode(step.x))


def _propose_exposure(step):
    k = _exposure_factor(step.x_s, step.ref_s, step.fit.mask, step.display)
    if k > 0 and abs(np.log(k)) > np.log1p(step.opts.min_scale):
        scaled = step.x / k
        yield step.candidate(np.clip(scaled, 0, 1) if step.display else scaled, info={"factor": k})


def _rolled_errors(fit, x_s, ref_s):
    """E(roll(x_s, (dy, dx)), ref_s) for every whole-pixel shift at once, indexed [dy, dx] (negative
    shifts from the end): E's sum Σ m·w·(x[p − d] − r[p])², w = 1/(r² + ε), is
    Σ m·w·x²[p − d] − 2 Σ m·w·r·x[p − d] + Σ m·w·r², two circular cross-correlations (by FFT)."""
    w = fit.weights(ref_s)
    shape = ref_s.shape[:2]

    def correlation(f, g):  # Σ_p f[p] g[p − d], summed over the channels
        spectrum = np.fft.rfft2(f, axes=(0, 1)) * np.conj(np.fft.rfft2(g, axes=(0, 1)))
        return np.fft.irfft2(spectrum, s=shape, axes=(0, 1)).sum(axis=-1)

    total = correlation(w, x_s ** 2) - 2 * correlation(w * ref_s, x_s) + float(np.sum(w * ref_s ** 2))
    return total / (ref_s.shape[2] * int(fit.mask.sum()))


def _propose_shift(step):
    """The best integer shift within opts.max_shift, refined by half pixels around it and around
    no shift; E is that of the blurred image shifted (the blur commutes with the shift)."""
    fit, x_s, ref_s, reach = step.fit, step.x_s, step.ref_s, step.opts.max_shift
    rolled = _rolled_errors(fit, x_s, ref_s)
    _, by, bx = min((rolled[dy, dx], dy, dx) for dy in range(-reach, reach + 1) for dx in range(-reach, reach + 1)
                    if dy or dx)
    error = fit.error_to(ref_s)
    best = (error(_shifted(x_s, by, bx)), by, bx)
    spectrum = _spectrum(x_s)  # once for the half-pixel shifts below
    for cy, cx in {(by, bx), (0, 0)}:
        for hy in (-0.5, 0.0, 0.5):
            for hx in (-0.5, 0.0, 0.5):
                dy, dx = cy + hy, cx + hx
                if (hy or hx) and (dy or dx):
                    e = error(_shifted(x_s, dy, dx, spectrum))
                    best = min(best, (e, dy, dx))
    e, dy, dx = best
    yield Candidate("", e, _shifted(step.x, dy, dx), step.ref, _shifted(x_s, dy, dx, spectrum), ref_s,
                    {"shift_pixels": [-float(dx), -float(dy)]})


LIGHT_OFF = 0.1  # a light's fitted factor off 1 by more than this is named ...
LIGHT_REST = 0.05  # ... when every other light's is within this of 1


def _propose_light(step):
    """One light's intensity off by a factor: the submission fitted, by weighted least squares on
    the blurred images, as the oracle's image with no light (ambient, background) plus each light's
    own contribution times a factor c_k (the image is linear in each light's intensity)."""
    names = step.raw_variant("light_names")
    if names is None or len(names) < 2:
        return
    # (as rendered, not clipped: the sum is linear; a file's clipped pixels are left out of the fit)
    none = step.raw_variant("no_lights")
    alone = [step.raw_variant(f"only_light_{k}") for k in range(len(names))]
    if none is None or any(a is None or a.shape != step.ref.shape for a in alone) or none.shape != step.ref.shape:
        return
    none, alone = np.asarray(none, np.float64), [np.asarray(a, np.float64) for a in alone]
    parts = [_smooth(a - none) for a in alone]
    base = _smooth(none)
    m = np.broadcast_to(step.fit.mask, step.x_s.shape)
    if step.display:
        m = m & (step.x_s < 0.98)
    w = np.sqrt(step.fit.weights(step.ref_s))[m]
    design = np.stack([p[m] * w for p in parts], axis=1)
    c, *_ = np.linalg.lstsq(design, (step.x_s - base)[m] * w, rcond=None)
    off = np.abs(c - 1)
    k = int(np.argmax(off))
    if not off[k] > LIGHT_OFF or np.any(np.delete(off, k) > LIGHT_REST) or not c[k] >= 0:
        return
    lit = none + sum((c[k] if j == k else 1.0) * (a - none) for j, a in enumerate(alone))
    if step.display:
        lit = np.clip(lit, 0.0, 1.0)
    yield step.candidate(ref=lit, info={"light": str(names[k]), "index": k, "factor": float(c[k]),
                                        "factors": [float(v) for v in c]})


def _light_words(info):
    f = info["factor"]
    hint = " (1/(4π) = 0.080: a point light's power taken for its intensity)" if abs(f - 1 / (4 * np.pi)) < 0.01 else \
        (" (4π = 12.6: an intensity taken for a power)" if abs(f - 4 * np.pi) < 0.5 else "")
    return (f"{info['light']} is {f:.3g} times its intensity{hint} while the other lights match: check how that "
            "light's intensity is read and its units (wrong_light)")


CAMERA_ZOOM = (0.75, 1.35)  # the range of tan(fov/2) ratios wrong_camera searches
CAMERA_STEPS = 25


def _zoomed(a, zoom):
    """a as a camera of `zoom` times its tan(fov/2) would have seen the reference's view: the pixel
    at p (centre c) is a's pixel at c + (p − c)/zoom, bilinear; (the image, the pixels it covers).
    The zoom moves rows and columns apart, so the bilinear weights are two linear interpolations,
    along the rows and then along the columns."""
    (r0, r1, tr, rows_in), (c0, c1, tc, cols_in) = _zoomed_axis(a.shape[0], zoom), _zoomed_axis(a.shape[1], zoom)
    rows = a[r0] * (1 - tr)[:, None, None] + a[r1] * tr[:, None, None]
    out = rows[:, c0] * (1 - tc)[None, :, None] + rows[:, c1] * tc[None, :, None]
    return out, rows_in[:, None] & cols_in[None, :]


def _zoomed_axis(n, zoom):
    """Along an axis of n pixels, where each pixel of the zoomed view falls: (the indices of its lower
    and upper neighbours, the weight of the upper one, whether it falls inside the image)."""
    c = (n - 1) / 2
    p = c + (np.arange(n, dtype=np.float64) - c) / zoom
    inside = (p >= 0) & (p <= n - 1)
    p = np.clip(p, 0.0, n - 1)  # (outside: the edge pixel, as not compared)
    lower = np.minimum(np.floor(p).astype(np.int64), max(n - 2, 0))
    return lower, np.minimum(lower + 1, n - 1), p - lower, inside


def _propose_camera(step):
    """The field of view: the submission seen through a zoom about the image centre (a pinhole
    camera of another field of view sees the same rays, spread otherwise over the film); E over the
    pixels both images cover. The zoom is searched on a log grid over images halved in size, then
    refined at full size by a bounded scalar search around the best."""
    from scipy import optimize

    lo, hi = CAMERA_ZOOM

    def error(x_s, ref_s, mask):  # E of the zoomed x_s, a function of the zoom
        against = step.fit.error_to(ref_s)

        def at(zoom):
            moved, inside = _zoomed(x_s, zoom)
            return against(moved, mask & inside[..., None])
        return at

    def halved(a):
        h, w = (a.shape[0] // 2) * 2, (a.shape[1] // 2) * 2
        return a[:h:2, :w:2]

    small = error(halved(step.x_s), halved(step.ref_s), halved(step.fit.mask))
    grid = np.geomspace(lo, hi, CAMERA_STEPS)
    grid = grid[np.abs(np.log(grid)) > np.log1p(step.opts.min_scale)]
    k = int(np.argmin([small(z) for z in grid]))
    near = (grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)])
    best = optimize.minimize_scalar(error(step.x_s, step.ref_s, step.fit.mask), bounds=near,
                                    method="bounded", options={"xatol": 1e-3})
    zoom = float(best.x)
    x, inside = _zoomed(step.x, zoom)
    x = np.where(inside[..., None], x, step.ref)  # (outside the view they share: not compared)
    fov = step.raw_variant("camera_fov_y_deg")  # (the scene's, for the words)
    yield Candidate("", float(best.fun), x, step.ref, _smooth(x), step.ref_s,
                    {"zoom": zoom, "fov_y_deg": float(fov) if fov is not None and np.size(fov) == 1 else None})


def _explains_most(step, error, e_other):
    """The rule for a fitted explanation, which would explain a little of anything: it leaves at most
    TONE_LEAVES of the excess error and less than half (1/TONE_PREFERENCE) of what the best other
    hypothesis leaves."""
    floor = step.floor
    return error - floor < TONE_LEAVES * (step.e0 - floor) and TONE_PREFERENCE * (error - floor) < e_other - floor


def _accept_camera(step, c):
    """A zoom resamples, and resampling smooths noise: named only where it moves the picture's edges
    by a pixel and more and explains most of the error (`_explains_most`)."""
    h, w = step.ref.shape[:2]
    others = [o.error for o in step.candidates if o.diagnosis != "wrong_camera"]
    return abs(c.info["zoom"] - 1) * min(h, w) / 2 >= 1.0 and \
        _explains_most(step, c.error, min(others) if others else step.e0)


def _camera_words(info):
    zoom = info["zoom"]
    wider = "wider" if zoom > 1 else "narrower"
    fov = info.get("fov_y_deg")
    if fov:
        theirs = np.degrees(2 * np.arctan(zoom * np.tan(np.radians(fov) / 2)))
        which = f"about {theirs:.1f}° where the scene's camera has {fov:.1f}° (vertical)"
    else:
        which = f"tan(fov/2) {zoom:.3g} times the scene's"
    return (f"the image is the scene seen with a {wider} field of view, {which}: check how your camera reads the "
            f"field of view (vertical or horizontal, degrees or radians, focal length and film size) (wrong_camera)")


def _reference_without(*variants, info=None):
    """The oracle's render without a feature (each of `variants`) as the reference."""
    def propose(step):
        for v in variants:
            img = step.variant(v)
            if img is not None:
                yield step.candidate(ref=img, info=info(v) if info else None)
    return propose


def _propose_material(step):
    if step.ids is not None:
        for fixed, info in _material_candidates(step.x, step.ref, step.x_s, step.ref_s, step.ids, step.names,
                                                step.fit):
            yield step.candidate(fixed, info=info)


def _accept_material(step, c):
    """Judged where it is, on the material's own pixels (the image's error elsewhere, noise the
    floor underrates included, is not its to explain)."""
    local = Fit(step.ref.shape, margin=0)
    local.mask = (step.ids == c.info["index"])[..., None] & step.fit.mask
    e_own, e_fixed = local.error(step.x_s, step.ref_s), local.error(c.x_s, c.ref_s)
    floor_own = local.noise_floor(step.x, step.ref, step.ref_s, var=_local_noise(step.kept, step.x, step.ref))
    return c.error < step.e0 and e_own > step.opts.excess * floor_own and \
        e_own - e_fixed > step.opts.explained * (e_own - floor_own)


def _propose_tone_curve(step):
    """A tone operator fits what a gamma curve, a factor or a variant fits, and explains anything a
    little: proposed only for an error above the tolerance, (rel_tolerance)² in E, in an image that
    keeps the reference's order of pixels, when it explains most of the excess error and leaves at
    most half of what the best other hypothesis leaves. Of the fitted operators (benchmarks/tone.py)
    and the free monotone curve per channel, the one of least error; the free curve, which fits
    anything, only where the others leave a share of the excess error unexplained."""
    if not step.e0 > step.opts.rel_tolerance ** 2 or not _same_order(step.x_s, step.ref_s, step.fit.mask):
        return
    e0, floor = step.e0, step.floor
    e_other = min(c.error for c in step.candidates)
    if not (e_other - floor > TONE_LEFT * (e0 - floor) or e_other > step.opts.excess * floor):
        return  # (the others explain all but noise)
    options = []  # the fitted operators, from the simplest; of those that fit about as well, the simplest
    for family, params in tone.fit_operators(step.x_s, step.ref_s, step.fit.mask, step.display).items():
        if family == "exposure" and abs(params[0]) <= np.log1p(step.opts.min_scale):
            continue  # a gamma curve alone, which gamma_encoded names
        toned = tone.apply_operator(step.ref, family, params, step.display)
        options.append(step.candidate(ref=toned, info={"family": family, "params": params, "display": step.display,
                                                       "operator": tone.operator_words(family, params)}))
    if options:
        least = min(c.error for c in options) - floor
        options = [next(c for c in options if c.error - floor <= TONE_SIMPLER * max(least, 0.0) + 1e-12)]
    knots = tone_curve(step.x_s, step.ref_s, step.fit.mask) if e_other - floor > TONE_LEFT * (e0 - floor) else None
    if knots is not None:  # (named where it leaves less than half of what the operators leave)
        free = step.candidate(ref=apply_tone_curve(step.ref, knots), info={"knots": knots})
        if not options or TONE_PREFERENCE * (free.error - floor) < options[0].error - floor:
            options = [free]
    if not options:
        return
    best = min(options, key=lambda c: c.error)
    if _explains_most(step, best.error, e_other):
        yield best


def _undo_tone(x, info):
    """x through the fitted operator's inverse (what score_if_fixed grades)."""
    if "knots" in info:
        return undo_tone_curve(x, info["knots"])
    return tone.undo_operator(x, info["family"], info["params"], info["display"])


def _tone_words(info):
    what = info.get("operator", "a monotone non-linear curve of the reference's radiance per channel, neither a "
                               "gamma curve nor a global factor")
    return f"the image is {what}: write linear radiance, not a display-referred picture (tone_mapped)"


def _indirect_words(info):
    k = info["bounces"]
    s = "" if k == 1 else "s"
    return (f"the image matches the oracle's render with paths stopped after {k} bounce{s}"
            f"{' (direct light only)' if k == 0 else ''}: your paths stop after {k} bounce{s} (missing_indirect)")


def _material_words(info):
    worst = int(np.argmax(np.abs(np.log(info["ratio"]))))
    return (f"{info['material']} is {info['ratio'][worst]:.2f} of the reference in {'RGB'[worst]} "
            f"(R, G, B: {', '.join(f'{r:.2f}' for r in info['ratio'])}) while the rest matches"
            f"{_bleed_words(info)} (wrong_material)")


def _bleed_words(info):
    rest = np.asarray(info.get("rest_ratio", [1.0, 1.0, 1.0]))
    if np.all(np.abs(rest - 1) <= MATERIAL_REST):
        return ""
    return (f", but for the light it reflects onto the rest (R, G, B: {', '.join(f'{r:.2f}' for r in rest)} of the "
            "reference there)")


def _shift_words(info):
    """Which way and how far the image lies from the reference's pixels, and the likely cause."""
    sx, sy = (float(v) + 0.0 for v in info["shift_pixels"])  # + 0.0: no "-0"
    moves = [f"{abs(v):g} px {way}" for v, way in ((sx, "right" if sx > 0 else "left"), (sy, "down" if sy > 0 else "up"))
             if v]
    if all(v.is_integer() for v in (sx, sy)):
        why = "whole pixels: its rows or columns start elsewhere than the reference's; check where the film's first pixel is"
        if max(abs(sx), abs(sy)) == 1:
            why += (" (an index off by one, a film counted from 1 or from the other edge: LuxCore's film, for one, "
                    "lies a row lower than the contract's camera, docs/other_renderers.md)")
    else:
        why = "a fraction of a pixel: pixel centres are at (i + 0.5, j + 0.5), not at whole coordinates"
    return f"the image is shifted {' and '.join(moves)} against the reference's pixels ({why}) (misaligned)"


_MISSING = ("missing_shadows", "missing_reflection", "missing_refraction", "missing_indirect")

# The vocabulary's hypotheses, in the order they are tried: of equal errors, the first wins.
HYPOTHESES = (
    Hypothesis("vertical_flip", _reversed(0), undo=_undone_by_the_search),
    Hypothesis("horizontal_flip", _reversed(1), undo=_undone_by_the_search),
    Hypothesis("channel_order_bgr", _reversed(2), undo=_undone_by_the_search),
    Hypothesis("gamma_encoded", _propose_gamma, excludes=("not_gamma_encoded",), undo=_undone_by_the_search,
               words=lambda info: f"the values are {info.get('curve', 'sRGB')}-encoded instead of "
                                  f"{info.get('instead_of', 'linear')} (gamma_encoded)"),
    Hypothesis("not_gamma_encoded", _propose_not_gamma, excludes=("gamma_encoded",), undo=_undone_by_the_search),
    Hypothesis("exposure_scale", _propose_exposure, undo=_undone_by_the_search,
               words=lambda info: f"the image is {info['factor']:.3g} times the reference's brightness "
                                  "(exposure_scale)"),
    Hypothesis("misaligned", _propose_shift, undo=_undone_by_the_search, words=_shift_words),
    Hypothesis("missing_shadows", _reference_without("no_shadows"), excludes=_MISSING, stage="render"),
    Hypothesis("missing_reflection", _reference_without("no_reflection"), excludes=_MISSING, stage="render"),
    Hypothesis("missing_refraction", _reference_without("no_refraction"), excludes=_MISSING, stage="render"),
    Hypothesis("missing_indirect", _reference_without(*(f"bounces_{k}" for k in BOUNCE_CUTS),
                                                      info=lambda v: {"bounces": int(v.split("_")[1])}),
               excludes=_MISSING, stage="render", words=_indirect_words),
    Hypothesis("wrong_camera", _propose_camera, accept=_accept_camera, words=_camera_words,
               ends_search=True),  # (what differs after the zoom is its resampling)
    Hypothesis("wrong_light", _propose_light, excludes=("exposure_scale",), stage="render", words=_light_words),
    Hypothesis("wrong_material", _propose_material, stage="render", accept=_accept_material, words=_material_words,
               ends_search=True),  # (what differs elsewhere is the light the material reflects)
    Hypothesis("tone_mapped", _propose_tone_curve, excludes=("gamma_encoded", "not_gamma_encoded", "exposure_scale"),
               stage="curve", undo=_undo_tone, words=_tone_words, ends_search=True),
)


def _hypothesis(name):
    """The entry of HYPOTHESES named `name`, or None."""
    return next((h for h in HYPOTHESES if h.diagnosis == name), None)


def _proposals(h, step):
    """h's candidates, named for it; kept for the step's pair, but for the tone curve's, which
    read the candidates before them."""
    if h.stage == "curve":
        return [c._replace(diagnosis=h.diagnosis) for c in h.propose(step)]
    if h.diagnosis not in step.kept:
        step.kept[h.diagnosis] = [c._replace(diagnosis=h.diagnosis) for c in h.propose(step)]
    return step.kept[h.diagnosis]


def search_defects(x, ref, variants, display, opts, fit, biased=False, memo=None):
    """Greedy search over the vocabulary's hypotheses. Returns (accepted diagnoses, final image,
    final reference, details). `biased`: the block test found a bias, so a cause is looked for
    even when E(x) is below twice the noise floor (a small defect under much noise). `memo`: a
    PairMemo of a grade that looked at the same images before, under the same options and variants."""
    accepted, details = [], {}
    memo = PairMemo() if memo is None else memo
    variant_cache = {}

    def raw_variant(name):
        try:
            v = variants(name) if callable(variants) else (variants or {}).get(name)
        except Exception:  # a variant that cannot be had only costs its diagnosis
            return None
        return None if v is None else np.asarray(v)

    ids = raw_variant("material_ids")
    ids = ids[..., 0].astype(np.int64) if ids is not None and ids.shape == ref.shape else None
    names = raw_variant("material_names") if ids is not None else None

    def variant_image(name):
        if name not in variant_cache:
            img = variants(name) if callable(variants) else (variants or {}).get(name)
            if img is not None:
                img = np.asarray(img, np.float64)
                if img.shape != ref.shape:
                    img = None
                elif display:
                    img = np.clip(img, 0.0, 1.0)
            variant_cache[name] = img
        return variant_cache[name]

    cur_x, cur_ref, cur_x_s, cur_ref_s = x, ref, _smooth(x), _smooth(ref)
    for _ in range(3):
        e0 = fit.error(cur_x_s, cur_ref_s)
        kept = memo.of(cur_x, cur_ref)
        floor = fit.noise_floor(cur_x, cur_ref, cur_ref_s, var=_local_noise(kept, cur_x, cur_ref))
        details.setdefault("fit_error", e0)
        details.setdefault("noise_floor", floor)
        if e0 <= (1.0 if biased else opts.excess) * floor or e0 < 1e-10:
            break
        step = Step(cur_x, cur_ref, cur_x_s, cur_ref_s, e0, floor, display, opts, fit, variant_image, raw_variant, ids,
                    names, kept)
        for stage in STAGES:
            if stage == "render" and \
                    e0 - min(c.error for c in step.candidates) > RENDER_UNLESS_EXPLAINED * (e0 - floor):
                continue
            for h in HYPOTHESES:
                if h.stage == stage and h.diagnosis not in accepted and not set(h.excludes) & set(accepted):
                    step.candidates += _proposals(h, step)  # (the tone curve reads those before it)
        best = _first_accepted(step)
        if best is None:
            least = min(step.candidates, key=lambda c: c.error)
            details["best_rejected"] = {"diagnosis": least.diagnosis, "fit_error": least.error}
            break
        accepted.append(best.diagnosis)
        details[best.diagnosis] = dict(best.info or {}, fit_error_before=e0, fit_error_after=best.error)
        cur_x, cur_ref, cur_x_s, cur_ref_s = best.x, best.ref, best.x_s, best.ref_s
        if _hypothesis(best.diagnosis).ends_search:
            break
    return accepted, cur_x, cur_ref, details


def _first_accepted(step):
    """The candidate of least error, judged by the global rule (E(x) − E(T x) > explained·(E(x) −
    E_noise)); one whose hypothesis has a judge of its own is judged by it, and where refused, the
    next is looked at."""
    e0, floor, share = step.e0, step.floor, step.opts.explained
    for c in sorted(step.candidates, key=lambda c: c.error):
        judge = _hypothesis(c.diagnosis).accept
        if judge is None:
            return c if e0 - c.error > share * (e0 - floor) else None
        if judge(step, c):
            return c
    return None


def ends_with_a_fit(found):
    """The search ended on a fitted operator: what differs after it is the operator's misfit (a real
    renderer's view transform is no member of a family of few parameters), not a defect of its own."""
    return bool(found) and _hypothesis(found[-1]) is not None and _hypothesis(found[-1]).ends_search


def undoable_defects(found):
    """The defects among `found` of the submission's own values, in their order."""
    return tuple(d for d in found if getattr(_hypothesis(d), "undo", None) is not None)


def undo_defects(found, x, details):
    """x, the search's final image, with the undoable defects of `found` undone (`details`: what
    search_defects fitted for each)."""
    for d in undoable_defects(found):
        x = _hypothesis(d).undo(x, details[d])
    return x


def found_words(name, info):
    """What was found, in a sentence ending with the diagnosis's name."""
    h = _hypothesis(name)
    if h is not None and h.words is not None:
        return h.words(info)
    return f"{VOCABULARY[name][0].lower()}{VOCABULARY[name][1:].split(':')[0].rstrip('.')} ({name})"
