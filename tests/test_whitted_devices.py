"""Whitted on several devices: one program mapped over them (reference.execution.trees.trace_image),
the same image as one device, bit for bit, also where a share's trees overflow and that share is
traced again on its own device with more room."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from gi_oracle.reference.execution import trees
from gi_oracle.reference.render import render
from gi_oracle.scenes import load_scene

SCENE, W, H = "refraction", 48, 36
TILE = 512  # pixels per device and call in both processes: one program shape (images of at least
# 2 × TILE_PIXELS pixels get it by themselves; a smaller image's tile is its size over the devices)

RENDER = """
import json, sys
import jax
jax.config.update("jax_cpu_enable_async_dispatch", False)  # as the command line runs it
import numpy as np
from gi_oracle import runtime; runtime.configure()
from gi_oracle.reference.execution import trees
from gi_oracle.reference.render import render
from gi_oracle.scenes import load_scene
scene, w, h, tile, small, out = json.loads(sys.argv[1])
trees.TILE_PIXELS = tile
if small:  # room for one node per pixel: every share overflows and grows
    trees.CAPACITY_PER_PIXEL, trees.MIN_CAPACITY = 1, 64
r = render(load_scene(scene, w, h), "whitted", progress=False)
np.savez(out, rgb=r.rgb, devices=len(jax.local_devices()))
"""


def _on_two_devices(tmp_path, small):
    out = tmp_path / f"two-{small}.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    done = subprocess.run([sys.executable, "-c", RENDER, json.dumps([SCENE, W, H, TILE, small, str(out)])], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    z = np.load(out)
    assert int(z["devices"]) == 2
    return z["rgb"]


@pytest.mark.slow
def test_two_devices_trace_the_image_of_one(tmp_path, monkeypatch):
    monkeypatch.setattr(trees, "TILE_PIXELS", TILE)
    one = render(load_scene(SCENE, W, H), "whitted", progress=False).rgb
    assert one.max() > 0
    np.testing.assert_array_equal(_on_two_devices(tmp_path, small=False), one)


@pytest.mark.slow
def test_overflowing_shares_grow_on_their_own_device(tmp_path, monkeypatch):
    """Every share overflows its first capacity: traced again on its device with more room, the
    image is the one-device image traced at the same capacities."""
    monkeypatch.setattr(trees, "TILE_PIXELS", TILE)
    monkeypatch.setattr(trees, "CAPACITY_PER_PIXEL", 1)
    monkeypatch.setattr(trees, "MIN_CAPACITY", 64)
    one = render(load_scene(SCENE, W, H), "whitted", progress=False).rgb
    two = _on_two_devices(tmp_path, small=True)
    # capacities are powers of two grown alike, but a share's own growth may differ from the
    # whole image's on one device: programs of another shape, the same values up to rounding
    np.testing.assert_allclose(two, one, rtol=1e-5, atol=1e-6)
