"""Hostile scene files for `render` (issue 18, items 10 and 11): only regular files, sizes and
counts bounded before reading, a memory budget refused clearly, a warning with an estimate before a
long render, degenerate cameras and overflowing radiance refused instead of a black or broken image."""

import argparse
import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest

from gi_oracle.cli import errors, render as cmd_render
from gi_oracle.scenes import loader
from gi_oracle.scenes.loader import SceneError, load_scene, scene_from_dict

from builders import small_cornell


def render_cli(*argv):
    parser = argparse.ArgumentParser()
    cmd_render.add_arguments(parser)
    try:
        return cmd_render.run(parser.parse_args([str(a) for a in argv]))
    except Exception as e:
        code = errors.exit_code(e)
        if code is None:
            raise
        return code


def write_scene(folder, data, name="scene.json"):
    path = folder / name
    path.write_text(json.dumps(data))
    return path


# --- Only regular files, read no further than a cap ----------------------------------------------

LOAD_IN_A_BOX = ("import resource, sys\nresource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))\n"
                 "from gi_oracle.scenes.loader import load_scene, SceneError\n"
                 "try:\n    load_scene(sys.argv[1])\nexcept SceneError as e:\n    print('REFUSED', e)\n")


@pytest.mark.parametrize("kind", ["device", "fifo"])
def test_a_device_or_fifo_scene_is_refused_unread(tmp_path, kind):
    """In a child under a 2 GiB address space and a time limit: /dev/zero read whole eats memory
    without end, and a FIFO blocks its open until a writer comes."""
    path = "/dev/zero"
    if kind == "fifo":
        path = tmp_path / "scene.json"
        os.mkfifo(path)
    try:
        out = subprocess.run([sys.executable, "-c", LOAD_IN_A_BOX, str(path)], capture_output=True, text=True,
                             timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"loading {path} blocked")
    assert out.stdout.startswith("REFUSED") and ("a device" if kind == "device" else "a FIFO") in out.stdout, \
        out.stderr[-1000:]


def test_a_scene_file_over_the_size_cap_is_refused_before_parsing(tmp_path):
    path = tmp_path / "big.json"
    with open(path, "wb") as f:
        f.truncate(loader.MAX_SCENE_BYTES + 1)  # sparse: costs no disk
    with pytest.raises(SceneError, match="MiB a scene file may have"):
        load_scene(path)


# --- Counts against a memory budget, before the work -------------------------------------------

def spheres_scene(n, width=16, height=16):
    data = small_cornell(width, height)
    rng = np.random.default_rng(0)
    data["shapes"] += [{"type": "sphere", "center": rng.uniform(0.1, 0.9, 3).round(4).tolist(), "radius": 0.01,
                        "material": "white"} for _ in range(n)]
    return data


def test_a_scene_over_the_memory_budget_is_refused_from_its_counts(tmp_path):
    path = write_scene(tmp_path, spheres_scene(20_000))
    with pytest.raises(SceneError, match=r"20000 spheres needs about 1\.\d GiB, more than the memory budget of 1 GiB"):
        load_scene(path, memory_budget=1 << 30)
    assert loader.memory_estimate(loader.scene_size(json.loads(path.read_text()))) < 2 << 30  # 2 GiB would do
    assert load_scene(write_scene(tmp_path, spheres_scene(20), "few.json"), memory_budget=1 << 30).spheres
    assert render_cli(path, "-o", tmp_path / "x.exr", "--memory-budget", 1, "--no-progress") == 2
    assert render_cli(path, "-o", tmp_path / "x.exr", "--memory-budget", 0) == 2  # not a budget
    film = write_scene(tmp_path, small_cornell(16384, 16384), "film.json")
    with pytest.raises(SceneError, match=r"268435456 pixels.*needs about \d+\.\d GiB, more than the memory budget of 8 GiB"):
        load_scene(film)  # the default budget


def test_a_ply_over_the_budget_is_refused_from_its_header(tmp_path):
    """10⁶ triangles honestly stored (13 MB): refused from the header's count, before the body is read."""
    n = 1_000_000
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {n}\nproperty list uchar int vertex_indices\nend_header\n")
    body = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes() + (struct.pack("<B3i", 3, 0, 1, 2) * n)
    (tmp_path / "big.ply").write_bytes(header.encode() + body)
    data = small_cornell(16, 16)
    data["shapes"].append({"type": "mesh", "file": "big.ply", "material": "white"})
    path = write_scene(tmp_path, data)
    with pytest.raises(SceneError, match=r"shapes\[\d+\]\.file: big\.ply: the header claims 1000000 faces, more than"):
        load_scene(path, memory_budget=1 << 30)


def test_a_long_render_is_announced_with_an_estimate(tmp_path, monkeypatch, capsys):
    """A 1024² path render at 1024 spp: the warning, with the estimate, comes before any work (the
    renderer is replaced by one that records that it was called)."""
    import gi_oracle.reference.render as reference_render

    calls = []

    def fake_render(*a, **k):
        calls.append(capsys.readouterr().err)
        raise SceneError("stopped before rendering")

    monkeypatch.setattr(reference_render, "render", fake_render)
    path = write_scene(tmp_path, small_cornell(1024, 1024))
    assert render_cli(path, "-o", tmp_path / "x.exr", "--method", "path", "--spp", 1024) == 2
    assert len(calls) == 1 and "warning: this render will take about" in calls[0] and "hours" in calls[0]
    small = load_scene(write_scene(tmp_path, small_cornell(16, 16), "small.json"))
    assert cmd_render.time_estimate(small, "path", 16) < 1  # a small render says nothing
    assert cmd_render.warn_if_slow(small, "path", 16) < cmd_render.SLOW_SECONDS
    assert "warning" not in capsys.readouterr().err


# --- Degenerate cameras, overflowing radiance, meshes that are link loops ------------------------

@pytest.mark.parametrize("camera", [{"focal_length": 1e-38, "film_size": 36.0}, {"focal_length": 1e30, "film_size": 1e-9},
                                    {"fov_y_deg": 179.9999}])
def test_a_degenerate_camera_is_refused(camera):
    data = small_cornell(16, 16)
    data["camera"].pop("fov_y_deg", None)
    data["camera"].update(camera)
    with pytest.raises(SceneError, match="degenerate camera"):
        scene_from_dict(data)


@pytest.mark.parametrize("where", ["emission", "intensity"])
def test_radiance_beyond_what_float32_estimates_hold_is_refused(where):
    data = small_cornell(16, 16, point_light=True)
    if where == "emission":
        next(m for m in data["materials"].values() if "emission" in m)["emission"] = 3e38
    else:
        data["lights"][0]["intensity"] = [3e38, 0, 0]
    with pytest.raises(SceneError, match=r"beyond the 1e\+12 the oracle renders"):
        scene_from_dict(data)


def test_render_by_path_of_emission_3e38_is_exit_2_not_an_internal_error(tmp_path):
    data = small_cornell(8, 8)
    next(m for m in data["materials"].values() if "emission" in m)["emission"] = 3e38
    assert render_cli(write_scene(tmp_path, data), "-o", tmp_path / "x.exr", "--method", "path", "--spp", 2,
                      "--no-progress") == 2
    assert not (tmp_path / "x.exr").exists()


def test_a_mesh_that_is_a_link_to_itself_is_refused(tmp_path):
    os.symlink("loop.obj", tmp_path / "loop.obj")
    data = small_cornell(16, 16)
    data["shapes"].append({"type": "mesh", "file": "loop.obj", "material": "white"})
    with pytest.raises(SceneError, match=r"loop\.obj.*symbolic link loop"):
        load_scene(write_scene(tmp_path, data))


def test_a_mesh_that_is_a_fifo_is_refused_unread(tmp_path):
    os.mkfifo(tmp_path / "m.obj")
    data = small_cornell(16, 16)
    data["shapes"].append({"type": "mesh", "file": "m.obj", "material": "white"})
    with pytest.raises(SceneError, match="m.obj"):
        load_scene(write_scene(tmp_path, data))
