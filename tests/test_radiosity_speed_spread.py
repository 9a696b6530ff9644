"""Radiosity's kernels spread over the local devices (`execution.spread`): the form-factor matrix
is the same, bit for bit, on one host device or several, whether JAX dispatches CPU work
asynchronously (one program mapped over the devices) or in the calling thread (a thread per
device). Each configuration needs a fresh process: the device count and the dispatch are fixed
when JAX's CPU client starts."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

SCRIPT = """
import os, sys
devices, mode, out, tests = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
import jax
if mode == "inline":
    jax.config.update("jax_cpu_enable_async_dispatch", False)
sys.path.insert(0, tests)
import numpy as np
from builders import load, small_cornell
from gi_oracle import runtime; runtime.configure()
from gi_oracle.reference import radiosity as R
from gi_oracle.reference.meshing import mesh_scene
assert jax.local_device_count() == devices
loaded = load(small_cornell())
mesh = mesh_scene(loaded, 0.2)
sources = np.zeros(mesh.num_patches, bool)
sources[-1] = True
F, rays = R.form_factors(mesh, loaded.scene, rays=4, source_rays=16, sources=sources, tile=32)
np.save(out, F)
"""


def _matrix(tmp_path, devices, mode):
    out = tmp_path / f"F_{devices}_{mode}.npy"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    subprocess.run([sys.executable, "-c", SCRIPT, str(devices), mode, str(out), str(Path(__file__).parent)],
                   check=True, env=env, timeout=600)
    return np.load(out)


def test_form_factors_do_not_depend_on_devices_or_dispatch(tmp_path):
    one = _matrix(tmp_path, 1, "async")
    assert np.count_nonzero(one) > 0 and np.all(np.isfinite(one))
    for devices, mode in ((2, "async"), (2, "inline"), (3, "inline")):
        np.testing.assert_array_equal(_matrix(tmp_path, devices, mode), one, err_msg=f"{devices} devices, {mode}")
