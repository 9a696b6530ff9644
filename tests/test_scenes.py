"""The scene format (docs/scene_format.md): schema, loader errors, meshes, spectra, bundled scenes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gi_oracle.scenes import SceneError, bundled_scenes, load_scene, scene_from_dict
from gi_oracle.scenes import bundled, spectra

# the Cornell box as Cornell University published it, transcribed: shipped with the package (scenes/data/)
SHARED = Path(bundled.__file__).parent / "data" / "cornell_box.md"


def minimal(**overrides):
    scene = {
        "format": "gi-oracle-scene", "version": 1,
        "camera": {"position": [0, 0, -5], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 40,
                   "width": 8, "height": 6},
        "materials": {"grey": {"kd": [0.5, 0.5, 0.5]}},
        "shapes": [{"type": "sphere", "center": [0, 0, 0], "radius": 1, "material": "grey"}],
        "lights": [{"type": "point", "position": [0, 5, -5], "intensity": [1, 1, 1], "falloff": "none"}],
    }
    scene.update(overrides)
    return scene


def test_every_bundled_scene_loads_and_has_a_description():
    scenes = bundled_scenes()
    assert {"cornell_box", "whitted_1980", "cornell_spheres", "shadows", "reflection", "refraction"} <= set(scenes)
    for name, description in scenes.items():
        loaded = load_scene(name)
        assert description, name
        assert loaded.width > 0 and loaded.height > 0


def test_cornell_box_json_is_the_published_data():
    md = SHARED.read_text()
    for name, scene in bundled.all_scenes(md).items():
        shipped = json.loads((Path(bundled.__file__).parent / f"{name}.json").read_text())
        assert shipped == json.loads(bundled.dumps(scene)), f"{name}.json is stale: run python -m gi_oracle.scenes.bundled"
    box = load_scene("cornell_box")
    # 5 walls + 10 block faces + the light, each split in two triangles
    assert box.scene.tri_v0.shape == (32, 3)
    assert int(box.scene.emitters.count) == 2
    # the light quad: 130 × 105 mm, 0.5 mm below the ceiling, facing down
    light = [p for p in box.polygons if box.material_names[p.material] == "light"][0]
    assert np.allclose(light.vertices[:, 1], 548.8 - 0.5)
    n = np.cross(light.vertices[1] - light.vertices[0], light.vertices[2] - light.vertices[0])
    assert n[1] < 0 and np.isclose(np.linalg.norm(n), 130 * 105)
    # every wall's front side faces into the box
    centre = np.array([278.0, 274.4, 279.6])
    for p in box.polygons:
        if box.material_names[p.material] in ("red", "green") or p.shape < 3:
            n = np.cross(p.vertices[1] - p.vertices[0], p.vertices[2] - p.vertices[0])
            assert np.dot(n, centre - p.vertices[0]) > 0
    # vertical field of view 2·atan(12.5/35) = 39.3076°
    assert np.isclose(np.degrees(2 * np.arctan(box.scene.camera.tan_half_fov[1])), 39.3076, atol=1e-4)


def test_white_reflector_is_exactly_white_and_spectra_are_linear_rgb():
    assert np.allclose(spectra.reflectance_to_rgb([400, 700], [1.0, 1.0]), 1.0, atol=1e-12)
    half = spectra.reflectance_to_rgb([400, 700], [0.5, 0.5])
    assert np.allclose(half, 0.5, atol=1e-12)
    # a flat radiance spectrum of 1 has luminance Y = 1
    rgb = spectra.radiance_to_rgb([360, 830], [1.0, 1.0])
    assert np.isclose(rgb @ np.array([0.2126, 0.7152, 0.0722]), 1.0, atol=2e-3)
    # the Cornell red wall reflects red most
    box = load_scene("cornell_box")
    red = box.scene.materials.albedo[box.material_names.index("red")]
    assert red[0] > 5 * red[1] and red[0] > 5 * red[2]


@pytest.mark.parametrize("mutate, field", [
    (lambda s: s.pop("camera"), "camera"),
    (lambda s: s["camera"].pop("width"), "width"),
    (lambda s: s["camera"].update(width="wide"), "camera.width"),
    (lambda s: s["shapes"][0].update(material="gren"), "shapes[0].material"),
    (lambda s: s["shapes"][0].pop("radius"), "shapes[0]"),
    (lambda s: s["shapes"][0].update(radius=-1), "shapes[0]"),
    (lambda s: s.update(format="pbrt"), "format"),
    (lambda s: s.update(version=2), "version"),
    (lambda s: s["materials"]["grey"].update(kd={"wavelengths": [400, 500], "values": [1]}), "materials.grey.kd"),
    (lambda s: s["lights"][0].update(falloff="cubic"), "lights[0]"),
    (lambda s: s["camera"].update(up=[0, 0, 1], look_at=[0, 0, 5]), "camera.up"),
])
def test_a_bad_field_is_named(mutate, field):
    scene = minimal()
    mutate(scene)
    with pytest.raises(SceneError) as e:
        scene_from_dict(scene, Path("bad.json"))
    assert str(e.value).startswith("bad.json: ")
    assert field in str(e.value)


def test_quads_must_be_planar(tmp_path):
    scene = minimal(shapes=[{"type": "quad", "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0.5], [0, 1, 0]],
                             "material": "grey"}])
    with pytest.raises(SceneError, match="coplanar"):
        scene_from_dict(scene, Path("q.json"))


def test_meshes_load_relative_to_the_scene_and_never_outside(tmp_path):
    (tmp_path / "tet.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    ply = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
           "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    (tmp_path / "quad.ply").write_text(ply)
    scene = minimal(shapes=[{"type": "mesh", "file": "tet.obj", "material": "grey"},
                            {"type": "mesh", "file": "quad.ply", "material": "grey"}])
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    loaded = load_scene(path)
    assert loaded.scene.tri_v0.shape == (4 + 2, 3)
    assert len(loaded.polygons) == 6
    for outside in ("../tet.obj", "/etc/passwd", "sub/../../x.obj"):
        scene["shapes"] = [{"type": "mesh", "file": outside, "material": "grey"}]
        path.write_text(json.dumps(scene))
        with pytest.raises(SceneError, match="outside the scene's folder"):
            load_scene(path)


def test_epsilon_is_scaled_by_the_scene_diagonal():
    loaded = scene_from_dict(minimal())
    # the unit sphere's bounding box has diagonal 2√3
    assert np.isclose(float(loaded.scene.epsilon), 1e-4 * 2 * np.sqrt(3))


def test_material_resolution_follows_the_contract():
    mats = {"a": {"albedo": [0.2, 0.3, 0.4]}, "m": {"kr": [0.9, 0.9, 0.9], "kd": [0.1, 0.1, 0.1]},
            "g": {"kt": [0.9, 0.9, 0.9], "ior": 1.5}, "e": {"emission": [5, 5, 5]}}
    loaded = scene_from_dict(minimal(materials=mats, shapes=[
        {"type": "sphere", "center": [0, 0, 0], "radius": 1, "material": k} for k in mats]))
    m = loaded.scene.materials
    a, mi, g, e = (loaded.material_names.index(k) for k in "amge")
    assert np.allclose(m.ka[a], [0.2, 0.3, 0.4]) and np.allclose(m.kd[a], [0.2, 0.3, 0.4])
    assert np.allclose(m.albedo[mi], 0.1) and np.allclose(m.mirror[mi], 0.9)  # kd read as albedo, kr as mirror
    assert m.dielectric[g] and not m.dielectric[mi] and np.allclose(m.mirror[g], 0)
    assert np.allclose(m.emission[e], 5) and np.allclose(m.albedo[e], 0)  # an emitter's albedo defaults to 0


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "gi_oracle", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_rejects_a_bad_scene_with_exit_2_and_one_line(tmp_path):
    scene = minimal()
    scene["camera"].pop("up")
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(scene))
    r = run_cli("render", str(path), "-o", str(tmp_path / "x.png"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "broken.json" in lines[0] and "up" in lines[0]
    assert "Traceback" not in r.stderr
    path.write_text("{not json")
    r = run_cli("render", str(path), "-o", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "not valid JSON" in r.stderr and "line 1" in r.stderr
    r = run_cli("render", "no_such_scene", "-o", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "cornell_box" in r.stderr
    r = run_cli("render", "shadows", "-o", str(tmp_path / "x.tiff"))
    assert r.returncode == 2 and "format" in r.stderr


def test_cli_lists_the_bundled_scenes():
    r = run_cli("scenes")
    assert r.returncode == 0
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert names == sorted(bundled_scenes())


# -- what Python's JSON reader lets through: each is exit 2, naming the file and the field -------

def cli_main(argv, capsys):
    """`gi-oracle ARGV` in this process: (exit code, the one line of stderr)."""
    from gi_oracle.cli import main

    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return code, err


def _ply(vertex_props="xyz", vertices=3, faces=1, body="0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", count="uchar"):
    props = "".join(f"property float {a}\n" for a in vertex_props)
    return (f"ply\nformat ascii 1.0\nelement vertex {vertices}\n{props}element face {faces}\n"
            f"property list {count} int vertex_indices\nend_header\n{body}")


BAD_FILES = {
    # name: (scene text or bytes, {mesh file: content}, what the message must hold)
    "nan_fov": (json.dumps(minimal()).replace('"fov_y_deg": 40', '"fov_y_deg": NaN'), {}, "camera.fov_y_deg: NaN"),
    "infinite_position": (json.dumps(minimal()).replace('"position": [0, 0, -5]', '"position": [0, Infinity, -5]'),
                          {}, "camera.position[1]: Infinity"),
    "minus_infinite_intensity": (json.dumps(minimal()).replace('"intensity": [1, 1, 1]', '"intensity": [1, 1, -Infinity]'),
                                 {}, "lights[0].intensity[2]: -Infinity"),
    "overflowing_number": (json.dumps(minimal()).replace('"intensity": [1, 1, 1]', '"intensity": [1e999, 1, 1]'),
                           {}, "lights[0].intensity[0]: 1e999"),
    "beyond_float32": (json.dumps(minimal()).replace('"radius": 1', '"radius": 1e300'), {}, "shapes[0].radius"),
    "duplicate_material": (json.dumps(minimal()).replace('"materials": {', '"materials": {"grey": {"kd": 1}, '), {},
                           "materials.grey: the key 'grey' is given twice"),
    "nested_1e5_deep": ('{"format": "gi-oracle-scene", "x": ' + "[" * 100_000 + "]" * 100_000 + "}", {}, "nested too deeply"),
    "nested_100_deep": (json.dumps(minimal())[:-1] + ', "extra": ' + "[" * 100 + "]" * 100 + "}", {}, "extra[0]"),
    "latin1": (json.dumps(minimal(name="café")).encode("latin-1").replace(b"\\u00e9", b"\xe9"), {}, "not UTF-8"),
    "ply_without_y": (None, {"m.ply": _ply("xz", body="0 0\n1 0\n0 1\n3 0 1 2\n")}, "no property 'y'"),
    "ply_claims_1e9_vertices": (None, {"m.ply": _ply(vertices=10 ** 9)}, "claims 1000000000 vertex"),
    "ply_huge_list_count": (None, {"m.ply": _ply(body="0 0 0\n1 0 0\n0 1 0\n2000000000 0 1 2\n", count="uint")},
                            "list count of 2000000000"),
    "ply_truncated": (None, {"m.ply": _ply(body="0 0 0\n1 0 0\n")}, "more than the file's"),
    "ply_unknown_type": (None, {"m.ply": _ply().replace("float x", "real x")}, "unknown PLY property type 'real'"),
    "obj_short_vertex": (None, {"m.obj": "v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"}, "line 1"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_file_python_would_read_is_exit_2_naming_file_and_field(case, tmp_path, capsys):
    text, meshes, message = BAD_FILES[case]
    for name, content in meshes.items():
        (tmp_path / name).write_text(content)
    assert_field = ""
    if text is None:
        (mesh,) = meshes
        text = json.dumps(minimal(shapes=[{"type": "mesh", "file": mesh, "material": "grey"}]))
        assert_field = f"shapes[0].file: {mesh}: "
    path = tmp_path / f"{case}.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    code, err = cli_main(["render", str(path), "-o", str(tmp_path / "x.exr")], capsys)
    assert code == 2
    assert f"{case}.json" in err and message in err and assert_field in err, err
    assert "internal error" not in err


def test_a_ply_claiming_1e9_vertices_is_refused_before_it_is_read(tmp_path, monkeypatch):
    from gi_oracle.scenes import meshes

    (tmp_path / "m.ply").write_text(_ply(vertices=10 ** 9))
    rows = []
    monkeypatch.setattr(meshes, "_ply_row", lambda *a: rows.append(a))
    with pytest.raises(meshes.MeshError, match="more than the file's"):
        meshes.load_mesh(tmp_path / "m.ply")
    assert rows == []  # not one vertex was read


def test_utf8_with_or_without_a_byte_order_mark_loads(tmp_path):
    text = json.dumps(minimal(name="café"), ensure_ascii=False)
    for name, data in (("plain.json", text.encode()), ("bom.json", b"\xef\xbb\xbf" + text.encode())):
        (tmp_path / name).write_bytes(data)
        assert load_scene(tmp_path / name).name == "café"


@pytest.mark.parametrize("command", ["render", "tree"])
@pytest.mark.parametrize("option, value", [("--width", 0), ("--width", 16385), ("--height", 100000)])
def test_image_size_options_have_the_schema_bounds(command, option, value, tmp_path, capsys):
    other = "--height" if option == "--width" else "--width"
    argv = [command, "shadows", option, str(value), other, "10"]
    argv += ["-o", str(tmp_path / "x.exr")] if command == "render" else ["--pixel", "0", "0", "--json", str(tmp_path / "t.json")]
    code, err = cli_main(argv, capsys)
    assert code == 2 and f"{option} must be an integer from 1 to 16384, not {value}" in err


def test_an_image_size_override_outside_the_schema_is_a_scene_error():
    with pytest.raises(SceneError, match="camera.width"):
        scene_from_dict(minimal(), Path("big.json"), width=20000, height=10)


def test_a_scene_that_passed_the_schema_is_not_checked_again_and_a_changed_one_is(tmp_path, monkeypatch):
    from gi_oracle.scenes import loader

    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "cache"))
    calls = []
    import jsonschema

    real = jsonschema.Draft202012Validator
    monkeypatch.setattr(jsonschema, "Draft202012Validator", lambda *a, **k: calls.append(1) or real(*a, **k))
    scene_from_dict(minimal(), Path("a.json"))
    assert len(calls) == 1 and len(list((tmp_path / "cache" / "validated").iterdir())) == 1
    scene_from_dict(minimal(), Path("b.json"))  # the same content: its verdict is kept
    assert len(calls) == 1
    scene_from_dict(minimal(ambient=[0.1, 0.1, 0.1]), Path("c.json"))  # another content: checked
    assert len(calls) == 2
    bad = minimal()
    bad["shapes"][0]["radius"] = -1
    for _ in range(2):  # a failure is never recorded: every load of it fails, naming the field
        with pytest.raises(SceneError, match="shapes\\[0\\]"):
            scene_from_dict(bad, Path("bad.json"))
    assert len(calls) == 4 and len(list((tmp_path / "cache" / "validated").iterdir())) == 2
    # a verdict is keyed by the checks too: a changed schema is checked afresh
    read_schema = loader.schema.__wrapped__  # the file itself, past the cache
    monkeypatch.setattr(loader, "schema", lambda: {**read_schema(), "description": "changed"})
    scene_from_dict(minimal(), Path("a.json"))
    assert len(calls) == 5


def test_a_loaded_scenes_arrays_are_read_only():
    # what the oracle places on its devices is never changed under it (gi_oracle.runtime.rays._placed_scene)
    scene = load_scene("cornell_box").scene
    leaves = [x for x in __import__("jax").tree_util.tree_leaves(scene) if isinstance(x, np.ndarray)]
    assert len(leaves) > 30 and not any(x.flags.writeable for x in leaves)
    with pytest.raises(ValueError):
        scene.tri_v0[0, 0] = 1.0


def test_a_kits_baked_verdict_is_the_one_a_load_under_its_cache_finds(tmp_path, monkeypatch):
    from gi_oracle.scenes import loader

    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(minimal()))
    verdict = loader.keep_schema_verdict(scene, tmp_path / "kit-cache")
    assert verdict.parent == tmp_path / "kit-cache" / "validated" and verdict.is_file()
    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "kit-cache"))
    import jsonschema

    monkeypatch.setattr(jsonschema, "Draft202012Validator", lambda *a, **k: pytest.fail("checked again"))
    load_scene(scene)
    assert sorted((tmp_path / "kit-cache").rglob("*")) == [verdict.parent, verdict]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(minimal(format="pbrt")))
    with pytest.raises(SceneError, match="format"):  # a failing scene is refused, nothing kept
        loader.keep_schema_verdict(bad, tmp_path / "other-cache")
    assert not (tmp_path / "other-cache").exists()
