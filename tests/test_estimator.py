"""Reproducible and shardable Monte Carlo images (reference/estimator.py): the same seed gives the same
image bit for bit on one device and on four (XLA's host platform split into 4 devices, in a
subprocess), whatever the tiling; another seed gives another image."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from gi_oracle.reference import estimator
from gi_oracle.reference.execution.devices import deal, undeal
from gi_oracle.reference.path import integrator, PathOptions
from gi_oracle.reference.render import render
from gi_oracle.reference.scene import astype
from gi_oracle.scenes import load_scene

SCENE, W, H, SPP, LANES = "cornell_spheres", 20, 16, 2, 128  # mirror, glass, area and point light

RENDER = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    from gi_oracle import runtime; runtime.configure()
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene
    scene, w, h, spp, lanes, seed, out = json.loads(sys.argv[1])
    r = render(load_scene(scene, w, h), "path", spp=spp, seed=seed, progress=False, lanes=lanes)
    np.savez(out, rgb=r.rgb, variance=r.variance, devices=len(jax.local_devices()))
""")


def _render_in_subprocess(devices, seed, out, cache):
    # JAX's persistent compilation cache lets the 4 devices share one compilation of the
    # single-device program (reference.estimator compiles it once per device otherwise)
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}", JAX_PLATFORMS="cpu",
               JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    args = json.dumps([SCENE, W, H, SPP, LANES, seed, str(out)])
    done = subprocess.run([sys.executable, "-c", RENDER, args], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return np.load(out)


@pytest.mark.slow
def test_same_image_bit_for_bit_on_one_and_four_devices(tmp_path):
    four = _render_in_subprocess(4, seed=3, out=tmp_path / "four.npz", cache=tmp_path / "jax-cache")
    assert int(four["devices"]) == 4
    one = render(load_scene(SCENE, W, H), "path", spp=SPP, seed=3, progress=False, lanes=LANES)
    assert np.array_equal(one.rgb, four["rgb"]), f"max |Δ| = {np.abs(one.rgb - four['rgb']).max():.3g}"
    assert np.array_equal(one.variance, four["variance"])
    other = render(load_scene(SCENE, W, H), "path", spp=SPP, seed=4, progress=False, lanes=LANES)
    assert np.mean(other.rgb != one.rgb) > 0.5


STRATA = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    from gi_oracle import runtime; runtime.configure()
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene
    cases, out = json.loads(sys.argv[1])
    images = [render(load_scene(scene, w, h), method, spp=spp, seed=1, sampler=sampler, progress=False).rgb
              for scene, w, h, method, spp, sampler in cases]
    np.savez(out, *images, devices=len(jax.local_devices()))
""")


@pytest.mark.slow
def test_a_stratified_pass_of_any_side_is_the_same_on_one_and_two_devices(tmp_path):
    """spp = 9: strata of side 3, where (s mod n + u)/n is no exact binary fraction. The one-device
    program (jit) and the mapped one (pmap) are compiled apart, and XLA rewrote a division by the
    traced side into a product by its reciprocal in one of them: the image differed in its last
    bits between one device and two (issue 34's session found it at 121 spp). Both now multiply by
    the reciprocal themselves."""
    cases = [("cornell_box", 12, 10, "path", 9, "jitter"), ("cornell_box", 12, 10, "path", 9, "grid"),
             ("cornell_box", 12, 10, "distribution", 9, "jitter")]
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = tmp_path / "two.npz"
    done = subprocess.run([sys.executable, "-c", STRATA, json.dumps([cases, str(out)])], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    two = np.load(out)
    assert int(two["devices"]) == 2
    for k, (scene, w, h, method, spp, sampler) in enumerate(cases):
        one = render(load_scene(scene, w, h), method, spp=spp, seed=1, sampler=sampler, progress=False).rgb
        assert np.array_equal(one, two[f"arr_{k}"]), (f"{method} {sampler}: {int(np.sum(one != two[f'arr_{k}']))} "
                                                     f"values differ")


def test_a_pixel_does_not_depend_on_its_tile_or_lane():
    """Pixels estimated in another order, so in other lanes and tiles: the same values, bit for bit."""
    loaded = load_scene(SCENE, W, H)
    s = astype(loaded.scene, np.float32)
    integ = integrator(PathOptions(True, estimator.scene_traits(s)))
    pixels = np.arange(W * H)
    shuffled = np.random.default_rng(0).permutation(pixels)[: W * H - 37]  # another tiling, padding
    common = dict(seed=5, first=0, count=SPP, width=W, height=H, params=(), lanes=LANES, progress=False)
    a = estimator.estimate(integ, s, pixels, **common)
    b = estimator.estimate(integ, s, shuffled, **common)
    assert np.array_equal(a.mean[shuffled], b.mean) and np.array_equal(a.m2[shuffled], b.m2)
    # later samples of the same pixels (the adaptive sampler's second pass) are other numbers
    c = estimator.estimate(integ, s, pixels, **dict(common, first=SPP))
    assert np.mean(c.mean != a.mean) > 0.5


def test_a_tile_is_dealt_to_the_devices_pixel_by_pixel_and_gathered_back():
    """Pixel i of a tile goes to device i mod n (neighbouring pixels cost alike, so the devices finish
    together), and each device's results come back to their pixels."""
    tile = np.arange(100, 100 + 3 * 8)
    shares = deal(tile, 3)
    assert shares.shape == (3, 8) and shares.flags.c_contiguous
    for d in range(3):
        assert np.array_equal(shares[d], tile[d::3])
    values = np.stack([shares, -shares, 2 * shares], axis=-1).reshape(-1, 3)  # device after device
    assert np.array_equal(undeal(values, 3), np.stack([tile, -tile, 2 * tile], axis=-1))
    assert np.array_equal(deal(tile, 1), tile[None])


def test_pooled_statistics_equal_one_pass():
    """combine() of two passes' Welford statistics equals the statistics of all samples at once."""
    rng = np.random.default_rng(1)
    x = rng.random((5, 12, 3))
    def stats(v):
        return estimator.Estimate(v.mean(axis=1), ((v - v.mean(axis=1, keepdims=True)) ** 2).sum(axis=1),
                                 np.full(len(v), v.shape[1]))
    pooled = estimator.combine(stats(x[:, :4]), stats(x[:, 4:]))
    whole = stats(x)
    np.testing.assert_allclose(pooled.mean, whole.mean, rtol=1e-12)
    np.testing.assert_allclose(pooled.m2, whole.m2, rtol=1e-12)
    np.testing.assert_allclose(whole.variance_of_mean(), x.var(axis=1, ddof=1) / 12, rtol=1e-12)


def test_vertex_numbers_are_uniform_and_independent():
    """vertex_samples (a counter-based stream of each sample's threefry key): every decision's numbers
    uniform on [0, 1) (Kolmogorov–Smirnov), uncorrelated across decisions, vertices and neighbouring
    pixels and samples; float64 numbers carry more than float32's 24 bits."""
    import jax
    import jax.numpy as jnp
    from scipy import stats

    from gi_oracle.reference.sampling import pixel_key

    n = 40000
    keys = pixel_key(jnp.uint32(3), jnp.arange(n) % 200, jnp.arange(n) // 200)  # 200 pixels × 200 samples
    u = np.asarray(estimator.vertex_samples(keys, jnp.zeros(n, jnp.int32), 5)).reshape(n, 10)
    w = np.asarray(estimator.vertex_samples(keys, jnp.ones(n, jnp.int32), 5)).reshape(n, 10)
    assert u.min() >= 0 and u.max() < 1
    for column in np.concatenate([u, w], axis=1).T:
        assert stats.kstest(column, "uniform").pvalue > 1e-4
    corr = np.corrcoef(np.concatenate([u, w, np.roll(u, 1, axis=0), np.roll(u, 200, axis=0)], axis=1).T)
    assert np.abs(corr - np.eye(40)).max() < 5 / np.sqrt(n)
    with jax.enable_x64(True):
        wide = np.asarray(estimator.vertex_samples(keys, jnp.zeros(n, jnp.int32), 1, jnp.float64))
    assert wide.dtype == np.float64 and wide.min() >= 0 and wide.max() < 1
    assert np.any(wide * 2.0 ** 24 != np.floor(wide * 2.0 ** 24))
    with pytest.raises(ValueError):
        estimator.vertex_samples(keys, 0, estimator.DIMS_PER_VERTEX + 1)



PRECISION = textwrap.dedent("""
    import sys, warnings
    import jax, numpy as np
    from gi_oracle import runtime; runtime.configure()
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene
    warnings.simplefilter("error")  # JAX warns when it truncates float64 to float32
    loaded = load_scene("cornell_box", 12, 10)
    images = [render(loaded, m, spp=2, precision="float64", progress=False).rgb for m in ("path", "distribution")]
    np.savez(sys.argv[1], *images, devices=len(jax.local_devices()), x64=jax.config.jax_enable_x64)
""")


def test_float64_is_float64_on_every_device(tmp_path):
    """Precision is per call and thread-local (film.precision_scope): each device's thread must
    carry it. A float64 render on two devices equals the one-device float64 render bit for bit
    (a device left in float32 would round, and draw, differently), with no truncation warning;
    the process is back in float32 afterwards."""
    out = tmp_path / "precision.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", PRECISION, str(out)], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    z = np.load(out)
    assert int(z["devices"]) == 2 and not bool(z["x64"])
    loaded = load_scene("cornell_box", 12, 10)
    for k, method in enumerate(("path", "distribution")):
        one = render(loaded, method, spp=2, precision="float64", progress=False).rgb
        single = render(loaded, method, spp=2, precision="float32", progress=False).rgb
        assert one.mean() > 0 and not np.array_equal(one, single)
        assert np.array_equal(one, z[f"arr_{k}"]), f"{method}: max |Δ| = {np.abs(one - z[f'arr_{k}']).max():.3g}"
