"""Tone operators: the view transforms real renderers apply, as families of few parameters fitted to
a submission (docs/grading_output.md §Vocabulary, `tone_mapped`).

A display-referred picture holds V = T(L), one global function of each pixel's linear radiance L,
which the grader reads back as the file says: x = D(V), D the sRGB decoding for an 8-bit file and
the identity for float data. Three families cover the operators of practice (Y: L's luminance):

- **an exposure and a gamma**: V = clip(a·L, 0, 1)^(1/γ), an automatic exposure a (LuxCore's
  default pipeline: AUTOLINEAR, then GAMMA_CORRECTION 2.2);
- **on luminance**: V = clip(a·L·(1 + w·p·Y)/(1 + p·Y), 0, 1)^(1/γ), Reinhard et al.'s (2002)
  global operator with w = 1/L_white² (LuxCore's REINHARD02, whose burn is L_white);
- **a sigmoid per channel, after cross-talk**: m = (1 − s)·L + s·Y, t = m^n/(m^n + σ^n),
  V = clip(h·t, 0, 1)^q. A logistic curve of log radiance, which is what Blender's Filmic and AgX
  apply (AgX's inset matrix mixes the channels before its log-domain sigmoid) and what the ACES
  fits of practice approximate (Narkowicz 2015); Reinhard per channel is n = 1, s = 0.

Each family is fitted by bounded least squares on the relative residuals that E weighs, from a
few starting points (each fitted on a part of the sample, the best then on all of it); `undo`
inverts a fitted operator per pixel wherever it is invertible (a pixel clipped to white keeps the
clip's value).
"""

from __future__ import annotations

import numpy as np

from gi_oracle.images import srgb_decode, srgb_encode

__all__ = ["FAMILIES", "fit_operators", "apply_operator", "undo_operator", "operator_words"]

LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 / linear sRGB luminance
SAMPLE = 6000  # pixels of the comparison the parameters are fitted on
COARSE = 4  # every COARSE-th of them: the sample each starting point is fitted on, before the best is polished
SATURATED = 0.99  # share of an operator's bound beyond which its inverse is not sought (compressed to white)
BINS = 64  # knots of the free curve


def _decode(v, display):
    return srgb_decode(v) if display == "srgb" else v


def _encode(x, display):
    return srgb_encode(np.clip(x, 0.0, 1.0)) if display == "srgb" else x


def _luma(rgb):
    return rgb @ LUMA


# --- on luminance -------------------------------------------------------------------------------

def _luminance_scale(y, log_a, log_p, w):
    """r(Y) = a(1 + w·p·Y)/(1 + p·Y): the factor every channel of a pixel of luminance Y is scaled by."""
    a, p = np.exp(log_a), np.exp(log_p)
    return a * (1 + w * p * y) / (1 + p * y)


def _luminance(ref, params):
    log_a, log_p, w, gamma = params
    u = ref * _luminance_scale(_luma(ref), log_a, log_p, w)[..., None]
    return np.clip(u, 0.0, 1.0) ** (1.0 / gamma)


def _luminance_starts(y_mean):
    return [(np.log(a / y_mean), np.log(p / y_mean), w, g)
            for a, p, w, g in ((0.18, 1e-3, 0.0, 2.2), (0.18, 1.0, 0.0, 2.2), (0.5, 1.0, 0.05, 1.0),
                               (0.3, 0.2, 0.0, 2.4))]


def _luminance_bounds(y_mean):
    lo = (np.log(1e-3 / y_mean), np.log(1e-5 / y_mean), 0.0, 0.7)
    hi = (np.log(1e3 / y_mean), np.log(1e3 / y_mean), 1.0, 3.5)
    return lo, hi


def _undo_luminance(v, params):
    log_a, log_p, w, gamma = params
    u = np.clip(v, 0.0, 1.0) ** gamma  # the scaled radiance, u = L·r(Y)
    # Y_u = Y·r(Y) rises with Y for every operator of the family: invert it on a log grid of Y, up
    # to where it has nearly reached its bound (beyond, the operator has compressed L to white).
    grid = np.geomspace(1e-8, 1e8, 4001)
    y_u = grid * _luminance_scale(grid, log_a, log_p, w)
    keep = np.concatenate([[True], np.diff(y_u) > 0]) & (y_u <= SATURATED * y_u[-1])
    y = np.interp(_luma(u), y_u[keep], grid[keep])
    return u / np.maximum(_luminance_scale(y, log_a, log_p, w), 1e-30)[..., None]


def _exposure(ref, params):
    log_a, gamma = params
    return np.clip(ref * np.exp(log_a), 0.0, 1.0) ** (1.0 / gamma)


def _exposure_starts(y_mean):
    return [(np.log(0.18 / y_mean), 2.2), (0.0, 1.0)]


def _exposure_bounds(y_mean):
    return (np.log(1e-3 / y_mean), 0.7), (np.log(1e3 / y_mean), 3.5)


def _undo_exposure(v, params):
    log_a, gamma = params
    return np.clip(v, 0.0, 1.0) ** gamma / np.exp(log_a)


# --- a sigmoid per channel ----------------------------------------------------------------------

def _sigmoid(ref, params):
    s, n, log_sigma, h, q = params
    m = np.maximum((1 - s) * ref + s * _luma(ref)[..., None], 0.0)
    mn, sn = m ** n, np.exp(log_sigma * n)
    return np.clip(h * mn / (mn + sn), 0.0, 1.0) ** q


def _sigmoid_starts(y_mean):
    return [(s, n, np.log(k * y_mean), h, q)
            for s, n, k, h, q in ((0.0, 1.0, 1.0, 1.0, 1.0), (0.15, 1.5, 3.0, 1.0, 2.2), (0.1, 1.2, 2.0, 1.0, 1.0),
                                  (0.0, 2.0, 4.0, 1.05, 2.0))]


def _sigmoid_bounds(y_mean):
    return (0.0, 0.3, np.log(1e-4 * y_mean), 0.5, 0.3), (0.6, 5.0, np.log(1e4 * y_mean), 3.0, 4.0)


def _undo_sigmoid(v, params):
    s, n, log_sigma, h, q = params
    t = np.clip(np.clip(v, 0.0, 1.0) ** (1.0 / q) / h, 1e-12, SATURATED)  # (beyond: compressed to white)
    m = np.exp(log_sigma) * (t / (1 - t)) ** (1.0 / n)
    mix = (1 - s) * np.eye(3) + s * np.outer(np.ones(3), LUMA)  # m = mix · L, per pixel
    return m @ np.linalg.inv(mix).T


# From the simplest: of operators that fit about as well, the simplest is named.
FAMILIES = {
    "exposure": (_exposure, _exposure_starts, _exposure_bounds, _undo_exposure),
    "luminance": (_luminance, _luminance_starts, _luminance_bounds, _undo_luminance),
    "sigmoid": (_sigmoid, _sigmoid_starts, _sigmoid_bounds, _undo_sigmoid),
}


def apply_operator(ref, family, params, display):
    """The reference as the fitted operator shows it, read back as the submission's file is (x = D(T(L)))."""
    return _decode(FAMILIES[family][0](np.asarray(ref, np.float64), params), display)


def undo_operator(x, family, params, display):
    """x with the fitted operator inverted: the linear radiance the file's values came from."""
    return FAMILIES[family][3](_encode(np.asarray(x, np.float64), display), params)


def fit_operators(x_s, ref_s, mask, display):
    """Each family fitted to x_s ≈ D(T(ref_s)) on a fixed sample of the mask's pixels (smoothed images,
    relative residuals with E's ε): {family: parameters}. Each starting point is fitted on every
    COARSE-th pixel of the sample, and the best of those fits is then polished on the whole sample
    (a smooth curve of a few parameters: a quarter of the sample finds its basin as well)."""
    from scipy import optimize  # (a correct image is graded without it)

    inside = np.flatnonzero(mask[..., 0])
    if inside.size < 16:
        return {}
    pick = inside[np.linspace(0, inside.size - 1, min(SAMPLE, inside.size)).astype(np.int64)]
    xs, rs = x_s.reshape(-1, 3)[pick], ref_s.reshape(-1, 3)[pick]
    eps = 0.1 * max(float(np.mean(xs)), 1e-6)
    scale = 1.0 / np.sqrt(xs ** 2 + eps ** 2)
    y_mean = max(float(np.mean(_luma(rs))), 1e-9)
    coarse = [np.ascontiguousarray(a[::COARSE]) for a in (xs, rs, scale)]
    out = {}
    for family, (model, starts, bounds, _) in FAMILIES.items():
        lo, hi = bounds(y_mean)
        found = _least_cost(optimize, _residual(model, *coarse, display), starts(y_mean), lo, hi)
        if found is not None:
            found = _least_cost(optimize, _residual(model, xs, rs, scale, display), [found.x], lo, hi) or found
            out[family] = tuple(float(v) for v in found.x)
    return out


def _residual(model, xs, rs, scale, display):
    """The relative residuals (D(T(rs; p)) − xs)·scale, as a function of the parameters p."""
    return lambda p: ((_decode(model(rs, p), display) - xs) * scale).ravel()


def _least_cost(optimize, residual, starts, lo, hi):
    """Of bounded least-squares fits from `starts`, the one of least finite cost (None: none)."""
    best = None
    for start in starts:
        start = np.clip(start, np.add(lo, 1e-9), np.subtract(hi, 1e-9))
        try:
            r = optimize.least_squares(residual, start, bounds=(lo, hi), max_nfev=200, x_scale="jac")
        except (ValueError, FloatingPointError):
            continue
        if np.isfinite(r.cost) and (best is None or r.cost < best.cost):
            best = r
    return best


def operator_words(family, params):
    """What the fitted operator is, in words a student can look up in their renderer's settings."""
    if family == "exposure":
        log_a, gamma = params
        return (f"an automatic exposure (the radiance times {np.exp(log_a):.3g}) then a gamma of 1/{gamma:.2g}, "
                "clipped at white: a display view transform (LuxCore's default pipeline, AUTOLINEAR then "
                "GAMMA_CORRECTION)")
    if family == "luminance":
        log_a, log_p, w, gamma = params
        white = f", white point {1 / np.sqrt(w) / np.exp(log_p):.3g}" if w > 1e-3 else ""
        return (f"Reinhard's global operator on luminance, L·(1 + L/L_white²)/(1 + L) after a scale{white}, "
                f"then a gamma of 1/{gamma:.2g} (LuxCore's REINHARD02, a Reinhard tone mapper)")
    s, n, log_sigma, h, q = params
    mixed = f", with the channels mixed {100 * s:.0f} % toward luminance (AgX's inset)" if s >= 0.03 else ""
    return (f"an S-shaped (filmic) curve of log radiance per channel, contrast {n:.2g}{mixed}: a Filmic, AgX or "
            "ACES view transform")
