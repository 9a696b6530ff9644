"""The oracle's variants that grading's diagnoses compare with (issue 19): `path` with paths cut
after k bounces (a closed form in a furnace), the material-index buffer, the variants a scene
offers and their cache."""

import numpy as np
import pytest

from builders import furnace_box, load, small_cornell
from gi_oracle.benchmarks import references


@pytest.mark.slow
@pytest.mark.parametrize("k", [1])
def test_paths_cut_after_k_bounces_in_a_furnace(k):
    """A closed box of albedo a, every wall emitting Le: the eye sees Le, and each bounce adds
    a·(what the previous saw), so paths cut after k bounces give Le·Σ_{i=0}^{k+1} aⁱ (the full
    image Le/(1 − a) = 1.333)."""
    from gi_oracle.reference.render import render

    a, le = 0.7, 0.4
    result = render(load(furnace_box(albedo=a, emission=le)), method="path", spp=16, seed=0, progress=False,
                    stop_after_bounces=k)
    expected = le * sum(a ** i for i in range(k + 2))
    se = float(np.sqrt(np.asarray(result.variance).mean() / np.asarray(result.rgb)[..., 0].size))
    assert np.asarray(result.rgb).mean() == pytest.approx(expected, abs=max(5 * se, 1e-3))
    assert abs(np.asarray(result.rgb).mean() - le / (1 - a)) > 0.3


def test_material_ids_name_what_each_pixel_sees():
    from gi_oracle.reference.path import material_ids
    from gi_oracle.reference.scene import astype

    loaded = load(small_cornell(width=16, height=16))
    ids = np.asarray(material_ids(astype(loaded.scene, np.float32), 16, 16))
    names = loaded.material_names
    assert ids.shape == (16, 16) and ids.min() >= 0 and ids.max() < len(names)
    left, right = names[ids[8, 0]], names[ids[8, 15]]
    assert left != right and {left, right} <= set(names)
    assert len(np.unique(ids)) >= 3


def test_path_offers_bounce_cuts_lobes_and_ids_not_shadows(tmp_path):
    offered = []

    def provider(scene, method, variant, **kw):
        offered.append((method, variant))
        return references.Reference(np.zeros((2, 2, 3), np.float32))

    variants = references.scene_variants("cornell_spheres", "path", cache=tmp_path, provider=provider)
    for name in references.VARIANTS:
        variants(name)
    got = {v for _, v in offered}
    assert {"bounces_0", "bounces_1", "bounces_2", "no_reflection", "no_refraction", "material_ids"} <= got
    assert "no_shadows" not in got  # next-event estimation is the estimator's own, not a feature
    assert ("whitted", "material_ids") in offered  # one buffer per scene, whatever the method
    names = variants("material_names")
    assert any("left_wall" in n for n in names)
