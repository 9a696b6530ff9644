"""Image regression: each bundled scene's whitted render against its stored reference.

The references (tests/references/<scene>.exr, float32, SIZE = 64×48) are the oracle's own
renders, so a failure means the oracle's output changed: if the change is deliberate (and the
independent cross-check, test_whitted_independent.py, still passes), regenerate them with
`pytest tests/test_scene_images.py --regenerate-references` or `python -m tests.regenerate`.
A pass needs ≥ 99.5 % of the pixels within 1e-3 relative (max over channels, relative to
max(|reference|, 1e-3)): a few edge pixels may flip between float32 builds.
"""

import numpy as np
import pytest

from gi_oracle.images import read_image
from scene_references import SIZE, bundled, fraction_close, oracle_render, reference_path, regenerate

MIN_FRACTION = 0.995


@pytest.fixture(scope="module")
def regenerating(request):
    return request.config.getoption("--regenerate-references")


def test_every_bundled_scene_has_a_reference(regenerating):
    if regenerating:
        pytest.skip("references are being regenerated")
    missing = [n for n in bundled() if not reference_path(n).exists()]
    assert not missing, f"no stored reference for {missing}: run pytest --regenerate-references"


@pytest.mark.slow
@pytest.mark.parametrize("name", bundled())
def test_render_matches_reference(name, regenerating):
    if regenerating:
        (path,) = regenerate([name])
        pytest.skip(f"regenerated {path}")
    path = reference_path(name)
    if not path.exists():
        pytest.fail(f"{path} is missing: run pytest --regenerate-references")
    ref = read_image(path)
    assert ref.rgb.shape == (SIZE[1], SIZE[0], 3) and ref.rgb.dtype == np.float32
    img = oracle_render(name)
    assert np.all(np.isfinite(img))
    frac = fraction_close(img, ref.rgb)
    assert frac >= MIN_FRACTION, (f"{name}: only {frac:.2%} of pixels within 1e-3 of {path.name} "
                                  f"(mean |Δ| {np.abs(img - ref.rgb).mean():.3g})")
