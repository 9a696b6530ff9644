"""scenes/spectra.py: the shipped CIE tables are colour-science's, and the conversions keep their
anchors (a white reflector is (1, 1, 1) under D65, a flat radiance of 1 has luminance Y = 1)."""

import subprocess
import sys

import numpy as np

from gi_oracle.scenes import spectra


def test_shipped_tables_are_colour_sciences():
    shipped = spectra._tables()
    computed = spectra.tables_from_colour_science()
    assert [a.shape for a in shipped] == [a.shape for a in computed]
    for a, b in zip(shipped, computed):
        assert np.array_equal(a, b)


def test_white_and_flat_anchors():
    wl = [380.0, 780.0]
    assert np.allclose(spectra.reflectance_to_rgb(wl, [1.0, 1.0]), 1.0, rtol=0, atol=1e-12)
    m = spectra._tables()[3]
    rgb = spectra.radiance_to_rgb(wl, [1.0, 1.0])
    y = np.linalg.solve(m, rgb)[1]  # luminance of the converted colour
    assert abs(y - 1.0) < 1e-9


def test_loading_a_spectral_scene_does_not_import_colour_science():
    code = ("import sys; from gi_oracle.scenes import load_scene; load_scene('cornell_box', 8, 8); "
            "print('colour' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.strip() == "False"
