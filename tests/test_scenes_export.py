"""`gi-oracle scenes export`: a scene as another renderer reads it. Mitsuba 3 (the test extra) renders
the export of each bundled scene, and that image passes `grade --method path` as it is (issue 33)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from gi_oracle.cli import main
from gi_oracle.images import write_image
from gi_oracle.scenes import load_scene
from gi_oracle.scenes.loader import resolve_scene_path

W, H = 64, 48

# the image goes out through NumPy: Mitsuba 3.9.1's own EXR writer deadlocks in a process allowed one
# core (`taskset 1`, OpenEXR's thread pool waits on itself), as a pinned test worker may be
RENDER = """
import sys
import numpy as np
import mitsuba as mi
mi.set_variant("scalar_rgb")
np.save(sys.argv[2], np.array(mi.render(mi.load_file(sys.argv[1]))))
"""


def _mitsuba(xml, out):
    """Mitsuba's render of `xml` in a process of its own, saved as a NumPy array."""
    return subprocess.run([sys.executable, "-c", RENDER, str(xml), str(out)], capture_output=True, text=True,
                          timeout=600)


def small(tmp_path, name):
    raw = json.loads(resolve_scene_path(name).read_text())
    raw["camera"].update(width=W, height=H)
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(raw))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cornell_box", "cornell_spheres"])
def test_mitsubas_render_of_the_export_passes_the_grade_as_it_is(tmp_path, monkeypatch, capsys, name):
    pytest.importorskip("mitsuba")
    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "cache"))
    scene = small(tmp_path, name)
    assert main(["scenes", "export", str(scene), "--to", "mitsuba", "-o", str(tmp_path / "mi"), "--spp", "256"]) == 0
    xml = next((tmp_path / "mi").glob("*.xml"))
    done = _mitsuba(xml, tmp_path / "mitsuba.npy")
    assert done.returncode == 0, done.stderr[-2000:]
    write_image(tmp_path / "mitsuba.exr", np.load(tmp_path / "mitsuba.npy")[..., :3])
    capsys.readouterr()
    code = main(["grade", "--image", str(tmp_path / "mitsuba.exr"), "--scene", str(scene), "--method", "path",
                 "--spp", "64"])
    out = capsys.readouterr().out
    assert code == 0 and "PASSED: 100/100" in out, out


# the scene's own render script registers the light that does not fall off (Mitsuba's falls off as 1/d²)
RENDER_WITH_PLUGIN = """
import runpy
import sys
import numpy as np
runpy.run_path(sys.argv[3])["register"]("scalar_rgb")
import mitsuba as mi
np.save(sys.argv[2], np.array(mi.render(mi.load_file(sys.argv[1]))))
"""


@pytest.mark.slow
@pytest.mark.parametrize("name, spp", [("reflection", 1024), ("refraction", 256), ("shadows", 256),
                                       ("whitted_1980", 256)])
def test_the_whitted_scenes_export_renders_in_mitsuba_with_its_light_and_passes(tmp_path, monkeypatch, capsys, name,
                                                                                spp):
    """Their point lights of falloff `none` are `point_nofalloff`, a plugin STEM_render.py registers;
    a mirror with a diffuse lobe is Mitsuba's blend of the two. (reflection: Mitsuba samples its
    constant background light, the oracle's path does not; its 256 spp are as noisy as 1.6 of ours.)"""
    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "cache"))
    scene = small(tmp_path, name)
    assert main(["scenes", "export", str(scene), "--to", "mitsuba", "-o", str(tmp_path / "mi"), "--spp", str(spp)]) == 0
    xml, plugin = next((tmp_path / "mi").glob("*.xml")), tmp_path / "mi" / f"{name}_render.py"
    assert plugin.is_file() and 'type="point_nofalloff"' in xml.read_text()
    done = subprocess.run([sys.executable, "-c", RENDER_WITH_PLUGIN, str(xml), str(tmp_path / "mitsuba.npy"),
                           str(plugin)], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    write_image(tmp_path / "mitsuba.exr", np.load(tmp_path / "mitsuba.npy")[..., :3])
    capsys.readouterr()
    code = main(["grade", "--image", str(tmp_path / "mitsuba.exr"), "--scene", str(scene), "--method", "path",
                 "--spp", "64", "--no-metrics"])
    out = capsys.readouterr().out
    assert code == 0 and "PASSED: 100/100" in out, out


def test_a_scene_with_inverse_square_lights_alone_needs_no_plugin(tmp_path):
    assert main(["scenes", "export", "cornell_spheres", "--to", "mitsuba", "-o", str(tmp_path)]) == 0
    assert not list(tmp_path.glob("*_render.py")) and 'type="point"' in next(tmp_path.glob("*.xml")).read_text()


def test_the_json_export_holds_the_geometry_the_oracle_uses(tmp_path):
    assert main(["scenes", "export", "cornell_spheres", "--to", "json", "-o", str(tmp_path)]) == 0
    d = json.loads(next(tmp_path.glob("*.json")).read_text())
    loaded = load_scene("cornell_spheres")
    assert len(d["polygons"]) == len(loaded.polygons) and len(d["spheres"]) == len(loaded.spheres)
    for exported, polygon in zip(d["polygons"], loaded.polygons):
        np.testing.assert_array_equal(np.array(exported["vertices"]), polygon.vertices)
        assert d["materials"][exported["material"]]["name"] == loaded.material_names[polygon.material]
    assert d["camera"]["position"] == [float(x) for x in loaded.scene.camera.position]


def test_the_obj_export_has_a_face_and_a_material_per_polygon(tmp_path):
    assert main(["scenes", "export", "cornell_box", "--to", "obj", "-o", str(tmp_path)]) == 0
    obj = next(tmp_path.glob("*.obj")).read_text().splitlines()
    mtl = next(tmp_path.glob("*.mtl")).read_text()
    loaded = load_scene("cornell_box")
    assert sum(line.startswith("f ") for line in obj) == len(loaded.polygons)
    assert sum(line.startswith("v ") for line in obj) == sum(len(p.vertices) for p in loaded.polygons)
    assert all(f"newmtl {name}" in mtl for name in loaded.material_names)


def test_scenes_show_counts_polygons_and_their_triangles(capsys):
    assert main(["scenes", "show", "cornell_box", "--json"]) == 0
    shapes = json.loads(capsys.readouterr().out)["shapes"]
    loaded = load_scene("cornell_box")
    assert shapes["polygons"] == len(loaded.polygons)
    assert shapes["triangles"] == sum(len(p.vertices) - 2 for p in loaded.polygons) > shapes["polygons"]
