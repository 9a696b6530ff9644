"""The diagnosis: which defect of the vocabulary explains a submission's error (contract §7).

Each hypothesis is tried against the reference: does flipping, swapping R and B, decoding sRGB,
rescaling or shifting the submission, rendering the oracle without shadows / reflection /
refraction or with paths cut after k bounces, rescaling one material (per channel, from the
oracle's material-index buffer) or undoing a fitted monotone tone curve, explain most of its error? Errors are measured after a Gaussian blur of σ = 1 px (so
noise weighs little): E(a, b) = mean((a − b)² / (b² + ε)). A hypothesis T is accepted when it
removes more than half of the error above the noise floor E_noise:
E(x) − E(T x) > ½ (E(x) − E_noise), with E(x) > 2 E_noise. Accepted hypotheses are applied one
after the other (greedy, at most three). The oracle's variants cost a render each, so they are
looked at only when no cheap hypothesis explains nearly all of the error. A fitted tone curve
(binned isotonic regression of μ̂ on x per channel) fits anything a gamma curve or a factor fits,
so it is named only when every other hypothesis leaves 5 % of the excess error E(x) − E_noise
unexplained, and the curve at most 25 % of it and less than half of what the best of them leaves.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from gi_oracle.images import srgb_decode, srgb_encode
from gi_oracle.validators.image_tests import high_pass

from .references import VARIANTS

__all__ = ["VOCABULARY", "search_defects", "found_words", "Fit"]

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
    "misaligned": "The image is shifted: pixel centres are at (i + 0.5, j + 0.5).",
    "missing_shadows": "Shadows are missing: cast a shadow ray to each light before adding its term.",
    "missing_reflection": "Mirror reflections are missing (kr · reflected ray).",
    "missing_refraction": "Refraction is missing (kt · transmitted ray by Snell's law).",
    "tone_mapped": "The image is a tone-mapped, display-referred picture (a monotone non-linear curve of the "
                   "radiance, such as Filmic, AgX, Reinhard or ACES): write linear radiance, with no view transform.",
    "missing_indirect": "Indirect light is missing: your paths stop too early (after k bounces); let them go on "
                        "(Russian roulette ends them without bias).",
    "wrong_material": "The error sits on one material: check its albedo (or emission) and how it is read.",
    "too_noisy": "The image is too noisy: use more samples per pixel.",
    "blank_image": "The image is (nearly) all one value: nothing of the scene was rendered.",
    "not_shaded": "The image is flat colours, one per region, without shading: not a render of the scene's light.",
    "low_resolution": "The image was rendered smaller than the scene's resolution and scaled up: it lacks the "
                      "detail of its pixels.",
    "biased": "The image differs from the reference by more than noise, in a way none of the other "
              "diagnoses explains.",
}
_VARIANT_DIAGNOSIS = {"no_shadows": "missing_shadows", "no_reflection": "missing_reflection",
                      "no_refraction": "missing_refraction",
                      **{v: "missing_indirect" for v in VARIANTS if v.startswith("bounces_")}}
TONE_PREFERENCE = 2.0  # a fitted tone curve must leave half the excess error of any simpler explanation ...
TONE_LEFT = 0.05  # ... which must leave this share of the excess unexplained; and the curve at most
TONE_LEAVES = 0.25  # this share
TONE_RANK = 0.9  # and the image must keep the reference's order of pixels (a flipped image is no curve of it)
MATERIAL_SHARE = 0.005  # least share of the pixels a material must cover to be judged alone
MATERIAL_REST = 0.03  # the other materials' ratio must stay within this of 1 (the error is confined)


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
    from scipy import stats

    m = mask[..., 0]
    for c in range(x_s.shape[-1]):
        a, b = x_s[..., c][m], r_s[..., c][m]
        if np.ptp(a) <= 0 or np.ptp(b) <= 0 or not stats.spearmanr(a, b)[0] >= TONE_RANK:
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
    of 1): the error is confined to it. Pixels within 1 px of another material are left out of the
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
        if not np.all(np.abs(rest_ratio - 1) <= MATERIAL_REST) or not np.all(den > 0):
            continue
        ratio = num / den
        if not np.all(ratio > 0) or np.all(np.abs(ratio - 1) <= MATERIAL_REST):
            continue
        fixed = np.where(own[..., None], cur_x / ratio, cur_x)
        name = str(names[m]) if names is not None and m < len(names) else f"material {m}"
        out.append((fixed, {"material": name, "index": int(m), "ratio": [float(r) for r in ratio]}))
    return out


def search_defects(x, ref, variants, display, opts, fit, biased=False):
    """Greedy search over the vocabulary's hypotheses. Returns (accepted diagnoses, final image,
    final reference, details). `biased`: the block test found a bias, so a cause is looked for
    even when E(x) is below twice the noise floor (a small defect under much noise)."""
    accepted, details = [], {}
    cur_x, cur_ref = x, ref
    cur_x_s, cur_ref_s = _smooth(cur_x), _smooth(cur_ref)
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

    for _ in range(3):
        e0 = fit.error(cur_x_s, cur_ref_s)
        floor = fit.noise_floor(cur_x, cur_ref, cur_ref_s)
        details.setdefault("fit_error", e0)
        details.setdefault("noise_floor", floor)
        if e0 <= (1.0 if biased else opts.excess) * floor or e0 < 1e-10:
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
            if display == "srgb":  # (a PNG marked linear, gAMA 1.0, holds linear values by right)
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
            for v in _VARIANT_DIAGNOSIS:
                diagnosis = _VARIANT_DIAGNOSIS[v]
                if any(d in accepted for d in _VARIANT_DIAGNOSIS.values()):
                    break
                img = variant_image(v)
                if img is not None:
                    info = {"bounces": int(v.split("_")[1])} if v.startswith("bounces_") else None
                    consider(diagnosis, new_ref=img, info=info)
            if ids is not None and "wrong_material" not in accepted:
                for fixed, info in _material_candidates(cur_x, cur_ref, cur_x_s, cur_ref_s, ids, names, fit):
                    consider("wrong_material", fixed, info=info)
        # A fitted tone curve competes with all of them, at a handicap (it fits what they fit). It
        # explains anything a little: only an error above the tolerance, (rel_tolerance)² in E.
        if e0 > opts.rel_tolerance ** 2 and not any(
                d in accepted for d in ("tone_mapped", "gamma_encoded", "not_gamma_encoded", "exposure_scale")):
            knots = tone_curve(cur_x_s, cur_ref_s, fit.mask) if _same_order(cur_x_s, cur_ref_s, fit.mask) else None
            if knots is not None:
                e_other = min(c[0] for c in candidates)
                toned = apply_tone_curve(cur_ref, knots)
                e_tone = fit.error(cur_x_s, _smooth(toned))
                # not a gamma curve, a factor or a variant: those leave a share of the excess error
                # unexplained, and the curve explains most of what they leave
                if (e_other - floor > TONE_LEFT * (e0 - floor) and e_tone - floor < TONE_LEAVES * (e0 - floor)
                        and TONE_PREFERENCE * (e_tone - floor) < e_other - floor):
                    consider("tone_mapped", new_ref=toned, info={"knots": knots})

        e_best, name, nx, nr, nx_s, nr_s, info = min(candidates, key=lambda c: c[0])
        accept = e0 - e_best > opts.explained * (e0 - floor)
        if name == "wrong_material":  # judged where it is, on the material's own pixels (the
            # image's error elsewhere, noise the floor underrates included, is not its to explain)
            local = Fit(ref.shape, margin=0)
            local.mask = (ids == info["index"])[..., None] & fit.mask
            e_own, e_fixed = local.error(cur_x_s, cur_ref_s), local.error(nx_s, nr_s)
            floor_own = local.noise_floor(cur_x, cur_ref, cur_ref_s)
            accept = e_best < e0 and e_own > opts.excess * floor_own and \
                e_own - e_fixed > opts.explained * (e_own - floor_own)
        if not accept:
            details["best_rejected"] = {"diagnosis": name, "fit_error": e_best}
            break
        accepted.append(name)
        details[name] = dict(info or {}, fit_error_before=e0, fit_error_after=e_best)
        cur_x, cur_ref, cur_x_s, cur_ref_s = nx, nr, nx_s, nr_s
    return accepted, cur_x, cur_ref, details


def found_words(name, info):
    if name == "exposure_scale":
        return f"the image is {info['factor']:.3g} times the reference's brightness (exposure_scale)"
    if name == "misaligned":
        sx, sy = info["shift_pixels"]
        return f"the image is shifted by {sx:+g} px horizontally and {sy:+g} px vertically (misaligned)"
    if name == "missing_indirect":
        k = info["bounces"]
        return ("the image matches the oracle's render with paths stopped after "
                f"{k} bounce{'' if k == 1 else 's'}{' (direct light only)' if k == 0 else ''}: your paths stop "
                f"after {k} bounce{'' if k == 1 else 's'} (missing_indirect)")
    if name == "wrong_material":
        worst = int(np.argmax(np.abs(np.log(info["ratio"]))))
        return (f"{info['material']} is {info['ratio'][worst]:.2f} of the reference in {'RGB'[worst]} "
                f"(R, G, B: {', '.join(f'{r:.2f}' for r in info['ratio'])}) while the rest matches (wrong_material)")
    if name == "tone_mapped":
        return ("the image is a monotone non-linear curve of the reference's radiance, neither a gamma curve nor "
                "a global factor: write linear radiance, not a display-referred picture (tone_mapped)")
    if name == "gamma_encoded":
        return f"the values are {info.get('curve', 'sRGB')}-encoded instead of linear (gamma_encoded)"
    return f"{VOCABULARY[name][0].lower()}{VOCABULARY[name][1:].split(':')[0].rstrip('.')} ({name})"
