"""gi_oracle.runtime.configure(), the one call that switches the runtime on: without it the oracle
runs as JAX was set up (plain jit, one device, no program kept in the user's cache), and its images
are the oracle's all the same."""

import os
import subprocess
import sys

import numpy as np

from gi_oracle import runtime

RENDER = """
import os, sys
if sys.argv[1] == "configure":
    from gi_oracle import runtime
    runtime.configure()
import jax
import numpy as np
from gi_oracle.reference.render import render
from gi_oracle.scenes import load_scene
image = render(load_scene("cornell_spheres", 24, 16), "whitted", progress=False).rgb
np.save(sys.argv[2], np.asarray(image))
print(jax.local_device_count(), os.environ.get("XLA_FLAGS"), jax.config.jax_compilation_cache_dir)
"""


def _render(mode, out, cache):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "XLA_", "GI_ORACLE_DEVICES"))}
    env["GI_ORACLE_CACHE"] = str(cache)
    done = subprocess.run([sys.executable, "-c", RENDER, mode, str(out)], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.split()


def test_without_configure_the_oracle_runs_on_jax_defaults_and_draws_the_same_image(tmp_path):
    cache = tmp_path / "cache"
    plain = _render("plain", tmp_path / "plain.npy", cache)
    assert plain == ["1", "None", "None"]  # one device, the user's XLA_FLAGS untouched, no compilation cache
    assert not (cache / "programs").exists() and not (cache / "jax").exists()  # no program kept: plain jax.jit
    configured = _render("configure", tmp_path / "configured.npy", cache)
    assert configured[0] == str(runtime.cores())
    assert configured[-1] == str(cache / "jax")
    assert list((cache / "programs").glob("whitted-*.jaxexport"))  # the tile program kept across processes
    a, b = np.load(tmp_path / "plain.npy"), np.load(tmp_path / "configured.npy")
    assert a.shape == b.shape == (16, 24, 3)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)  # another vector width: float rounding at most
