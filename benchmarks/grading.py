"""Grading a student's rendered image against the oracle's reference (contract §5 `grade`, §7):
the comparison and its diagnosis.

`compare(submission, reference, variants=...)` is the whole judgement; `grade(...)` adds reading
the file and finding the reference (`references`: rendered by the oracle and cached, or read from
an EXR). The metrics it reports are in `metrics`.

The judgement, in the order a teacher would look:
1. resolution: the submission has the reference's width and height (a file of another size is
   refused before it is decoded: `read_image(..., expected_size=)`).
2. finite: no NaN or infinite pixel. One such pixel fails the image: every check then earns 0
   points (they are filled from their neighbours only to say what else is wrong).
3. unbiased: the noise-aware test of `validators.image_tests.block_bias_test`. The residual
   x − μ̂ is averaged over blocks and each block's mean must be within a tolerance
   δ = rel·|μ̂_b| + abs·mean(μ̂) + quantisation, judged by a t-test against the residual's own
   spread (Šidák-corrected over the blocks). Zero-mean Monte Carlo noise, any sampler's, passes;
   bias does not. An 8-bit image is compared with the clipped reference, with half a code value
   of rounding allowed and the pixels near the clipping point left out. An image with no block
   left to test (all clipped or missing) is not testable, and earns nothing.
4. no_systematic_defect: each hypothesis of the diagnosis vocabulary is tried against the
   reference: does flipping, swapping R and B, decoding sRGB, rescaling or shifting the
   submission, or rendering the oracle without shadows / reflection / refraction, explain most
   of its error? Errors are measured after a Gaussian blur of σ = 1 px (so noise weighs little):
   E(a, b) = mean((a − b)² / (b² + ε)). A hypothesis T is accepted when it removes more than half
   of the error above the noise floor E_noise: E(x) − E(T x) > ½ (E(x) − E_noise), with
   E(x) > 2 E_noise. Accepted hypotheses are applied one after the other (greedy, at most three).
5. noise: the submission's noise in units of the oracle's per-sample variance (its
   "equivalent spp", `validators.image_tests.noise_ratio`) must reach `min_spp`.

Score: the checks carry 10 + 10 + 50 + 15 + 15 points (`POINTS`); a failed check earns partial
points (the unbiased check 40 × the share of good blocks), a failed grade at most 95. Points mean
work: an image with a non-finite pixel, or a blank one (nearly all one value, `blank_image`),
earns 0 in every check; when the unbiased check fails, the no_systematic_defect and noise checks
earn their points times the share of good blocks (a wrong picture has no noise to speak of).
The vocabulary adds `not_gamma_encoded` (linear values in a PNG/PPM) and `blank_image` to
contract §7's list.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Mapping

import numpy as np
from scipy import ndimage

from gi_oracle.images import Image, ImageError, read_image, srgb_decode, srgb_encode
from gi_oracle.validators.image_tests import (block_bias_test, block_sums, high_pass, noise_ratio,
                                              pixel_z_test)

from .metrics import flip, mean_delta_e2000, one_value_share, relmse, rmse, ssim
from .references import (BLANK_SHARE, DEFAULT_SPP, VARIANT_SPP_SHARE, VARIANTS, GradingError, Reference,
                         cache_dir, expected_size, reference_from_file, reference_provider, require_information,
                         scene_features, scene_hash, scene_lights, scene_variants)

__all__ = ["compare", "grade", "GradeOptions", "GradeResult", "Check", "VOCABULARY", "POINTS",
           # re-exported for the callers that know grading as one module
           "Reference", "GradingError", "ImageError", "VARIANTS", "DEFAULT_SPP", "VARIANT_SPP_SHARE",
           "read_image", "reference_provider", "reference_from_file", "scene_variants", "scene_features",
           "scene_hash", "scene_lights", "cache_dir", "expected_size", "require_information",
           "relmse", "rmse", "ssim", "flip", "mean_delta_e2000"]

VOCABULARY = {
    "wrong_resolution": "The image does not have the scene's width and height.",
    "nan_or_inf": "Some pixels are NaN or infinite: look for a division by zero, sqrt of a negative "
                  "number or an uninitialised value.",
    "vertical_flip": "The image is upside down: row 0 is the top of the picture (y = 1 − 2(j+0.5)/H).",
    "horizontal_flip": "The image is mirrored left-right: check the camera's right vector, f × up.",
    "channel_order_bgr": "Red and blue are swapped: the file wants R, G, B in that order.",
    "gamma_encoded": "The values are sRGB (gamma) encoded where linear radiance was due (or encoded twice).",
    "not_gamma_encoded": "Linear values were written to a PNG/PPM, which should hold sRGB-encoded values.",
    "exposure_scale": "The picture is right but uniformly too bright or too dark (a global factor).",
    "misaligned": "The image is shifted: pixel centres are at (i + 0.5, j + 0.5).",
    "missing_shadows": "Shadows are missing: cast a shadow ray to each light before adding its term.",
    "missing_reflection": "Mirror reflections are missing (kr · reflected ray).",
    "missing_refraction": "Refraction is missing (kt · transmitted ray by Snell's law).",
    "too_noisy": "The image is too noisy: use more samples per pixel.",
    "blank_image": "The image is (nearly) all one value: nothing of the scene was rendered.",
    "biased": "The image differs from the reference by more than noise, in a way none of the other "
              "diagnoses explains.",
}
_VARIANT_DIAGNOSIS = {"no_shadows": "missing_shadows", "no_reflection": "missing_reflection",
                      "no_refraction": "missing_refraction"}
POINTS = {"resolution": 10, "finite": 10, "unbiased": 50, "no_systematic_defect": 15, "noise": 15}


@dataclasses.dataclass(frozen=True)
class GradeOptions:
    alpha: float = 0.01  # family-wise significance of the statistical tests
    rel_tolerance: float = 0.03  # a block's mean may differ from the reference's by this share
    abs_tolerance: float = 2e-3  # ... plus this share of the image's mean radiance
    required_share: float = 0.99  # share of blocks that must pass
    block: int | None = None  # block side; None: min(16, max(4, min(H, W) // 8))
    min_spp: float = 2.0  # least equivalent samples per pixel (of the oracle's estimator); 2, not more: another renderer's correct 16 spp may be several times noisier than ours
    explained: float = 0.5  # share of the excess error a hypothesis must explain
    excess: float = 2.0  # E(x) must exceed this multiple of the noise floor to look for causes
    min_scale: float = 0.03  # smallest exposure error reported
    max_shift: int = 3  # pixels searched for `misaligned`
    metrics: bool = True  # compute SSIM, FLIP, ΔE (slower)


@dataclasses.dataclass
class Check:
    name: str
    passed: bool
    score: float
    max_score: float
    output: str

    def to_json(self):
        return {"name": self.name, "passed": bool(self.passed), "score": round(float(self.score), 2),
                "max_score": float(self.max_score), "output": self.output}


@dataclasses.dataclass
class GradeResult:
    passed: bool
    score: float
    metrics: dict
    diagnoses: list
    checks: list
    submission: np.ndarray | None = None  # linear images in the comparison domain, for reports
    reference: np.ndarray | None = None
    error_map: np.ndarray | None = None  # (H, W) in [0, 1] (FLIP where computed)
    label: str = ""

    def to_json(self):
        """The contract §7 object."""
        return {"passed": bool(self.passed), "score": round(float(self.score), 2),
                "metrics": {k: _json_number(v) for k, v in self.metrics.items()},
                "diagnoses": list(self.diagnoses), "checks": [c.to_json() for c in self.checks]}

    def explain(self):
        """Diagnoses in words, one per line."""
        return [f"{d}: {VOCABULARY.get(d, d)}" for d in self.diagnoses]


def _json_number(v):
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    v = float(v)
    return v if np.isfinite(v) else None


# ---------------------------------------------------------------------------------------------
# The comparison, in the order a teacher looks
# ---------------------------------------------------------------------------------------------

def compare(submission, reference: Reference, *, variants: Mapping | Callable | None = None,
            options: GradeOptions = GradeOptions(), label="") -> GradeResult:
    """Judge `submission` (an `Image` or an (H, W, 3) linear array) against `reference`.

    variants: {'no_shadows': rgb, ...} or a function variant → rgb (or None), the oracle's image
    rendered without that feature; called only when a diagnosis is looked for. Raises GradingError
    when the reference carries no information (nearly all one value)."""
    opts = options
    submission = _as_image(submission)
    display = submission.encoding == "srgb"
    bits = submission.bits if display else 32
    x_raw = np.asarray(submission.rgb, np.float64)
    ref = np.asarray(reference.rgb, np.float64)
    require_information(reference)
    if x_raw.shape != ref.shape:
        return _wrong_resolution(x_raw.shape, ref.shape, label)
    h, w = ref.shape[:2]
    checks = [Check("resolution", True, POINTS["resolution"], POINTS["resolution"],
                    f"The image is {w}×{h} pixels, as the scene asks.")]
    diagnoses, metrics = [], {}

    # 2. Finite: a NaN or infinity anywhere fails the image; filled only to say what else is wrong.
    x, bad = _fill_non_finite(x_raw)
    n_bad = int(bad.any(axis=-1).sum())
    metrics["nan_or_inf_pixels"] = n_bad
    checks.append(_finite_check(bad, n_bad))
    if n_bad:
        diagnoses.append("nan_or_inf")
    blank = not n_bad and one_value_share(x_raw) >= BLANK_SHARE
    if blank:
        diagnoses.append("blank_image")

    # The comparison domain: what the file can hold. An 8/16-bit sRGB file holds clip(L, 0, 1).
    ref_c = np.clip(ref, 0.0, 1.0) if display else ref
    weight = _bias_weight(x, ref, ref_c, bad, display)

    # 3. Bias: the noise-aware block test.
    unbiased_check, share = _unbiased_check(x, ref_c, weight, display, bits, opts, (h, w))
    metrics["unbiased_block_share"] = share

    # 4. Systematic defects: the vocabulary's hypotheses.
    defect_check, found, final_x, final_ref, details = _defect_check(x, ref_c, variants, display, bits, opts,
                                                                     weight, unbiased_check.passed)
    diagnoses.extend(found)
    metrics.update(_defect_metrics(details))
    checks += [unbiased_check, defect_check]

    # 5. Noise, in the oracle's per-sample variance, measured after undoing any defect found.
    moved = any(d in found for d in ("vertical_flip", "horizontal_flip", "misaligned"))
    nx, nr = (final_x, final_ref) if found else (x, ref_c)
    eq_spp, noise_metrics = _equivalent_spp(x, ref, ref_c, nx, nr, reference, display, bits, opts,
                                            mask=None if moved else ~bad.any(axis=-1), weight=weight)
    metrics.update(noise_metrics)
    metrics["equivalent_spp"] = eq_spp
    checks.append(_noise_check(eq_spp, opts))
    if not checks[-1].passed:
        diagnoses.append("too_noisy")

    # Metrics (not judged).
    more, error_map = _reported_metrics(x, ref_c, display, opts)
    metrics.update(more)

    checks = _points_for_work(checks, failed_image=bool(n_bad) or blank, share=share)
    passed = all(c.passed for c in checks) and not blank
    score = sum(c.score for c in checks)
    if not passed:
        score = min(score, 95.0)
    diagnoses = list(dict.fromkeys(diagnoses))
    return GradeResult(passed, float(score), metrics, diagnoses, checks, submission=x, reference=ref_c,
                       error_map=error_map, label=label)


def _as_image(submission):
    if isinstance(submission, Image):
        return submission
    return Image(rgb=np.asarray(submission, np.float32), variance=None, encoding="linear", bits=32,
                 format="array", has_alpha=False, channels=("R", "G", "B"))


def _wrong_resolution(shape, ref_shape, label):
    (h, w), (rh, rw) = shape[:2], ref_shape[:2]
    words = f"The image is {w}×{h} pixels; the scene asks for {rw}×{rh}."
    if (h, w) == (rw, rh):
        words += " Width and height are swapped."
    checks = [Check("resolution", False, 0, POINTS["resolution"], words)]
    for name in ("finite", "unbiased", "no_systematic_defect", "noise"):
        checks.append(Check(name, False, 0, POINTS[name], "Not run: the resolution is wrong."))
    return GradeResult(False, 0.0, {"width": w, "height": h}, ["wrong_resolution"], checks, label=label)


def _finite_check(bad, n_bad):
    if not n_bad:
        return Check("finite", True, POINTS["finite"], POINTS["finite"], "Every pixel is a finite number.")
    row, col = np.argwhere(bad)[0][:2]
    return Check("finite", False, 0, POINTS["finite"],
                 f"{n_bad} pixels hold NaN or infinity (the first at column {col}, row {row}): the image "
                 f"fails and earns no points; they were filled from their neighbours only to look for other "
                 f"defects.")


def _bias_weight(x, ref, ref_c, bad, display):
    """Which pixels the bias test may use: finite ones, and in a clipped file those whose
    expected value is not near the clipping point (clipping noise there biases the mean)."""
    weight = ~bad.any(axis=-1, keepdims=True)
    if display:
        local_sigma = np.sqrt(ndimage.median_filter(high_pass(x - ref_c) ** 2, size=(5, 5, 1)) / (0.45494 * 8 / 9))
        weight = weight & ~(np.abs(ref - 1.0) < 3.0 * local_sigma + 1e-6).any(axis=-1, keepdims=True)
    return weight[..., 0]


def _unbiased_check(x, ref_c, weight, display, bits, opts, size):
    """(the check, the share of good blocks)."""
    h, w = size
    test, share, unbiased = _bias_test(x, ref_c, weight, display, bits, opts)
    if test is None:
        return Check("unbiased", False, 0, POINTS["unbiased"],
                     "Not testable: every pixel is clipped or missing, so nothing shows the picture is right."), 0.0
    if unbiased:
        return Check("unbiased", True, POINTS["unbiased"], POINTS["unbiased"],
                     f"The image matches the reference up to noise: {100 * share:.1f} % of its "
                     f"{test.block}×{test.block}-pixel blocks have a mean within {100 * opts.rel_tolerance:.0f} % "
                     f"of the reference's (t-test, α = {opts.alpha}, Šidák-corrected over the blocks)."), share
    worst = np.unravel_index(np.argmax(np.where(test.tested, test.t, -np.inf)), test.t.shape)
    by, bx, _ = worst
    rel = test.mean_error[worst] / max(abs(_block_mean(ref_c, test.block)[worst]), 1e-12)
    words = (f"Only {100 * share:.1f} % of its {test.block}×{test.block}-pixel blocks match the reference "
             f"up to noise ({100 * opts.required_share:.0f} % needed). The worst is the block at columns "
             f"{bx * test.block}–{min(w, (bx + 1) * test.block) - 1}, rows {by * test.block}–"
             f"{min(h, (by + 1) * test.block) - 1}, {'RGB'[worst[2]]} channel: "
             f"{100 * rel:+.1f} % from the reference.")
    return Check("unbiased", False, round(0.8 * POINTS["unbiased"] * share, 2), POINTS["unbiased"], words), share


def _defect_check(x, ref_c, variants, display, bits, opts, weight, unbiased):
    """(the check, the diagnoses found, the submission and reference with the defects undone, details)."""
    fit = _Fit(ref_c.shape, margin=2 * opts.max_shift)
    found, final_x, final_ref, details = _search(x, ref_c, variants, display, opts, fit)
    if not found:
        check = Check("no_systematic_defect", True, POINTS["no_systematic_defect"], POINTS["no_systematic_defect"],
                      "No flip, channel swap, gamma encoding, exposure factor, shift or missing "
                      "shadows/reflection/refraction explains the differences.")
        return check, [] if unbiased else ["biased"], final_x, final_ref, details
    moved = any(d in found for d in ("vertical_flip", "horizontal_flip", "misaligned"))
    _, _, final_ok = _bias_test(final_x, final_ref, None if moved else weight, display, bits, opts)
    explained = "; ".join(_found_words(d, details[d]) for d in found)
    check = Check("no_systematic_defect", False, 0, POINTS["no_systematic_defect"],
                  f"A systematic defect explains the error: {explained}.")
    return check, found + ([] if final_ok else ["biased"]), final_x, final_ref, details


def _defect_metrics(details):
    metrics = {"fit_error": details.get("fit_error"), "noise_floor": details.get("noise_floor")}
    if "exposure_scale" in details:
        metrics["exposure_factor"] = details["exposure_scale"]["factor"]
    if "misaligned" in details:
        metrics["shift_pixels_x"], metrics["shift_pixels_y"] = details["misaligned"]["shift_pixels"]
    return metrics


def _equivalent_spp(x, ref, ref_c, nx, nr, reference, display, bits, opts, mask, weight):
    """The submission's noise as the oracle's samples per pixel (None for a deterministic
    reference), and the noise metrics."""
    s2, var_ref = reference.per_sample_variance, reference.variance
    if s2 is None or not reference.spp:
        return None, {}
    metrics, eq_spp = {}, None
    s2c = s2
    if display:  # where rounding to code values is not small against the noise, s² says little
        q = 2 * _half_code_value(ref, bits)
        s2c = np.where((s2 / opts.min_spp > 10 * q * q / 12) & (ref < 1.0), s2, 0.0)
    rho = noise_ratio(nx, nr, s2c, reference_variance=var_ref, mask=mask)
    if np.isfinite(rho):
        rho_sub = rho - 1.0 / reference.spp
        eq_spp = float(1.0 / rho_sub) if rho_sub > 1e-9 else float("inf")
        metrics["noise_ratio"] = rho
    if var_ref is not None and eq_spp and np.isfinite(eq_spp) and weight.any():
        # Mitsuba's per-pixel z-test, the submission's variance estimated as s²/spp_equivalent.
        z = pixel_z_test(x, ref_c, s2 / eq_spp, var_ref, alpha=opts.alpha, mask=weight[..., None])
        metrics["pixel_z_share"] = z.share
    return eq_spp, metrics


def _noise_check(eq_spp, opts):
    if eq_spp is None:
        return Check("noise", True, POINTS["noise"], POINTS["noise"],
                     "Not judged: the reference is deterministic or has no variance image.")
    if eq_spp >= opts.min_spp:
        return Check("noise", True, POINTS["noise"], POINTS["noise"],
                     f"The noise is that of the oracle at {_spp_words(eq_spp)} samples per pixel "
                     f"(at least {opts.min_spp:g} needed).")
    return Check("noise", False, round(0.9 * POINTS["noise"] * max(eq_spp, 0) / opts.min_spp, 2), POINTS["noise"],
                 f"The image is as noisy as the oracle's at {_spp_words(eq_spp)} samples per pixel; "
                 f"at least {opts.min_spp:g} are needed.")


def _reported_metrics(x, ref_c, display, opts):
    """RMSE, relMSE and (with opts.metrics) SSIM, FLIP, ΔE2000; the error map for reports."""
    metrics = {"rmse": rmse(x, ref_c), "relmse": relmse(x, ref_c)}
    error_map = None
    if opts.metrics:
        metrics["ssim"] = ssim(x, ref_c)
        try:
            metrics["flip"], error_map = flip(x, ref_c, hdr=not display)
        except Exception:  # FLIP refuses tiny images; the metric is then absent
            metrics["flip"] = None
        metrics["mean_delta_e2000"] = mean_delta_e2000(x, ref_c)
    if error_map is None:
        err = np.abs(x - ref_c).mean(axis=-1) / (np.abs(ref_c).mean(axis=-1) + 0.05 * max(float(ref_c.mean()), 1e-6))
        error_map = np.clip(err, 0, 1)
    return metrics, error_map


def _points_for_work(checks, failed_image, share):
    """Points mean work. A failed image (a non-finite pixel, or blank) earns nothing in any check;
    when the picture does not match (the unbiased check failed), the checks that an empty or wrong
    picture passes for free (no defect named, no noise) earn their points times the share of good
    blocks."""
    unbiased = next(c for c in checks if c.name == "unbiased")
    out = []
    for c in checks:
        if failed_image:
            c = dataclasses.replace(c, score=0)
        elif not unbiased.passed and c.name in ("no_systematic_defect", "noise"):
            c = dataclasses.replace(c, score=round(c.score * share, 2))
        out.append(c)
    return out


# ---------------------------------------------------------------------------------------------
# The diagnosis: hypotheses that explain the error, and the block test
# ---------------------------------------------------------------------------------------------

def _fill_non_finite(x):
    """NaN/inf pixels replaced by the Gaussian-weighted mean of their finite neighbours."""
    bad = ~np.isfinite(x)
    if not bad.any():
        return x, bad
    good = (~bad).astype(np.float64)
    filled = np.where(bad, 0.0, x)
    num = ndimage.gaussian_filter(filled * good, sigma=(2, 2, 0))
    den = ndimage.gaussian_filter(good, sigma=(2, 2, 0))
    fallback = np.nanmean(np.where(bad, np.nan, x)) if good.any() else 0.0
    return np.where(bad, np.where(den > 1e-6, num / np.maximum(den, 1e-6), fallback), x), bad


def _srgb_decode_extended(v):
    """sRGB decoding continued above 1 (values a renderer encoded without clipping)."""
    v = np.maximum(v, 0.0)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def _half_code_value(ref, bits):
    """Half an sRGB code value, in linear radiance, at each pixel: ½·step·dL/dV."""
    v = srgb_encode(ref)
    slope = np.where(v <= 0.04045, 1 / 12.92, 2.4 / 1.055 * ((v + 0.055) / 1.055) ** 1.4)
    return 0.5 / ((1 << bits) - 1) * slope


def _smooth(a):
    return ndimage.gaussian_filter(a, sigma=(1.0, 1.0, 0), mode="nearest")


class _Fit:
    """E(a, b) = mean((G∗a − G∗b)² / ((G∗b)² + ε)) inside a margin, G a Gaussian of σ = 1 px."""

    def __init__(self, shape, margin):
        h, w = shape[:2]
        self.mask = np.zeros((h, w, 1), bool)
        m = min(margin, h // 4, w // 4)
        self.mask[m:h - m, m:w - m] = True

    def error(self, a_s, b_s):
        eps = (0.1 * max(float(np.mean(b_s)), 1e-6)) ** 2
        e = (a_s - b_s) ** 2 / (b_s ** 2 + eps)
        return float(np.mean(e, axis=2, keepdims=True)[self.mask].mean())

    def noise_floor(self, a, b, b_s):
        """Expected E from pixel noise alone: the noise variance, from the local median of the
        high-pass residual (robust to edges), shrunk by the blur's Σ G² = 1/(4πσ²)."""
        d2 = high_pass(a - b) ** 2
        var = ndimage.median_filter(d2, size=(5, 5, 1), mode="nearest") / (0.45494 * 8.0 / 9.0)
        eps = (0.1 * max(float(np.mean(b_s)), 1e-6)) ** 2
        e = var / (4 * np.pi) / (b_s ** 2 + eps)
        return float(np.mean(e, axis=2, keepdims=True)[self.mask].mean())


def _shifted(a_s, dy, dx):
    """a_s moved by (dy, dx) pixels: integers by rolling, fractions by the Fourier shift theorem."""
    if float(dy).is_integer() and float(dx).is_integer():
        return np.roll(a_s, (int(dy), int(dx)), axis=(0, 1))
    f = np.fft.fft2(a_s, axes=(0, 1))
    f = ndimage.fourier_shift(f, (dy, dx, 0))
    return np.real(np.fft.ifft2(f, axes=(0, 1)))


def _exposure_factor(x_s, r_s, mask, display):
    """k with x ≈ k·μ̂, regressing x on μ̂ (unbiased under zero-mean noise in x), relative weights."""
    eps = (0.1 * max(float(np.mean(r_s)), 1e-6)) ** 2
    w = np.broadcast_to(mask, x_s.shape) / (r_s ** 2 + eps)
    if display:
        w = w * ((x_s < 0.95) & (r_s < 0.95))
    den = float(np.sum(w * r_s * r_s))
    return float(np.sum(w * x_s * r_s) / den) if den > 0 else 1.0


def _search(x, ref, variants, display, opts, fit):
    """Greedy search over the vocabulary's hypotheses. Returns (accepted diagnoses, final image,
    final reference, details)."""
    accepted, details = [], {}
    cur_x, cur_ref = x, ref
    cur_x_s, cur_ref_s = _smooth(cur_x), _smooth(cur_ref)
    variant_cache = {}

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

    for _ in range(3):
        e0 = fit.error(cur_x_s, cur_ref_s)
        floor = fit.noise_floor(cur_x, cur_ref, cur_ref_s)
        details.setdefault("fit_error", e0)
        details.setdefault("noise_floor", floor)
        if e0 <= opts.excess * floor or e0 < 1e-10:
            break
        candidates = []  # (error, diagnosis, new_x, new_ref, info)

        def consider(name, new_x=None, new_ref=None, info=None):
            nx = cur_x if new_x is None else new_x
            nr = cur_ref if new_ref is None else new_ref
            nx_s = cur_x_s if new_x is None else _smooth(nx)
            nr_s = cur_ref_s if new_ref is None else _smooth(nr)
            candidates.append((fit.error(nx_s, nr_s), name, nx, nr, nx_s, nr_s, info))

        if "vertical_flip" not in accepted:
            consider("vertical_flip", cur_x[::-1])
        if "horizontal_flip" not in accepted:
            consider("horizontal_flip", cur_x[:, ::-1])
        if "channel_order_bgr" not in accepted:
            consider("channel_order_bgr", cur_x[..., ::-1])
        if "gamma_encoded" not in accepted and "not_gamma_encoded" not in accepted:
            # Encoded values in [0, 1] were clipped for display: compare with the clipped reference.
            clipped = display or float(cur_x.max()) <= 1.0 + 1e-4
            ref_for = np.clip(cur_ref, 0.0, 1.0) if clipped and not display else None
            dec = srgb_decode(cur_x) if clipped else _srgb_decode_extended(cur_x)
            consider("gamma_encoded", dec, ref_for, info={"curve": "sRGB"})
            consider("gamma_encoded", np.maximum(cur_x, 0) ** 2.2, ref_for, info={"curve": "gamma 2.2"})
            if display:
                consider("not_gamma_encoded", srgb_encode(cur_x))
        if "exposure_scale" not in accepted:
            k = _exposure_factor(cur_x_s, cur_ref_s, fit.mask, display)
            if k > 0 and abs(np.log(k)) > np.log1p(opts.min_scale):
                scaled = cur_x / k
                consider("exposure_scale", np.clip(scaled, 0, 1) if display else scaled, info={"factor": k})
        if "misaligned" not in accepted:
            best = None
            for dy in range(-opts.max_shift, opts.max_shift + 1):
                for dx in range(-opts.max_shift, opts.max_shift + 1):
                    if dy or dx:
                        e = fit.error(_shifted(cur_x_s, dy, dx), cur_ref_s)
                        best = min(best or (e, dy, dx), (e, dy, dx))
            e_int, by, bx = best
            # Half-pixel refinement around the best integer shift and around no shift.
            for cy, cx in {(by, bx), (0, 0)}:
                for hy in (-0.5, 0.0, 0.5):
                    for hx in (-0.5, 0.0, 0.5):
                        dy, dx = cy + hy, cx + hx
                        if (hy or hx) and (dy or dx):
                            e = fit.error(_shifted(cur_x_s, dy, dx), cur_ref_s)
                            best = min(best, (e, dy, dx))
            e, dy, dx = best
            moved_s = _shifted(cur_x_s, dy, dx)
            candidates.append((e, "misaligned", _shifted(cur_x, dy, dx), cur_ref, moved_s, cur_ref_s,
                               {"shift_pixels": [-float(dx), -float(dy)]}))
        # The oracle's variants cost a render each (then cached): only looked at when no cheap
        # hypothesis explains nearly all of the error.
        e_cheap = min(c[0] for c in candidates)
        if not (e0 - e_cheap > 0.9 * (e0 - floor)):
            for v in VARIANTS:
                diagnosis = _VARIANT_DIAGNOSIS[v]
                if any(d in accepted for d in _VARIANT_DIAGNOSIS.values()):
                    break
                img = variant_image(v)
                if img is not None:
                    consider(diagnosis, new_ref=img)

        e_best, name, nx, nr, nx_s, nr_s, info = min(candidates, key=lambda c: c[0])
        if not (e0 - e_best > opts.explained * (e0 - floor)):
            details["best_rejected"] = {"diagnosis": name, "fit_error": e_best}
            break
        accepted.append(name)
        details[name] = dict(info or {}, fit_error_before=e0, fit_error_after=e_best)
        cur_x, cur_ref, cur_x_s, cur_ref_s = nx, nr, nx_s, nr_s
    return accepted, cur_x, cur_ref, details


def _bias_test(x, ref, weight, display, bits, opts):
    h, w = x.shape[:2]
    block = opts.block or int(min(16, max(4, min(h, w) // 8)))
    ref_block = _block_mean(ref, block)
    tol = opts.rel_tolerance * np.abs(ref_block) + opts.abs_tolerance * max(float(np.mean(ref)), 1e-12)
    if display and bits < 32:
        tol = tol + _block_mean(_half_code_value(ref, bits), block)
    try:
        test = block_bias_test(x, ref, block=block, tolerance=tol, weight=weight, alpha=opts.alpha,
                               required_share=0.0)
    except ValueError:  # no block left to test (all clipped or NaN): judged by the other checks
        return None, 1.0, True
    # A block passes when all its channels pass; the share of blocks is what is judged.
    tested = test.tested.any(axis=-1)
    ok = test.block_passed.all(axis=-1)
    share = float(ok[tested].mean()) if tested.any() else 1.0
    return test, share, share >= opts.required_share


def _block_mean(a, block):
    n = block_sums(np.ones(a.shape[:2] + (1,)), block)
    return block_sums(a, block) / n


def _spp_words(n):
    return "∞ (no measurable noise)" if not np.isfinite(n) else f"{n:.1f}"


def _found_words(name, info):
    if name == "exposure_scale":
        return f"the image is {info['factor']:.3g} times the reference's brightness (exposure_scale)"
    if name == "misaligned":
        sx, sy = info["shift_pixels"]
        return f"the image is shifted by {sx:+g} px horizontally and {sy:+g} px vertically (misaligned)"
    if name == "gamma_encoded":
        return f"the values are {info.get('curve', 'sRGB')}-encoded instead of linear (gamma_encoded)"
    return f"{VOCABULARY[name][0].lower()}{VOCABULARY[name][1:].split(':')[0].rstrip('.')} ({name})"


def grade(image, *, scene=None, method="whitted", reference=None, spp=None, seed=0, cache=None,
          options: GradeOptions = GradeOptions(), provider=reference_provider, label="") -> GradeResult:
    """Grade an image file against the oracle's render of `scene` by `method`, or against a
    reference image file. Raises GradingError for an unusable reference, ImageError for a
    submission that cannot be read or has another size than the scene's (checked before decoding)."""
    if (scene is None) == (reference is None):
        raise GradingError("give either a scene or a reference image")
    if reference is not None:
        ref = reference if isinstance(reference, Reference) else reference_from_file(reference, spp)
        size = (ref.rgb.shape[1], ref.rgb.shape[0])
    else:
        size = expected_size(scene)
    submission = image if isinstance(image, Image) else read_image(image, expected_size=size)
    if reference is not None:
        variants = None
    else:
        ref = provider(scene, method, None, spp=spp, seed=seed, cache=cache)
        require_information(ref, scene)
        variants = scene_variants(scene, method, spp=spp, seed=seed, cache=cache, provider=provider)
    return compare(submission, ref, variants=variants, options=options, label=label or str(image))
