"""Image metrics a grade reports (not judged): RMSE, relMSE, SSIM, FLIP, mean ΔE2000.

relMSE = mean((x − μ̂)²/(μ̂² + 0.01)) (Rousselle et al. 2011); SSIM (Wang et al. 2004, scikit-image)
on the sRGB-encoded clipped images; FLIP (Andersson et al. 2020, flip-evaluator), HDR-FLIP for linear
images; mean CIEDE2000 (Sharma, Wu and Dalal 2005) on the clipped display images, written out here in
NumPy as colour-science writes it (tests/test_grading.py compares the two): importing colour-science
loads matplotlib, for one formula.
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


# linear sRGB to CIE XYZ (IEC 61966-2-1, the matrix colour-science's sRGB colourspace carries) and D65's xy
SRGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
D65_XY = (0.3127, 0.3290)


def lab_of_linear_srgb(rgb):
    """CIE L*a*b* (CIE 15:2004) of linear sRGB clipped to [0, 1], D65 white: t = XYZ/XYZ_n,
    f(t) = t^(1/3) above (24/116)³, else (841/108) t + 16/116; L* = 116 f(Y) − 16,
    a* = 500 (f(X) − f(Y)), b* = 200 (f(Y) − f(Z))."""
    xyz = np.clip(rgb, 0, 1) @ SRGB_TO_XYZ.T
    x, y = D65_XY
    white = np.array([x * (1 / y), 1.0, (1 - (x + y)) * (1 / y)])  # xyY (Y = 1) to XYZ
    t = xyz / white
    f = np.where(t > (24 / 116) ** 3, np.sign(t) * np.abs(t) ** (1 / 3), (841 / 108) * t + 16 / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], axis=-1)


def delta_e2000(lab_1, lab_2):
    """CIEDE2000 colour difference ΔE00 of L*a*b* arrays (Sharma, Wu and Dalal 2005, eqs. 1-22;
    k_L = k_C = k_H = 1): ΔE00 = √((ΔL'/S_L)² + (ΔC'/S_C)² + (ΔH'/S_H)² + R_T (ΔC'/S_C)(ΔH'/S_H))."""
    L_1, a_1, b_1 = np.moveaxis(np.asarray(lab_1, np.float64), -1, 0)
    L_2, a_2, b_2 = np.moveaxis(np.asarray(lab_2, np.float64), -1, 0)
    C_bar_7 = ((np.hypot(a_1, b_1) + np.hypot(a_2, b_2)) / 2) ** 7
    G = 0.5 * (1 - np.sqrt(C_bar_7 / (C_bar_7 + 25 ** 7)))
    a_p_1, a_p_2 = (1 + G) * a_1, (1 + G) * a_2
    C_p_1, C_p_2 = np.hypot(a_p_1, b_1), np.hypot(a_p_2, b_2)
    h_p_1 = np.where(np.logical_and(b_1 == 0, a_p_1 == 0), 0, np.degrees(np.arctan2(b_1, a_p_1)) % 360)
    h_p_2 = np.where(np.logical_and(b_2 == 0, a_p_2 == 0), 0, np.degrees(np.arctan2(b_2, a_p_2)) % 360)
    delta_L_p, delta_C_p = L_2 - L_1, C_p_2 - C_p_1
    h_diff, C_p_prod = h_p_2 - h_p_1, C_p_1 * C_p_2
    delta_h_p = np.select([C_p_prod == 0, np.fabs(h_diff) <= 180, h_diff > 180, h_diff < -180],
                          [0, h_diff, h_diff - 360, h_diff + 360])
    delta_H_p = 2 * np.sqrt(C_p_prod) * np.sin(np.deg2rad(delta_h_p / 2))
    L_bar_p, C_bar_p = (L_1 + L_2) / 2, (C_p_1 + C_p_2) / 2
    h_apart, h_sum = np.fabs(h_p_1 - h_p_2), h_p_1 + h_p_2
    h_bar_p = np.select([C_p_prod == 0, h_apart <= 180, np.logical_and(h_apart > 180, h_sum < 360),
                         np.logical_and(h_apart > 180, h_sum >= 360)],
                        [h_sum, h_sum / 2, (h_sum + 360) / 2, (h_sum - 360) / 2])
    T = (1 - 0.17 * np.cos(np.deg2rad(h_bar_p - 30)) + 0.24 * np.cos(np.deg2rad(2 * h_bar_p))
         + 0.32 * np.cos(np.deg2rad(3 * h_bar_p + 6)) - 0.20 * np.cos(np.deg2rad(4 * h_bar_p - 63)))
    delta_theta = 30 * np.exp(-(((h_bar_p - 275) / 25) ** 2))
    C_bar_p_7 = C_bar_p ** 7
    R_C = 2 * np.sqrt(C_bar_p_7 / (C_bar_p_7 + 25 ** 7))
    L_bar_p_2 = (L_bar_p - 50) ** 2
    S_L = 1 + ((0.015 * L_bar_p_2) / np.sqrt(20 + L_bar_p_2))
    S_C = 1 + 0.045 * C_bar_p
    S_H = 1 + 0.015 * C_bar_p * T
    R_T = -np.sin(np.deg2rad(2 * delta_theta)) * R_C
    return np.sqrt((delta_L_p / S_L) ** 2 + (delta_C_p / S_C) ** 2 + (delta_H_p / S_H) ** 2
                   + R_T * (delta_C_p / S_C) * (delta_H_p / S_H))


def mean_delta_e2000(x, ref):
    """Mean CIEDE2000 colour difference of the clipped display images (linear sRGB → XYZ → L*a*b*, D65)."""
    return float(np.mean(delta_e2000(lab_of_linear_srgb(x), lab_of_linear_srgb(ref))))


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
