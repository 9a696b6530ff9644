"""`gi-oracle scenes export`: a scene as another renderer reads it. Mitsuba 3 (the test extra) renders
the export of each bundled scene it can represent, and that image passes `grade --method path` as
it is; what it cannot represent is refused in one line (issue 33)."""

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
NO_FALLOFF = ["reflection", "refraction", "shadows", "whitted_1980"]  # point lights of falloff "none"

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


@pytest.mark.parametrize("name", NO_FALLOFF)
def test_a_light_mitsuba_cannot_represent_is_refused_in_one_line(tmp_path, capsys, name):
    assert main(["scenes", "export", name, "--to", "mitsuba", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "].falloff: 'none' has no Mitsuba equivalent" in err and "Traceback" not in err
    assert not list(tmp_path.glob("*.xml"))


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
