"""Spectral colours to linear sRGB with the tables of colour-science.

Observer: CIE 1931 2° standard observer; primaries: sRGB / Rec. 709 (D65 white). Spectra are
piecewise linear in wavelength (nm) and held constant beyond their first and last samples.

- Reflectances (ka, kd, ks, kr, kt, albedo) are seen under CIE illuminant D65 and normalised so
  that a perfect white reflector (1 everywhere) maps to RGB (1, 1, 1):
      XYZ = Σ ρ(λ) S_D65(λ) x̄(λ) / Σ S_D65(λ) ȳ(λ)
- Radiometric quantities (emission, background, ambient, light intensity) are converted as they
  are: XYZ = Σ L(λ) x̄(λ) / Σ ȳ(λ), so a flat spectrum of 1 has luminance Y = 1.
Both then go to linear sRGB through the standard XYZ → sRGB matrix (IEC 61966-2-1); components
outside the gamut are clipped at 0.
"""

import functools
from importlib import resources

import numpy as np

# The CIE tables as colour-science gives them, shipped so that loading a spectral scene does not
# import colour-science (a second at every command's start). `python -m gi_oracle.scenes.spectra`
# writes them again; tests/test_spectra.py checks them against colour-science.
TABLES = "cie_1931_2deg_d65_srgb.npz"


def tables_from_colour_science():
    """(wavelengths nm, x̄ȳz̄ (n, 3), D65 at those wavelengths, XYZ → linear sRGB matrix), float64."""
    import colour

    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    wl = np.asarray(cmfs.wavelengths, dtype=np.float64)
    xyz_bar = np.asarray(cmfs.values, dtype=np.float64)
    d65 = colour.SDS_ILLUMINANTS["D65"]
    s_d65 = np.interp(wl, np.asarray(d65.wavelengths), np.asarray(d65.values))
    xyz_to_rgb = np.asarray(colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB, dtype=np.float64)
    return wl, xyz_bar, s_d65, xyz_to_rgb


@functools.lru_cache(maxsize=1)
def _tables():
    with resources.files(__package__).joinpath(TABLES).open("rb") as f, np.load(f) as z:
        return tuple(np.array(z[k]) for k in ("wavelengths", "xyz_bar", "s_d65", "xyz_to_rgb"))


def write_tables(path=None):
    """Write the shipped tables from colour-science (beside this module by default)."""
    from pathlib import Path

    wl, xyz_bar, s_d65, m = tables_from_colour_science()
    path = Path(path) if path else Path(__file__).with_name(TABLES)
    np.savez_compressed(path, wavelengths=wl, xyz_bar=xyz_bar, s_d65=s_d65, xyz_to_rgb=m)
    return path


def _sampled(wavelengths, values):
    wl, _, _, _ = _tables()
    w = np.asarray(wavelengths, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    order = np.argsort(w)
    return np.interp(wl, w[order], v[order])  # constant beyond the ends


def reflectance_to_rgb(wavelengths, values):
    """Linear sRGB of a reflectance spectrum under D65 (white reflector → (1, 1, 1))."""
    _, xyz_bar, s_d65, m = _tables()
    r = _sampled(wavelengths, values)
    xyz = (r * s_d65) @ xyz_bar / (s_d65 @ xyz_bar[:, 1])
    white = m @ (s_d65 @ xyz_bar / (s_d65 @ xyz_bar[:, 1]))
    # dividing by the white's RGB removes the matrix's 4-digit rounding: white is exactly (1, 1, 1)
    return np.maximum(m @ xyz / white, 0.0)


def radiance_to_rgb(wavelengths, values):
    """Linear sRGB of a spectral radiance (flat spectrum of 1 → luminance Y = 1)."""
    _, xyz_bar, _, m = _tables()
    spd = _sampled(wavelengths, values)
    xyz = spd @ xyz_bar / xyz_bar[:, 1].sum()
    return np.maximum(m @ xyz, 0.0)  # out-of-gamut negatives clipped: radiance is never negative


if __name__ == "__main__":
    print(f"wrote {write_tables()}")
