"""closest_hit / occluded called from Python do host work of their own (the scene placed on the
devices once, a mesh's rays sorted by NumPy, tiles dealt to the devices in turn): none of it may
change a hit. Each call is compared bit for bit with the same rays traced in one compiled program
(jax.jit of the function: `_batched`, its rays sorted on the device), and a scene changed in place
between two calls must be traced as it is now, not as it was placed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gi_oracle.benchmarks import rays as R
from gi_oracle.benchmarks import throughput as T
from gi_oracle.runtime import rays as I
from gi_oracle.reference.scene import astype
from gi_oracle.scenes import load_scene


@pytest.fixture(scope="module")
def scenes():
    return {"box": load_scene("cornell_box"), "mesh": T.bench_scenes([], [3000], [])[0][1]}


def float32(loaded):
    """The scene in float32, the rays' precision (other tests of the run may have turned 64-bit mode on)."""
    return astype(loaded.scene, np.float32)


@pytest.mark.parametrize("name", ["box", "mesh"])
@pytest.mark.parametrize("kind", ["primary", "diffuse", "shadow"])
@pytest.mark.parametrize("n", [300, 1500])  # one tile, and several (the mesh's rays then sorted on the host)
def test_a_call_from_python_gives_the_traced_programs_hits(scenes, name, kind, n):
    loaded = scenes[name]
    scene = float32(loaded)
    rays = R.make_rays(loaded, kind, n, 3, name)
    o, d = rays.origins.astype(np.float32), rays.directions.astype(np.float32)
    if rays.any_hit:
        t_max = rays.t_max.astype(np.float32)
        call = np.asarray(I.occluded(scene, o, d, t_max))
        traced = np.asarray(jax.jit(I.occluded)(scene, jnp.asarray(o), jnp.asarray(d), jnp.asarray(t_max)))
        assert call.dtype == bool and call.shape == (len(o),)
        assert np.array_equal(call, traced)
        assert 0 < call.sum() < len(call)  # both verdicts occur: the comparison can fail
        return
    call = I.closest_hit(scene, o, d)
    traced = jax.jit(I.closest_hit)(scene, jnp.asarray(o), jnp.asarray(d))
    for a, b in zip(call, traced):
        assert np.asarray(a).shape == (len(o),)
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert np.isfinite(np.asarray(call.t)).mean() > 0.2  # hits to compare (the mesh scene is an open room)


def test_a_scene_changed_in_place_is_traced_as_it_is_now():
    # NumPy arrays a user may change in place, in float32 (other tests may have turned 64-bit mode on)
    scene = jax.tree_util.tree_map(
        lambda x: np.array(x, np.float32) if np.issubdtype(np.asarray(x).dtype, np.floating) else np.array(x),
        load_scene("cornell_box").scene)
    o = np.tile(np.asarray(scene.camera.position, np.float32), (1100, 1))
    d = np.tile(np.asarray(scene.camera.forward, np.float32), (1100, 1))
    before = np.asarray(I.closest_hit(scene, o, d).t)
    assert np.asarray(I.closest_hit(scene, o, d).t)[0] == before[0]  # placed once, the same answer
    shift = np.asarray(scene.camera.forward) * 50.0
    for v in (scene.tri_v0, scene.tri_v1, scene.tri_v2):
        v += shift  # every triangle 50 units further along the view
    after = np.asarray(I.closest_hit(scene, o, d).t)
    assert np.allclose(after, before + 50.0, rtol=1e-5)


@pytest.mark.parametrize("name", ["box", "mesh"])
def test_a_loaded_scene_is_placed_once_with_its_constants_and_nothing_compared(scenes, name):
    # the loader's arrays are read-only: a call reuses the placed scene and the triangles' constants
    # made for it, comparing no array (a 200k-triangle scene's were 11-16 ms of every call)
    scene = scenes[name].scene
    placed = I._placed_scene(scene, 1)
    assert I._placed_scene(scene, 1) is placed
    entry = next(e for e in I._PLACED_SCENES if e[-1] is placed)
    assert entry[3] == []  # no host copies kept, so none compared
    flat = jax.jit(I._flat_constants)(jax.device_put(scene))
    constants = placed[1]
    assert np.array_equal(np.asarray(constants.tris.rows), np.asarray(flat[0]))
    assert (constants.perm is None) == (name == "mesh")
    if name == "box":  # Morton order, padded to whole chunks, with each chunk's box
        assert sorted(np.asarray(constants.perm).tolist()) == list(range(scene.tri_v0.shape[0]))
        assert constants.tris.rows.shape[0] % I.TRIANGLE_CHUNK == 0
        assert np.array_equal(np.asarray(constants.boxes[0]), np.asarray(flat[2]))
