"""Image metrics a grade reports (not judged): RMSE, relMSE, SSIM, FLIP, mean ΔE2000.

relMSE = mean((x − μ̂)²/(μ̂² + 0.01)) (Rousselle et al. 2011); SSIM (Wang et al. 2004, scikit-image)
on the sRGB-encoded clipped images; FLIP (Andersson et al. 2020, flip-evaluator), HDR-FLIP for linear
images; mean CIEDE2000 (colour-science) on the clipped display images.
"""

from __future__ import annotations

import numpy as np

from gi_oracle.images import srgb_encode

__all__ = ["relmse", "rmse", "ssim", "flip", "mean_delta_e2000"]


def relmse(x, ref, eps=0.01):
    """Relative MSE, mean((x − μ̂)² / (μ̂² + ε)), ε = 0.01 (Rousselle et al. 2011)."""
    return float(np.mean((x - ref) ** 2 / (ref ** 2 + eps)))


def rmse(x, ref):
    return float(np.sqrt(np.mean((x - ref) ** 2)))


def ssim(x, ref):
    """SSIM (Wang et al. 2004) of the sRGB-encoded, clipped images, scikit-image's implementation."""
    from skimage.metrics import structural_similarity

    a, b = srgb_encode(x), srgb_encode(ref)
    if min(a.shape[:2]) < 7:
        return float("nan")
    return float(structural_similarity(a, b, channel_axis=2, data_range=1.0))


def flip(x, ref, hdr=True):
    """Mean FLIP error (Andersson et al. 2020) and its error map; HDR-FLIP for linear radiance."""
    import flip_evaluator

    r = np.ascontiguousarray(np.maximum(ref, 0), np.float32)
    t = np.ascontiguousarray(np.maximum(x, 0), np.float32)
    exposures = _flip_exposures(r) if hdr else None
    if exposures is not None:
        error_map, mean, _ = flip_evaluator.evaluate(r, t, "HDR", applyMagma=False, parameters=exposures)
    else:
        error_map, mean, _ = flip_evaluator.evaluate(
            np.ascontiguousarray(srgb_encode(r), np.float32), np.ascontiguousarray(srgb_encode(t), np.float32),
            "LDR", inputsRGB=True, applyMagma=False)
    error_map = np.asarray(error_map, np.float32)
    return float(mean), error_map.reshape(error_map.shape[:2])


_FLIP_ACES_85 = 2.11887  # the radiance FLIP's ACES tone curve maps to 0.85 (HDR-FLIP, Andersson et al. 2021)


def _flip_exposures(ref):
    """HDR-FLIP's exposure range, c_start = log2(K / Y_max), c_stop = log2(K / Y_median), computed
    here because flip-evaluator ends the whole process when c_start > c_stop (a black or flat
    image). None: the reference is black, use LDR-FLIP."""
    y = ref @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    y_max = float(y.max())
    if not y_max > 0:
        return None
    y_med = float(np.median(y))
    if not y_med > 0:
        y_med = float(np.median(y[y > 0]))
    start = float(np.log2(_FLIP_ACES_85 / y_max))
    stop = max(float(np.log2(_FLIP_ACES_85 / y_med)), start)
    return {"startExposure": start, "stopExposure": stop}


def mean_delta_e2000(x, ref):
    """Mean CIEDE2000 colour difference of the clipped display images (linear sRGB → XYZ → L*a*b*, D65)."""
    import colour

    space = colour.RGB_COLOURSPACES["sRGB"]
    to_xyz = np.asarray(space.matrix_RGB_to_XYZ)
    lab = [colour.XYZ_to_Lab(np.clip(a, 0, 1) @ to_xyz.T, space.whitepoint) for a in (x, ref)]
    return float(np.mean(colour.delta_E(lab[0], lab[1], method="CIE 2000")))


def one_value_share(rgb):
    """The share of pixels equal to the median pixel, within 10⁻³ of the mean |radiance|: 1 for a
    blank image (black, one colour), 0.99 for a Cornell box by Whitted's method (no point light:
    only the emitter shows)."""
    rgb = np.asarray(rgb, np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(rgb)):
        rgb = np.where(np.isfinite(rgb), rgb, 0.0)
    median = np.median(rgb, axis=0)
    tol = 1e-3 * max(float(np.mean(np.abs(rgb))), 1e-30)
    return float(np.mean(np.all(np.abs(rgb - median) <= tol, axis=-1)))
