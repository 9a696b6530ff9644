"""closest_hit and occluded traced inside the user's own jax.jit (gi_oracle.runtime.rays.traced_hits):
the scene closed over (placed once with its constants; with several devices, the rays sorted in the
trace and dealt to them in one program) or passed in (traced on the program's device). None of it
may change a hit: each is compared bit for bit with the traversal itself (reference.traversal.hits,
jitted), here on one device and in a subprocess on three."""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from gi_oracle import runtime
from gi_oracle.benchmarks import rays as R
from gi_oracle.benchmarks import throughput as T
from gi_oracle.reference import intersection, traversal
from gi_oracle.reference.scene import astype
from gi_oracle.scenes import load_scene


@pytest.fixture(scope="module")
def scenes():
    return {"box": load_scene("cornell_box"), "mesh": T.bench_scenes([], [3000], [])[0][1]}


def _float32(scene):
    """The scene as read-only NumPy arrays in float32, the rays' precision, as a user may close over it."""
    def cast(x):
        x = np.array(x, np.float32 if np.issubdtype(np.asarray(x).dtype, np.floating) else None)
        x.setflags(write=False)
        return x
    return jax.tree_util.tree_map(cast, scene)


def _traversal(scene, o, d, t_max, any_hit):
    """The hits of the traversal itself, one jitted program of the pure function."""
    return jax.jit(lambda s, o, d, t: traversal.hits(s, o, d, 0.0, t, None, any_hit))(scene, o, d, t_max)


@pytest.mark.parametrize("name", ["box", "mesh"])
@pytest.mark.parametrize("kind", ["primary", "diffuse", "shadow"])
@pytest.mark.parametrize("closed_over", [True, False])
def test_hits_traced_in_the_users_jit_are_the_traversals(scenes, name, kind, closed_over):
    loaded = scenes[name]
    scene = astype(loaded.scene, np.float32) if not closed_over else _float32(loaded.scene)  # (64-bit mode may be on)
    rays = R.make_rays(loaded, kind, 1500, 3, name)  # several tiles: the mesh's rays sorted in the trace
    o, d = rays.origins.astype(np.float32), rays.directions.astype(np.float32)
    t_max = rays.t_max.astype(np.float32) if rays.any_hit else np.full(len(o), np.inf, np.float32)
    expected = _traversal(jax.device_put(scene), o, d, t_max, rays.any_hit)
    if rays.any_hit:
        call = (jax.jit(lambda o, d, t: intersection.occluded(scene, o, d, t)) if closed_over else
                lambda o, d, t: jax.jit(intersection.occluded)(scene, o, d, t))
        got = np.asarray(call(o, d, t_max))
        assert np.array_equal(got, np.asarray(expected[0]) < t_max)
        assert 0 < got.sum() < len(got)  # both verdicts occur: the comparison can fail
        return
    call = (jax.jit(lambda o, d: intersection.closest_hit(scene, o, d)) if closed_over else
            lambda o, d: jax.jit(intersection.closest_hit)(scene, o, d))
    got = call(o, d)
    for a, b in zip(got, expected):
        assert np.asarray(a).shape == (len(o),)
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert np.isfinite(np.asarray(got.t)).mean() > 0.2


def test_hits_under_vmap_in_the_users_jit_are_the_traversals(scenes):
    loaded = scenes["mesh"]
    rays = R.make_rays(loaded, "diffuse", 1024, 5, "mesh")
    o = rays.origins.astype(np.float32).reshape(2, 512, 3)
    d = rays.directions.astype(np.float32).reshape(2, 512, 3)
    scene = _float32(loaded.scene)
    got = jax.jit(jax.vmap(lambda o, d: intersection.closest_hit(scene, o, d).t))(o, d)
    expected = _traversal(jax.device_put(scene), o.reshape(-1, 3), d.reshape(-1, 3),
                          np.full(1024, np.inf, np.float32), False)[0]
    assert np.array_equal(np.asarray(got).reshape(-1), np.asarray(expected))


@pytest.mark.parametrize("n", [1500, 2 ** 17 + 3])  # one pass of the sort, and two (the key's digits split)
def test_the_coherent_order_is_a_stable_sort_by_the_coherence_key(n):
    rng = np.random.default_rng(4)
    o = (rng.random((n, 3)) * 10).astype(np.float32)
    d = rng.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    key = traversal.coherence_key(o, d, o.min(axis=0), o.max(axis=0), xp=np)
    assert key.max() < 2 ** traversal.COHERENCE_BITS and len(np.unique(key)) > 1000
    order = np.asarray(jax.jit(traversal.coherent_order)(o, d))
    assert np.array_equal(order, np.argsort(key, kind="stable"))


IN_JIT_ON_DEVICES = """
import numpy as np
import jax, jax.numpy as jnp
from gi_oracle import runtime; runtime.configure()
from gi_oracle.benchmarks import rays as R, throughput as T
from gi_oracle.reference import intersection, traversal
from gi_oracle.scenes import load_scene
assert jax.local_device_count() == 3
for loaded, name in ((load_scene("cornell_box"), "cornell_box"), (T.bench_scenes([], [2000], [])[0][1], "mesh")):
    for kind in ("primary", "diffuse", "shadow"):
        rays = R.make_rays(loaded, kind, 2900, 1, name)  # three shares of whole tiles, the last one padded
        o, d = rays.origins.astype(np.float32), rays.directions.astype(np.float32)
        t_max = rays.t_max.astype(np.float32) if rays.any_hit else np.full(len(o), np.inf, np.float32)
        scene = loaded.scene
        if rays.any_hit:
            fn = lambda o, d, t: intersection.occluded(scene, o, d, t)
        else:
            fn = lambda o, d, t: tuple(intersection.closest_hit(scene, o, d))
        got = jax.jit(fn)(o, d, t_max)
        assert "shard_map" in str(jax.make_jaxpr(fn)(o, d, t_max)), name  # dealt to the devices
        passed_in = lambda s, o, d: intersection.closest_hit(s, o, d).t
        assert "shard_map" not in str(jax.make_jaxpr(passed_in)(scene, o, d))  # a scene passed in: one device
        pure = jax.jit(lambda s, o, d, t: traversal.hits(s, o, d, 0.0, t, None, rays.any_hit))(
            jax.device_put(scene), o, d, t_max)
        expected = (np.asarray(pure[0]) < t_max,) if rays.any_hit else pure
        for a, b in zip(got if not rays.any_hit else (got,), expected):
            assert np.array_equal(np.asarray(a), np.asarray(b)), (name, kind)
        print(name, kind, "same")
"""


@pytest.mark.slow
def test_hits_traced_in_the_users_jit_on_three_devices_are_the_traversals(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "XLA_", "GI_ORACLE_DEVICES"))}
    env.update(XLA_FLAGS=f"{runtime.DEVICE_FLAG}=3", GI_ORACLE_CACHE=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", IN_JIT_ON_DEVICES], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("same") == 6
