"""Real renderers' view transforms, from their published definitions, for the tone_mapped tests.

LuxCore's default pipeline (TONEMAP_AUTOLINEAR, then GAMMA_CORRECTION 2.2) and its REINHARD02
(prescale 1, postscale 1.2, burn 3.75: LuxCore's defaults); Blender's AgX in Troy Sobotka's
definition as Wrensch's minimal implementation writes it (inset matrix, log2 over
[−12.47, 4.03] stops about 0.18, the sixth-order sigmoid, the outset matrix, 2.2); a Filmic-like
log-domain sigmoid with bright colours desaturated; Narkowicz's ACES fit (2015). Each takes linear
radiance (H, W, 3) and returns the display values (0–1) a PNG of that renderer holds.
"""

import numpy as np

from gi_oracle.images import srgb_encode

LUMA = np.array([0.2126, 0.7152, 0.0722])


def _gamma(v, g=2.2):
    return np.clip(v, 0, 1) ** (1 / g)


def luxcore_default(rgb):
    """AUTOLINEAR: scale = 1.25 / Ȳ · (118/255)^γ (Ȳ the mean luminance), then gamma 2.2."""
    y = max(float((rgb @ LUMA).mean()), 1e-12)
    return _gamma(rgb * (1.25 / y * (118 / 255) ** 2.2))


def luxcore_reinhard02(rgb, prescale=1.0, postscale=1.2, burn=3.75):
    y = rgb @ LUMA
    ywa = float(np.exp(np.mean(np.log(np.maximum(y, 0) + 1e-4))))
    scale = 0.1 / ywa
    ys = y * scale / prescale
    return _gamma(rgb * (scale * postscale * (1 + ys / burn ** 2) / (1 + ys))[..., None])


AGX_INSET = np.array([[0.842479062253094, 0.0423282422610123, 0.0423756549057051],
                      [0.0784335999999992, 0.878468636469772, 0.0784336],
                      [0.0792237451477643, 0.0791661274605434, 0.879142973793104]])
AGX_OUTSET = np.array([[1.19687900512017, -0.0528968517574562, -0.0529716355144438],
                       [-0.0980208811401368, 1.15190312990417, -0.0980434501171241],
                       [-0.0990297440797205, -0.0989611768448433, 1.15107367264116]])


def agx(rgb):
    x = rgb @ AGX_INSET
    lo, hi = -12.47393, 4.026069
    x = np.clip((np.log2(np.maximum(x, 1e-10)) - lo) / (hi - lo), 0, 1)
    x2 = x * x
    x4 = x2 * x2
    v = 15.5 * x4 * x2 - 40.14 * x4 * x + 31.96 * x4 - 6.868 * x2 * x + 0.4298 * x2 + 0.1191 * x - 0.00232
    return srgb_encode(np.clip(np.clip(v @ AGX_OUTSET, 0, 1) ** 2.2, 0, 1))


def filmic(rgb):
    y = (rgb @ LUMA)[..., None]
    t = np.clip((np.log2(np.maximum(y, 1e-10) / 0.18) + 4) / 12, 0, 1)
    x = rgb + (y - rgb) * t ** 2  # bright colours toward their luminance
    e = np.clip((np.log2(np.maximum(x, 1e-10) / 0.18) + 10) / 16.5, 0, 1)
    v = 1 / (1 + np.exp(-9 * (e - 0.6)))
    lo, hi = 1 / (1 + np.exp(9 * 0.6)), 1 / (1 + np.exp(-9 * 0.4))
    return np.clip((v - lo) / (hi - lo), 0, 1)


def aces(rgb):
    x = rgb * 0.6
    return srgb_encode(np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0, 1))


OPERATORS = {"luxcore_default": luxcore_default, "luxcore_reinhard02": luxcore_reinhard02, "blender_agx": agx,
             "filmic": filmic, "aces": aces}
