"""Grading a student's rendered image against the oracle's reference (docs/command_line.md §grade, docs/grading_output.md):
the comparison and its diagnosis.

`compare(submission, reference, variants=...)` is the whole judgement; `grade(...)` adds reading
the file and finding the reference (`references`: rendered by the oracle and cached, or read from
an EXR). The search for what is wrong is in `diagnosis`, the metrics reported in `metrics`.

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
4. no_systematic_defect: no hypothesis of the diagnosis vocabulary (`diagnosis.search_defects`:
   a flip, R and B swapped, sRGB encoding, an exposure factor, a shift, or the oracle's render
   without shadows / reflection / refraction) explains most of the error.
5. noise: the submission's noise in units of the oracle's per-sample variance (its
   "equivalent spp", `validators.image_tests.noise_ratio`) must reach `min_spp`.
6. what the blocks cannot see (`detail`): the image must hold the reference's detail at the pixel
   scale (a render of 1/k of the width and height scaled up fails the resolution check as
   `low_resolution`, and the checks of the picture earn 1/k² of their points: the share of the
   scene's pixels rendered), and it must be shaded: flat colours, one per region, where the
   reference's radiance varies within the regions (`not_shaded`) earn 0 in every check, and no
   defect of a render is looked for in them.

Score: the checks carry 10 + 10 + 50 + 15 + 15 points (`POINTS`); a failed check earns partial
points (the unbiased check 40 × the share of good blocks, counting only blocks whose standard
error is at most twice their tolerance), a failed grade at most 95. Points mean
work: an image with a non-finite pixel, or a blank one (nearly all one value, `blank_image`),
earns 0 in every check; when the unbiased check fails, the no_systematic_defect and noise checks
earn their points times the share of good blocks (a wrong picture has no noise to speak of).
The vocabulary adds `not_gamma_encoded` (linear values in a PNG/PPM), `blank_image` and
`low_resolution` to the list of docs/grading_output.md §Vocabulary.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Mapping, NamedTuple

import numpy as np
from scipy import ndimage

from gi_oracle.images import Image, ImageError, read_image, srgb_encode
from gi_oracle.validators.image_tests import (block_bias_test, block_sums, local_noise_variance, noise_ratio,
                                              pixel_z_test)

from .detail import DETAIL_BAND, DETAIL_MIN_GAIN, detail_test, flat_test
from .diagnosis import (VOCABULARY, Fit, PairMemo, ends_with_a_fit, found_words, search_defects, undo_defects,
                        undoable_defects)
from .metrics import flip, mean_delta_e2000, one_value_share, relmse, rmse, ssim
from .references import (BLANK_SHARE, DEFAULT_SPP, VARIANT_SPP_SHARE, VARIANTS, GradingError, Reference,
                         cache_dir, expected_size, reference_file, reference_from_file, reference_provider,
                         require_information, scene_features, scene_hash, scene_lights, scene_variants)

__all__ = ["compare", "grade", "GradeOptions", "GradeResult", "Check", "VOCABULARY", "POINTS",
           # re-exported for the callers that know grading as one module
           "Reference", "GradingError", "ImageError", "VARIANTS", "DEFAULT_SPP", "VARIANT_SPP_SHARE",
           "read_image", "reference_file", "reference_provider", "reference_from_file", "scene_variants", "scene_features",
           "scene_hash", "scene_lights", "cache_dir", "expected_size", "require_information",
           "relmse", "rmse", "ssim", "flip", "mean_delta_e2000"]

POINTS = {"resolution": 10, "finite": 10, "unbiased": 50, "no_systematic_defect": 15, "noise": 15}
FAILED_CAP = 95.0  # a grade that fails scores at most this, whatever its checks earned

# What no renderer of the scene writes. A pixel brighter than OUTLIER_FACTOR × the reference's
# brightest is an outlier: a handful (MAX_OUTLIERS, or MAX_OUTLIER_SHARE of the pixels) are a
# correct Monte Carlo render's fireflies, replaced by their neighbours' median with a note; more
# fail the image. Beyond IMPOSSIBLE_FACTOR × the brightest, or below −NEGATIVE_SHARE × the
# reference's brightest within 2 px (deeper than a pixel filter's negative lobe), a value is not
# radiance at all, and fails the image.
OUTLIER_FACTOR = 4.0
IMPOSSIBLE_FACTOR = 1e8
MAX_OUTLIERS = 4
MAX_OUTLIER_SHARE = 2e-4
NEGATIVE_SHARE = 0.1
# A block whose mean error passes GROSS_TOLERANCE × its tolerance plus GROSS_Z standard errors of
# the noisiest image that passes (the oracle's estimator at min_spp) fails whatever its own spread
# says: noise that large is itself the defect.
GROSS_TOLERANCE = 10.0
GROSS_Z = 6.0
# Against a deterministic reference no noise is expected: the residual's local noise σ may reach
# this share of the mean radiance (plus the file's rounding), for another renderer's sampling.
DETERMINISTIC_NOISE = 0.05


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
    score_if_fixed: bool = True  # grade the undone image now (False: GradeResult.worth_fixing() does, later)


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
    score_if_fixed: float | None = None  # the score with the defects that can be undone undone
    fixed: tuple = ()  # those defects
    # score_if_fixed put off (GradeOptions.score_if_fixed False): `worth_fixing()` computes it
    _fix_later: object = dataclasses.field(default=None, repr=False, compare=False)

    def worth_fixing(self):
        """score_if_fixed, computed now where the grade put it off (a second grade, of the undone image)."""
        if self._fix_later is not None:
            self.score_if_fixed, self._fix_later = self._fix_later(), None
            self.metrics["score_if_fixed"] = self.score_if_fixed
        return self.score_if_fixed

    def to_json(self):
        """The object of docs/grading_output.md §JSON (with `score_if_fixed` where a defect can be undone)."""
        out = {"passed": bool(self.passed), "score": round(float(self.score), 2),
               "metrics": {k: _json_number(v) for k, v in self.metrics.items()},
               "diagnoses": list(self.diagnoses), "checks": [c.to_json() for c in self.checks]}
        if self.score_if_fixed is not None:
            out["score_if_fixed"] = round(float(self.score_if_fixed), 2)
        return out

    def explain(self):
        """Diagnoses in words, one per line; then what fixing the undoable ones is worth."""
        lines = [f"{d}: {self.sentence(d)}{self._specifics(d)}" for d in self.diagnoses]
        earned = sum(c.score for c in self.checks)
        if not self.passed and earned > self.score + 0.005:
            lines.append(f"capped: the checks earned {earned:.0f} points, but a failed grade scores at most "
                         f"{FAILED_CAP:.0f}/100.")
        if self.score_if_fixed is not None:
            lines.append(f"score_if_fixed: fix {', '.join(self.fixed)} and you get {self.score_if_fixed:.0f}/100"
                         f"{self._clipped_words()}.")
        return lines

    def _clipped_words(self):
        """Why undoing a defect does not give 100 where the file's values stop at 1: what was clipped
        cannot be undone (a float file holds radiance above 1 as it is)."""
        x, ref = self.submission, self.reference
        if self.score_if_fixed is None or self.score_if_fixed >= 100 or x is None or ref is None:
            return ""
        if not float(np.max(x)) <= 1.0 + 1e-6 or not float(np.max(ref)) > 1.05:  # (a display file: ref clipped)
            return ""
        share = float(np.mean(np.max(ref, axis=-1) > 1.0))
        return (f" (the file's values stop at 1, so {100 * share:.1f} % of the pixels, whose radiance is above 1 "
                "(the lights), stay clipped after the fix: write the radiance unclipped)")

    def _specifics(self, diagnosis):
        """What a diagnosis's fixed words leave out: the two sizes of a wrong resolution."""
        m = self.metrics
        if diagnosis == "wrong_resolution" and {"width", "height", "expected_width", "expected_height"} <= set(m):
            return (f" It is {m['width']}×{m['height']} pixels; the scene asks for "
                    f"{m['expected_width']}×{m['expected_height']}.")
        if diagnosis == "low_resolution" and "low_resolution_factor" in m:
            return f" Its detail is that of an image about {m['low_resolution_factor']:.1f} times smaller, scaled up."
        if diagnosis == "not_shaded" and "flat_colour_coverage" in m:
            return (f" Flat colours cover {100 * m['flat_colour_coverage']:.0f} % of it, where the reference's "
                    f"radiance varies by {100 * m['flat_reference_shading']:.0f} %.")
        if diagnosis == "unreadable" and self.checks:  # why: the reader's own words, in the first check
            return f" {self.checks[0].output}"
        if diagnosis == "exposure_scale" and "exposure_factor" in m:
            return f" The factor is {m['exposure_factor']:.3g}."
        return ""

    def sentence(self, diagnosis):
        """The vocabulary's sentence, unless what it claims is false of this image: a global factor
        that, undone, still leaves the image failing is not 'the picture is right'."""
        if diagnosis == "exposure_scale" and self.score_if_fixed is not None and self.score_if_fixed < 100:
            return ("A global brightness factor explains part of the error, but the picture itself differs too: "
                    f"with the factor undone the image still scores {self.score_if_fixed:.0f}/100 (look at the "
                    "camera's field of view and position, the lights' intensities, the materials).")
        return VOCABULARY.get(diagnosis, diagnosis)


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
            options: GradeOptions = GradeOptions(), label="", _fixing=False, _memo=None) -> GradeResult:
    """Judge `submission` (an `Image` or an (H, W, 3) linear array) against `reference`.

    variants: {'no_shadows': rgb, ...} or a function variant → rgb (or None), the oracle's image
    rendered without that feature; called only when a diagnosis is looked for. Raises GradingError
    when the reference carries no information (nearly all one value)."""
    opts = options
    submission = _as_image(submission)
    # An integer file (PNG, PPM) holds clip(L, 0, 1) in code values: sRGB-encoded, or linear where
    # the file says so (PNG gAMA 1.0); `display` is that curve, False for float data.
    integer = str(getattr(submission, "dtype", "") or "").startswith("uint")
    display = "srgb" if submission.encoding == "srgb" else ("linear" if integer else False)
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
    memo = PairMemo() if _memo is None else _memo  # (what score_if_fixed's grade looks at again)

    # 2. Finite: a NaN or infinity anywhere fails the image; filled only to say what else is wrong.
    x, bad = _fill_non_finite(x_raw)
    n_bad = int(bad.any(axis=-1).sum())
    metrics["nan_or_inf_pixels"] = n_bad
    # ... and radiance: nothing negative or beyond what the scene can give; a few fireflies replaced.
    s2 = reference.per_sample_variance
    x, plausible = _plausibility(x, ref, bad, opts, s2)
    metrics.update(negative_pixels=plausible.negative, outlier_pixels=plausible.outliers,
                   impossible_pixels=plausible.impossible)
    checks.append(_finite_check(bad, n_bad, plausible))
    if n_bad:
        diagnoses.append("nan_or_inf")
    diagnoses.extend(plausible.diagnoses)
    failed_image = bool(n_bad) or bool(plausible.diagnoses)
    blank = not failed_image and one_value_share(x) >= BLANK_SHARE
    if blank:
        diagnoses.append("blank_image")

    # The comparison domain: what the file can hold. An 8/16-bit sRGB file holds clip(L, 0, 1).
    ref_c = np.clip(ref, 0.0, 1.0) if display else ref
    weight = _bias_weight(x, ref, ref_c, bad, display)
    quantum = _half_code_value(ref, bits, display) if display and bits < 32 else None

    # Shading: flat colours, one per region, are no render (and no defect of one is looked for).
    flat = None if failed_image or blank else flat_test(x, ref_c, reference.variance, quantum=quantum)
    if flat is not None:
        metrics.update(flat_colour_coverage=flat.coverage, flat_reference_shading=flat.shading)
    not_shaded = flat is not None and flat.flat
    if not_shaded:
        diagnoses.append("not_shaded")

    # 3. Bias: the noise-aware block test.
    unbiased_check, share, gross = _unbiased_check(x, ref_c, weight, display, bits, opts, (h, w), s2)
    metrics["unbiased_block_share"] = share
    metrics["gross_error_blocks"] = gross

    # 4. Systematic defects: the vocabulary's hypotheses.
    if not_shaded:
        unbiased_check = dataclasses.replace(unbiased_check, passed=False, score=0, output=_flat_words(flat))
        defect_check, found, final_x, final_ref, details = (
            Check("no_systematic_defect", False, 0, POINTS["no_systematic_defect"],
                  "Not looked for: flat colours are not a render with a defect (not_shaded)."), [], x, ref_c, {})
    else:
        defect_check, found, final_x, final_ref, details = _defect_check(x, ref_c, variants, display, bits, opts,
                                                                         weight, unbiased_check.passed, s2, memo)
    diagnoses.extend(found)
    metrics.update(_defect_metrics(details))
    checks += [unbiased_check, defect_check]

    # 5. Noise, in the oracle's per-sample variance, measured after undoing any defect found.
    moved = any(d in found for d in ("vertical_flip", "horizontal_flip", "misaligned"))
    nx, nr = (final_x, final_ref) if found else (x, ref_c)
    eq_spp, noise_metrics = _equivalent_spp(nx, nr, reference, _countable_variance(s2, ref, display, bits, opts),
                                            mask=None if moved else ~bad.any(axis=-1))
    if eq_spp is not None and reference.variance is not None and weight.any():
        # Mitsuba's per-pixel z-test, the submission's variance estimated as s²/spp_equivalent.
        z = pixel_z_test(x, ref_c, s2 / eq_spp, reference.variance, alpha=opts.alpha, mask=weight[..., None])
        noise_metrics["pixel_z_share"] = z.share
    metrics.update(noise_metrics)
    metrics["equivalent_spp"] = eq_spp
    sigma, allowed = _deterministic_noise(nx, nr, None if moved else weight, display, bits, ref,
                                          memo.local_noise(nx, nr))
    metrics["noise_sigma_relative"] = sigma
    if s2 is None or not reference.spp:  # deterministic: no noise expected
        checks.append(_deterministic_noise_check(sigma, allowed))
    else:
        metrics["min_spp"] = opts.min_spp  # the least equivalent spp that passes (the report's noise chart)
        checks.append(_noise_check(eq_spp, opts, noise_metrics, sigma))

    # 6. Detail at the pixel scale: the scene's resolution rendered, not a smaller image scaled up.
    detail = None
    if not (failed_image or blank or not_shaded or "wrong_camera" in found):  # (another view: no pixel to pixel)
        detail = detail_test(nx, nr, reference.variance, alpha=opts.alpha, quantum=quantum, as_handed_in=_unflipped(x, found))
        metrics.update(detail_gain=detail.gain if detail.testable else None,
                       detail_gain_se=detail.se if detail.testable else None,
                       replicated_share=detail.replicated_share)
    if detail is not None and detail.low:
        metrics["low_resolution_factor"] = detail.factor
        diagnoses.append("low_resolution")
        checks = _low_resolution(checks, detail, (w, h), opts.alpha)
    elif not_shaded:  # the residual is the missing shading, not noise
        checks[-1] = dataclasses.replace(checks[-1], passed=False, score=0, output=(
            "Not judged: the image is flat colours (not_shaded), so what differs is the missing shading, not noise."))
    elif "wrong_camera" in found and not checks[-1].passed:  # the residual is the other view, resampled
        checks[-1] = dataclasses.replace(checks[-1], score=0, output=(
            "Not judged: the image is another camera's view (wrong_camera), so what differs pixel by pixel is the "
            "view, not noise."))
    elif not checks[-1].passed:
        diagnoses.append("too_noisy")

    # Metrics (not judged).
    more, error_map = _reported_metrics(x, ref_c, display, opts)
    metrics.update(more)

    checks = _points_for_work(checks, failed_image=failed_image or blank or not_shaded, share=share)
    passed = all(c.passed for c in checks) and not blank and not not_shaded
    score = sum(c.score for c in checks)
    if not passed:
        score = min(score, FAILED_CAP)
    diagnoses = list(dict.fromkeys(diagnoses))
    fixed = undoable_defects(found)  # defects of the submission's own values: score_if_fixed grades it undone

    def graded_fixed(memo=None):
        fixed_x = undo_defects(fixed, final_x, details)
        again = compare(dataclasses.replace(submission, rgb=np.asarray(fixed_x, np.float32)), reference,
                        variants=variants, options=dataclasses.replace(opts, metrics=False), _fixing=True,
                        _memo=memo)
        return max(float(again.score), float(score))

    result = GradeResult(passed, float(score), metrics, diagnoses, checks, submission=x, reference=ref_c,
                         error_map=error_map, label=label, fixed=fixed)
    if fixed and not _fixing and not failed_image:
        result._fix_later = graded_fixed
        if opts.score_if_fixed:  # now, with what this grade computed (put off, the memo is let go)
            result._fix_later = lambda: graded_fixed(memo)
            result.worth_fixing()
    return result


def _unflipped(x, found):
    """x as handed in, with the flips found undone (exact, unlike an interpolated shift): the pixels
    whose neighbours the replication test looks at, in the reference's places."""
    if "vertical_flip" in found:
        x = x[::-1]
    if "horizontal_flip" in found:
        x = x[:, ::-1]
    return x


def _flat_words(flat):
    return (f"The image is flat colours: {flat.colours} colour{'s' if flat.colours != 1 else ''}, each over a region "
            f"of its own, cover {100 * flat.coverage:.0f} % of its pixels, where the reference's radiance varies by "
            f"{100 * flat.shading:.0f} % (rms) within each region: its shading is missing, so this is not a render "
            f"of the scene's light (not_shaded), and it earns no points.")


def _low_resolution_words(detail, size, alpha):
    w, h = size
    k = detail.factor
    if detail.low == "replicated":
        how = (f"{100 * detail.replicated_share:.0f} % of the pixels either side of the reference's edges are equal "
               f"to their neighbour (runs of {k:.0f}): the pixels of an image about {w / k:.0f}×{h / k:.0f} scaled up")
    else:
        how = (f"it keeps {100 * max(detail.gain, 0):.0f} % of the reference's detail at {DETAIL_BAND[0]:g}–"
               f"{DETAIL_BAND[1]:g} cycles per pixel (at least {100 * DETAIL_MIN_GAIN:.0f} % needed, one-sided "
               f"test at α = {alpha:g}), and its detail ends where that of an image about "
               f"{k:.1f} times smaller ({w / k:.0f}×{h / k:.0f}) would")
    return (f"The image is {w}×{h} pixels but not of that resolution: {how} (low_resolution). Render at "
            f"{w}×{h}, not at a smaller size scaled up.")


def _low_resolution(checks, detail, size, alpha):
    """A render of about 1/k of the scene's width and height, scaled up: the resolution check
    fails, a systematic defect is named, and the checks of the picture earn 1/k² of their points
    (the share of the scene's pixels that were rendered); its noise cannot be told apart from
    the missing detail, so it is not judged."""
    words = _low_resolution_words(detail, size, alpha)
    work = 1.0 / max(detail.factor, 1.0) ** 2
    out = []
    for c in checks:
        if c.name == "resolution":
            c = dataclasses.replace(c, passed=False, score=0, output=words)
        elif c.name == "no_systematic_defect":
            explained = "the image is a smaller render scaled up (low_resolution)"
            c = dataclasses.replace(c, passed=False, score=0, output=(
                f"{c.output[:-1]}; {explained}." if not c.passed else f"A systematic defect explains the error: "
                f"{explained}."))
        elif c.name in ("unbiased", "noise"):
            if c.name == "noise":
                c = dataclasses.replace(c, passed=True, output=(
                    "Not judged: the image lacks the fine detail (low_resolution), so its noise cannot be told "
                    "apart from the detail it misses."), score=c.max_score)
            c = dataclasses.replace(c, score=round(c.score * work, 2), output=c.output + (
                f" Points times {work:.2g}: only about 1/{detail.factor ** 2:.3g} of the scene's pixels were rendered."))
        out.append(c)
    return out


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
    sizes = {"width": w, "height": h, "expected_width": rw, "expected_height": rh}
    return GradeResult(False, 0.0, sizes, ["wrong_resolution"], checks, label=label)


class _Plausibility(NamedTuple):
    negative: int  # pixels below −NEGATIVE_SHARE × the reference's local brightest
    impossible: int  # pixels beyond IMPOSSIBLE_FACTOR × the reference's brightest
    outliers: int  # pixels beyond OUTLIER_FACTOR × the reference's brightest (the impossible ones too)
    allowed: int  # outliers a correct render may have (fireflies)
    diagnoses: list  # 'negative_radiance', 'impossible_values', 'outliers': the image fails
    words: str


def _plausibility(x, ref, bad, opts, s2=None):
    """(x with implausible pixels replaced by their 3×3 neighbours' median, what was found).

    Radiance is never negative (below the noise an image that passes may have), and a pixel brighter than any radiance of the scene by a wide
    margin is an outlier: a few are a Monte Carlo render's fireflies (a path of tiny pdf), replaced
    with a note; more, a value no estimator of the scene gives, or negative radiance fail the image."""
    finite = ~bad.any(axis=-1)
    top = max(float(np.max(np.abs(ref))), 1e-12)
    floor = (NEGATIVE_SHARE * ndimage.maximum_filter(np.abs(ref).max(axis=-1), size=5)
             + opts.abs_tolerance * max(float(np.mean(np.abs(ref))), 1e-12))
    if s2 is not None:  # and the noise of an image that passes (min_spp of the oracle's samples), 6σ
        floor = floor + 6.0 * np.sqrt(ndimage.maximum_filter(np.asarray(s2, np.float64).max(axis=-1), size=5)
                                      / opts.min_spp)
    low, high = x.min(axis=-1), x.max(axis=-1)
    negative = finite & (low < -floor)
    impossible = finite & (high > IMPOSSIBLE_FACTOR * top)
    outlier = finite & (high > OUTLIER_FACTOR * top)
    n_neg, n_imp, n_out = int(negative.sum()), int(impossible.sum()), int(outlier.sum())
    allowed = max(MAX_OUTLIERS, int(MAX_OUTLIER_SHARE * finite.size))
    diagnoses, words = [], []
    if n_neg:
        r, c = np.argwhere(negative)[0]
        words.append(f"{n_neg} pixels hold negative radiance (down to {float(low[negative].min()):.3g}, the first "
                     f"at column {c}, row {r})")
        diagnoses.append("negative_radiance")
    if n_imp:
        words.append(f"{n_imp} pixels exceed {IMPOSSIBLE_FACTOR:.0e} times the brightest radiance of the "
                     f"reference (up to {float(high[impossible].max()):.3g}), which no render of the scene gives")
        diagnoses.append("impossible_values")
    if n_out > allowed:
        words.append(f"{n_out} pixels are brighter than {OUTLIER_FACTOR:g} times the reference's brightest pixel "
                     f"({OUTLIER_FACTOR * top:.3g}): more than the {allowed} fireflies a correct render may have")
        diagnoses.append("outliers")
    elif n_out and not diagnoses:
        words.append(f"{n_out} isolated pixel{'s' if n_out > 1 else ''} (fireflies: up to "
                     f"{float(high[outlier].max()):.3g}, brighter than {OUTLIER_FACTOR:g} times the reference's "
                     f"brightest pixel) {'were' if n_out > 1 else 'was'} replaced by the median of "
                     f"{'their' if n_out > 1 else 'its'} neighbours before grading; more than {allowed} would "
                     f"fail the image")
    spikes = negative | outlier
    if spikes.any():
        x = np.where(spikes[..., None], ndimage.median_filter(x, size=(3, 3, 1), mode="nearest"), x)
    return x, _Plausibility(n_neg, n_imp, n_out, allowed, diagnoses, "; ".join(words))


def _finite_check(bad, n_bad, plausible):
    if not n_bad and not plausible.diagnoses:
        note = f" Note: {plausible.words}." if plausible.words else ""
        return Check("finite", True, POINTS["finite"], POINTS["finite"],
                     "Every pixel is a finite, plausible radiance." + note)
    words = []
    if n_bad:
        row, col = np.argwhere(bad)[0][:2]
        words.append(f"{n_bad} pixels hold NaN or infinity (the first at column {col}, row {row})")
    if plausible.diagnoses:
        words.append(plausible.words)
    return Check("finite", False, 0, POINTS["finite"],
                 f"{'; '.join(words)}: the image fails and earns no points; those pixels were filled from their "
                 f"neighbours only to look for other defects.")


def _bias_weight(x, ref, ref_c, bad, display):
    """Which pixels the bias test may use: finite ones, and in a clipped file those whose
    expected value is not near the clipping point (clipping noise there biases the mean)."""
    weight = ~bad.any(axis=-1, keepdims=True)
    if display:
        local_sigma = np.sqrt(local_noise_variance(x - ref_c, mode="reflect"))
        weight = weight & ~(np.abs(ref - 1.0) < 3.0 * local_sigma + 1e-6).any(axis=-1, keepdims=True)
    return weight[..., 0]


def _unbiased_check(x, ref_c, weight, display, bits, opts, size, s2=None):
    """(the check, the share of good blocks: when the check fails, those that pass with the noise
    small enough to show a bias; the number of blocks off by far more than any noise)."""
    h, w = size
    test, share, unbiased, gross = _bias_test(x, ref_c, weight, display, bits, opts, s2)
    if test is None:
        return Check("unbiased", False, 0, POINTS["unbiased"],
                     "Not testable: every pixel is clipped or missing, so nothing shows the picture is right."), 0.0, 0
    if unbiased:
        return Check("unbiased", True, POINTS["unbiased"], POINTS["unbiased"],
                     f"The image matches the reference up to noise: {100 * share:.1f} % of its "
                     f"{test.block}×{test.block}-pixel blocks have a mean within {100 * opts.rel_tolerance:.0f} % "
                     f"of the reference's (t-test, α = {opts.alpha}, Šidák-corrected over the blocks)."), share, gross
    evidence = _evidence_share(test, x, ref_c, weight)
    worst = np.unravel_index(np.argmax(np.where(test.tested, test.t, -np.inf)), test.t.shape)
    by, bx, _ = worst
    rel = test.mean_error[worst] / max(abs(_block_mean(ref_c, test.block)[worst]), 1e-12)
    words = (f"Only {100 * share:.1f} % of its {test.block}×{test.block}-pixel blocks match the reference "
             f"up to noise ({100 * opts.required_share:.0f} % needed). The worst is the block at columns "
             f"{bx * test.block}–{min(w, (bx + 1) * test.block) - 1}, rows {by * test.block}–"
             f"{min(h, (by + 1) * test.block) - 1}, {'RGB'[worst[2]]} channel: "
             f"{100 * rel:+.1f} % from the reference.")
    if gross:
        words += (f" {gross} blocks are off by more than {GROSS_TOLERANCE:g} times their tolerance, far beyond the "
                  f"noise of an image that passes: they fail whatever their own spread.")
    if evidence < share:
        words += (f" Partial points count the {100 * evidence:.1f} % of blocks whose noise is small enough "
                  f"for their match to mean something.")
    return (Check("unbiased", False, round(0.8 * POINTS["unbiased"] * evidence, 2), POINTS["unbiased"], words),
            evidence, gross)


def _defect_check(x, ref_c, variants, display, bits, opts, weight, unbiased, s2=None, memo=None):
    """(the check, the diagnoses found, the submission and reference with the defects undone, details)."""
    fit = Fit(ref_c.shape, margin=2 * opts.max_shift)
    found, final_x, final_ref, details = search_defects(x, ref_c, variants, display, opts, fit, biased=not unbiased,
                                                        memo=memo)
    if not found:
        check = Check("no_systematic_defect", True, POINTS["no_systematic_defect"], POINTS["no_systematic_defect"],
                      "No flip, channel swap, gamma encoding, exposure factor, shift, tone curve, field of view, "
                      "light, material or missing shadows/reflection/refraction/indirect light explains the "
                      "differences.")
        return check, [] if unbiased else ["biased"], final_x, final_ref, details
    moved = any(d in found for d in ("vertical_flip", "horizontal_flip", "misaligned"))
    _, _, final_ok, _ = _bias_test(final_x, final_ref, None if moved else weight, display, bits, opts, s2)
    explained = "; ".join(found_words(d, details[d]) for d in found)
    check = Check("no_systematic_defect", False, 0, POINTS["no_systematic_defect"],
                  f"A systematic defect explains the error: {explained}.")
    return check, found + ([] if final_ok or ends_with_a_fit(found) else ["biased"]), final_x, final_ref, details


def _defect_metrics(details):
    metrics = {"fit_error": details.get("fit_error"), "noise_floor": details.get("noise_floor")}
    if "exposure_scale" in details:
        metrics["exposure_factor"] = details["exposure_scale"]["factor"]
    if "misaligned" in details:
        metrics["shift_pixels_x"], metrics["shift_pixels_y"] = details["misaligned"]["shift_pixels"]
    return metrics


def _countable_variance(s2, ref, display, bits, opts):
    """The oracle's per-sample variance s² where it can be told in the file: 0 where rounding to
    code values is not small against the noise at opts.min_spp (there s² says little)."""
    if s2 is None or not display:
        return s2
    q = 2 * _half_code_value(ref, bits, display)
    return np.where((s2 / opts.min_spp > 10 * q * q / 12) & (ref < 1.0), s2, 0.0)


def _equivalent_spp(nx, nr, reference, s2, mask):
    """The submission's noise as the oracle's samples per pixel, and the noise metrics: the ratio ρ
    of nx's noise about nr (both with any defect undone) to the per-sample variance s2. (None, {})
    for a deterministic reference, or where ρ cannot be measured."""
    if s2 is None or not reference.spp:
        return None, {}
    rho = noise_ratio(nx, nr, s2, reference_variance=reference.variance, mask=mask)
    if not np.isfinite(rho):
        return None, {}
    # The reference's own noise (1/spp of it) bounds what can be told: a smoother image is
    # "at least" the reference's spp, a number, never infinity.
    rho_sub = rho - 1.0 / reference.spp
    eq_spp = float(1.0 / max(rho_sub, 1.0 / reference.spp))
    return eq_spp, {"noise_ratio": rho, "equivalent_spp_at_least": bool(rho_sub <= 1.0 / reference.spp)}


def _deterministic_noise(x, ref_c, weight, display, bits, ref, local=None):
    """(σ, allowed), relative to the reference's mean radiance: the residual's noise, from the local
    median of its high-pass square (robust to edges, where another renderer's sampling differs;
    `local`: local_noise_variance(x − ref_c) where already had), against DETERMINISTIC_NOISE plus
    the file's rounding."""
    local = local_noise_variance(x - ref_c) if local is None else local
    keep = np.ones(local.shape[:2], bool) if weight is None else np.asarray(weight, bool)
    mean = max(float(np.mean(np.abs(ref_c))), 1e-12)
    if not keep.any():
        return 0.0, DETERMINISTIC_NOISE
    sigma = float(np.sqrt(np.mean(local[keep]))) / mean
    rounding = 0.0
    if display and bits < 32:  # rounding to code values: uniform over a step, σ = step/√12
        rounding = float(np.mean(2 * _half_code_value(ref, bits, display)[keep])) / np.sqrt(12) / mean
    return sigma, DETERMINISTIC_NOISE + 2 * rounding


def _deterministic_noise_check(sigma, allowed):
    words = (f"The reference is deterministic, so no noise is expected: the image's noise is "
             f"σ = {100 * sigma:.2g} % of the mean radiance (at most {100 * allowed:.2g} % allowed).")
    if sigma <= allowed:
        return Check("noise", True, POINTS["noise"], POINTS["noise"], words)
    return Check("noise", False, round(0.9 * POINTS["noise"] * allowed / sigma, 2), POINTS["noise"],
                 words + " Trace the rays the method asks for, without random numbers.")


def _noise_check(eq_spp, opts, noise_metrics=None, sigma=None):
    measured = f"The image's noise is σ = {100 * sigma:.2g} % of the mean radiance" if sigma is not None else \
        "The image's noise"
    if eq_spp is None:
        return Check("noise", True, POINTS["noise"], POINTS["noise"],
                     f"{measured}; not judged: the oracle's noise could not be measured against it.")
    at_least = (noise_metrics or {}).get("equivalent_spp_at_least")
    spp = f"at least {eq_spp:.0f} (the reference's own noise hides any more)" if at_least else f"{eq_spp:.1f}"
    if eq_spp >= opts.min_spp:
        return Check("noise", True, POINTS["noise"], POINTS["noise"],
                     f"{measured}: that of the oracle at {spp} samples per pixel (at least {opts.min_spp:g} needed).")
    return Check("noise", False, round(0.9 * POINTS["noise"] * max(eq_spp, 0) / opts.min_spp, 2), POINTS["noise"],
                 f"{measured}: as noisy as the oracle's at {spp} samples per pixel; at least {opts.min_spp:g} "
                 f"are needed.")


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
# What the checks share: filling non-finite pixels, quantisation, the block test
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


def _half_code_value(ref, bits, curve="srgb"):
    """Half a code value, in linear radiance, at each pixel: ½·step·dL/dV (dL/dV = 1 for a file
    of linear code values)."""
    if curve == "linear":
        return np.full(np.shape(ref), 0.5 / ((1 << bits) - 1))
    v = srgb_encode(ref)
    slope = np.where(v <= 0.04045, 1 / 12.92, 2.4 / 1.055 * ((v + 0.055) / 1.055) ** 1.4)
    return 0.5 / ((1 << bits) - 1) * slope


def _bias_test(x, ref, weight, display, bits, opts, s2=None):
    """(the block test, with `gross` marking the blocks off by far more than any noise; the share
    of good blocks; passed). s2: the oracle's per-sample variance, which bounds the noise an image
    that passes may have (that of min_spp samples)."""
    h, w = x.shape[:2]
    block = opts.block or int(min(16, max(4, min(h, w) // 8)))
    ref_block = _block_mean(ref, block)
    tol = opts.rel_tolerance * np.abs(ref_block) + opts.abs_tolerance * max(float(np.mean(ref)), 1e-12)
    if display and bits < 32:
        tol = tol + _block_mean(_half_code_value(ref, bits, display), block)
    try:
        test = block_bias_test(x, ref, block=block, tolerance=tol, weight=weight, alpha=opts.alpha,
                               required_share=0.0)
    except ValueError:  # no block left to test (all clipped or NaN): judged by the other checks
        return None, 1.0, True, 0
    # An error far beyond the tolerance fails whatever the block's own spread (huge noise is no excuse).
    w = np.ones(x.shape[:2] + (1,)) if weight is None else np.asarray(weight, np.float64)[..., None]
    se_allowed = 0.0 if s2 is None else np.sqrt(block_sums(np.asarray(s2, np.float64) * w, block)
                                                 / np.maximum(block_sums(w, block), 1) ** 2 / opts.min_spp)
    gross = test.tested & (np.abs(test.mean_error) > GROSS_TOLERANCE * test.tolerance + GROSS_Z * se_allowed)
    test = test._replace(block_passed=test.block_passed & ~gross)
    # A block passes when all its channels pass; the share of blocks is what is judged.
    tested = test.tested.any(axis=-1)
    ok = test.block_passed.all(axis=-1)
    share = float(ok[tested].mean()) if tested.any() else 1.0
    return test, share, share >= opts.required_share, int(gross.any(axis=-1).sum())


def _evidence_share(test, x, ref, weight):
    """The share of blocks that pass and could have failed: those whose standard error is at most
    twice their tolerance. A block noisier than that (uniform random values: five times) passes the
    t-test for want of power; it is no evidence that the picture is right, and earns nothing."""
    block = test.block
    w = np.ones(x.shape[:2] + (1,)) if weight is None else np.asarray(weight, np.float64)[..., None]
    r = np.where(w > 0, x - ref, 0.0)
    n = np.maximum(block_sums(np.broadcast_to(w, r.shape), block), 2)
    mean = block_sums(r, block) / n
    se = np.sqrt(np.maximum(block_sums(r * r, block) - n * mean ** 2, 0.0) / (n - 1) / n)
    tested = test.tested.any(axis=-1)
    good = (test.block_passed & (se <= 2.0 * test.tolerance)).all(axis=-1)
    return float(good[tested].mean()) if tested.any() else 0.0


def _block_mean(a, block):
    n = block_sums(np.ones(a.shape[:2] + (1,)), block)
    return block_sums(a, block) / n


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
