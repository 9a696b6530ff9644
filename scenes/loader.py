"""Scene files (docs/scene_format.md) to the oracle's arrays.

`load_scene` reads a JSON file (or a bundled scene by name), checks it against the shipped JSON
Schema and against what a schema cannot say (materials that exist, meshes inside the scene's
folder, a film that has a size), and builds a `reference.scene.Scene` pytree of NumPy arrays.
Every problem is a `SceneError` naming the file and the field, e.g.
``cornell.json: shapes[3].material: no material named 'gren'``. What Python's JSON reader lets
through and JSON does not mean is refused too: NaN and ±Infinity (and numbers beyond float32's
range), a key given twice in one object, nesting deeper than MAX_NESTING, text that is not UTF-8.
"""

import functools
import json
import math
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gi_oracle import cache
from gi_oracle.reference import bvh as bvh_builder
from gi_oracle.reference.scene import (BVH, Camera, Emitters, Materials, PointLights, Scene)

from . import spectra
from .meshes import MeshError, load_mesh, read_regular_file

FORMAT = "gi-oracle-scene"
VERSION = 1
QUAD_PLANARITY_TOLERANCE = 0.01  # distance of the 4th vertex from the plane, relative to the quad's size
EPSILON_SCALE = 1e-4  # ε = 1e-4 × the diagonal of the scene's bounding box (docs/conventions.md §Epsilon)
MAX_NESTING = 64  # arrays and objects inside each other; a scene needs about 5
MAX_NUMBER = float(np.finfo(np.float32).max)  # the oracle renders in float32: a larger number is no number to it
MAX_DEPTH_LIMIT = 2 ** 31 - 1  # a max_depth above this is no limit in practice: no tree that deep fits in memory
MAX_INTEGER_DIGITS = 300
MAX_SCENE_BYTES = 32 << 20  # a scene file; 10⁵ spheres take 9 MB, and a large mesh belongs in a PLY file
MAX_RADIANCE = 1e12  # emission, intensity, background, ambient: the estimator squares them in float32 (≤ 3.4e38)
MAX_HALF_FOV_DEG = 89.5  # fov < 179° across either axis: at 180° the film is infinitely wide
MIN_TAN_HALF_FOV = 1e-6  # below this every pixel looks the same way in float32


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file and the field."""


class Polygon(NamedTuple):
    """A planar polygon of the scene file (a triangle, a quad, or one triangle of a mesh)."""

    vertices: np.ndarray  # (k, 3), counter-clockwise around the front (outward) normal
    material: int
    shape: int  # index into the file's `shapes`


class LoadedScene(NamedTuple):
    scene: Scene  # NumPy arrays (float64); `reference.scene.astype` makes JAX arrays
    width: int
    height: int
    max_depth: int  # ≥ 1, or −1 for no limit (docs/scene_format.md §max_depth)
    polygons: list
    spheres: list  # (center (3,), radius, material)
    material_names: list
    name: str
    description: str
    path: Path | None
    raw: dict


@functools.lru_cache(maxsize=1)
def schema():
    return json.loads(resources.files(__package__).joinpath("schema.json").read_text())


def bundled_scenes():
    """{name: description} of the scenes shipped with the package."""
    out = {}
    for entry in sorted(resources.files(__package__).iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".json") and entry.name != "schema.json":
            try:
                data = json.loads(entry.read_text())
            except ValueError:
                continue
            out[entry.name[:-5]] = data.get("description", "")
    return out


def resolve_scene_path(scene) -> Path:
    """A path as given, or the file of a bundled scene of that name."""
    path = Path(scene)
    if path.exists():
        return path
    name = str(scene)
    if "/" not in name and not name.endswith(".json"):
        bundled = resources.files(__package__).joinpath(name + ".json")
        if bundled.is_file():
            return Path(str(bundled))
    known = ", ".join(bundled_scenes())
    raise SceneError(f"{scene}: no such file, and no bundled scene of that name (bundled: {known})")


def load_scene(scene, width=None, height=None, memory_budget=None) -> LoadedScene:
    """Read, validate and convert a scene file; `width`/`height` override the camera's.
    memory_budget: bytes a render of it may take (default MEMORY_BUDGET; see `memory_estimate`):
    a scene over it is a SceneError, found from its counts before a mesh is read."""
    path = resolve_scene_path(scene)
    return scene_from_dict(parse_json(path), path, width=width, height=height, memory_budget=memory_budget)


# What a render holds in memory per item of the scene, in bytes, from peak RSS (`/usr/bin/time -f
# %M gi-oracle render ...`, programs cached): whitted 512² 386 MB and 1024² 413 MB (35 B a pixel,
# taken as 100: the image, its variance and the copies written); 2,000 spheres 80 MB more than none
# (40 kB each: a tile of rays is tested against every sphere); 10⁶ point lights 3.5 GB and a
# 10⁷-triangle PLY over 6 GB (issue 18's figures: 3.5 kB a light, over 600 B a triangle).
MEMORY_BUDGET = 8 << 30
BYTES_PER_PIXEL = 100
BYTES_PER_TRIANGLE = 1000
BYTES_PER_SPHERE = 40_000
BYTES_PER_LIGHT = 4_000
BASE_BYTES = 600 << 20  # JAX, XLA and the compiled programs: 468-574 MB for a small whitted or path render


class SceneSize(NamedTuple):
    """What a scene file asks for before it is built: pixels and the counts that cost memory."""

    pixels: int
    triangles: int  # triangles and quads (2 each); meshes counted as they are read
    spheres: int
    lights: int


def scene_size(data, width=None, height=None) -> SceneSize:
    """The SceneSize a parsed scene file asks for (its camera's film, or width × height), read
    without trusting it: what is not what the schema wants counts as nothing."""
    get = lambda d, k: d.get(k) if isinstance(d, dict) else None
    cam = get(data, "camera")
    w, h = width or get(cam, "width"), height or get(cam, "height")
    pixels = w * h if all(isinstance(v, int) and v > 0 for v in (w, h)) else 0
    shapes, lights = get(data, "shapes"), get(data, "lights")
    kinds = [get(shape, "type") for shape in shapes] if isinstance(shapes, list) else []
    return SceneSize(pixels, kinds.count("triangle") + 2 * kinds.count("quad"), kinds.count("sphere"),
                     len(lights) if isinstance(lights, list) else 0)


def memory_estimate(size: SceneSize) -> int:
    """Bytes a render of a scene of this size needs, by the per-item figures above."""
    return (BASE_BYTES + size.pixels * BYTES_PER_PIXEL + size.triangles * BYTES_PER_TRIANGLE
            + size.spheres * BYTES_PER_SPHERE + size.lights * BYTES_PER_LIGHT)


def _check_budget(b, size, budget):
    need = memory_estimate(size)
    if need > budget:
        parts = [f"{n} {what}" for n, what in ((size.pixels, "pixels"), (size.triangles, "triangles"),
                                               (size.spheres, "spheres"), (size.lights, "point lights")) if n]
        b.fail("(top level)", f"a render of {', '.join(parts)} needs about {need / 2 ** 30:.1f} GiB, more than "
                              f"the memory budget of {budget / 2 ** 30:g} GiB (render --memory-budget GIB raises it)")


class _NotANumber(str):
    """A JSON literal Python reads as a number but JSON does not: NaN, Infinity, 1e999."""


class _Duplicates(dict):
    """A JSON object in which a key appears twice (named after parsing, when its field is known)."""

    duplicate = None


def _object(pairs):
    obj = dict(pairs)
    if len(obj) == len(pairs):
        return obj
    seen = set()
    dup = _Duplicates(obj)
    dup.duplicate = next(k for k, _ in pairs if k in seen or seen.add(k))
    return dup


def _float(text):
    value = float(text)
    return value if math.isfinite(value) else _NotANumber(text)


def _int(text):
    return int(text) if len(text.lstrip("-")) <= MAX_INTEGER_DIGITS else _NotANumber(text)


def parse_json(path: Path):
    """The JSON value of a file, read strictly: UTF-8, no NaN/Infinity, no key twice (SceneError).
    Only a regular file of at most MAX_SCENE_BYTES is read (a FIFO, a device, /dev/zero: refused
    before a byte is read)."""
    raw = read_regular_file(path, MAX_SCENE_BYTES, "scene file", lambda message: SceneError(f"{path}: {message}"))
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise SceneError(f"{path}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); "
                         f"save the scene file as UTF-8") from None
    try:
        data = json.loads(text, parse_constant=_NotANumber, parse_float=_float, parse_int=_int,
                          object_pairs_hook=_object)
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}: not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}") from None
    except RecursionError:
        raise SceneError(f"{path}: (top level): nested too deeply (a scene needs about 5 levels of "
                         f"arrays and objects; at most {MAX_NESTING})") from None
    check_json_values(data, str(path))
    return data


def check_json_values(data, where="scene"):
    """SceneError for what a JSON Schema cannot see: a non-finite number (NaN, ±Infinity, or
    beyond float32's range), a key given twice in one object, nesting deeper than MAX_NESTING."""
    stack = [(data, (), 0)]
    while stack:
        value, field, depth = stack.pop()
        if depth > MAX_NESTING:
            raise SceneError(f"{where}: {_field(field[:4])}…: nested more than {MAX_NESTING} deep")
        if isinstance(value, _NotANumber):
            shown = value if len(value) <= 24 else f"{value[:12]}… (a number of {len(value)} digits)"
            raise SceneError(f"{where}: {_field(field)}: {shown} is not a finite number (JSON has no NaN or Infinity)")
        if isinstance(value, float) and not (math.isfinite(value) and abs(value) <= MAX_NUMBER):
            raise SceneError(f"{where}: {_field(field)}: {value!r} is not a finite number the oracle can "
                             f"hold (|x| ≤ {MAX_NUMBER:.4g})")
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_NUMBER:
            if field != ("max_depth",):
                raise SceneError(f"{where}: {_field(field)}: {value:.4g} is beyond float32's range (|x| ≤ {MAX_NUMBER:.4g})")
        if isinstance(value, dict):
            if isinstance(value, _Duplicates):
                raise SceneError(f"{where}: {_field(field + (value.duplicate,))}: the key {value.duplicate!r} "
                                 f"is given twice (JSON readers disagree on which one counts)")
            stack.extend((v, field + (k,), depth + 1) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, field + (k,), depth + 1) for k, v in enumerate(value))


def image_size_bounds():
    """(least, greatest) width and height a camera may have, as the schema says."""
    props = schema()["$defs"]["camera"]["properties"]
    return props["width"]["minimum"], props["width"]["maximum"]


def finite_max_depth(loaded, method="whitted") -> int:
    """The scene's max_depth for a method that traces a finite tree; −1 (no limit) is a SceneError."""
    if loaded.max_depth < 1:
        where = str(loaded.path) if loaded.path else "scene"
        raise SceneError(f"{where}: max_depth: −1 (no limit) is for path and distribution, which end paths by "
                         f"Russian roulette; {method} needs a finite depth: give max_depth ≥ 1")
    return loaded.max_depth


def _field(path_parts):
    out = ""
    for p in path_parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def validate(data, where="scene"):
    """Raise SceneError with the most specific schema violation, naming its field."""
    if not isinstance(data, dict):
        raise SceneError(f"{where}: a scene file is a JSON object, not {type(data).__name__}")
    if data.get("format") != FORMAT:
        raise SceneError(f"{where}: format: expected {FORMAT!r}, found {data.get('format')!r}")
    if data.get("version") != VERSION:
        raise SceneError(f"{where}: version: this gi-oracle reads version {VERSION}, found {data.get('version')!r}")
    check_json_values(data, where)
    passed = _schema_verdict(data)
    if passed is not None and passed.exists():
        return
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema())
    try:
        error = jsonschema.exceptions.best_match(validator.iter_errors(data))
    except RecursionError:
        raise SceneError(f"{where}: (top level): nested too deeply") from None
    if error is not None and list(error.absolute_path) == ["max_depth"]:
        raise SceneError(f"{where}: max_depth: must be an integer ≥ 1, or −1 for no limit, not {data['max_depth']!r}")
    if error is not None:
        raise SceneError(f"{where}: {_field(error.absolute_path)}: {error.message}")
    if passed is not None:
        try:
            _record_verdict(passed)
        except OSError:  # a cache that cannot be written: the next run validates again
            pass


def keep_schema_verdict(scene, cache) -> Path:
    """Check a scene file against the schema and record in `cache` (a $GI_ORACLE_CACHE folder) that
    it passed, so that a process using that cache does not check it again: an autograder kit bakes
    its scene's verdict beside its references, and grading then writes nothing to the kit's cache."""
    path = resolve_scene_path(scene)
    data = parse_json(path)
    validate(data, str(path))
    verdict = _schema_verdict(data, Path(cache))
    _record_verdict(verdict)
    return verdict


def _record_verdict(verdict: Path):
    if not cache.write(verdict, b""):
        raise OSError(f"{verdict}: the schema's verdict could not be kept")


VERDICTS = cache.Cache("validated", version=2)  # bumped when what a verdict file says changes


def _schema_verdict(data, root=None):
    """The file in the cache (`root`, else the user's) that says a scene of exactly this content
    passed the schema (None: no cache to use). The schema check is jsonschema's: importing it and
    walking a scene is slow, and was paid by every `render` and `grade` for a file that passed before. The
    name is a hash of the scene's JSON, the schema and this file's own source, so that a changed
    scene, schema or check is checked afresh; a scene that failed is never recorded."""
    try:
        scene = json.dumps(data, sort_keys=True, ensure_ascii=True)
    except (TypeError, ValueError, RecursionError):
        return None
    return VERDICTS.path(scene, json.dumps(schema(), sort_keys=True), _loader_source(),
                         folder=VERDICTS.folder(root), length=40)


@functools.lru_cache(maxsize=1)
def _loader_source() -> bytes:
    return Path(__file__).read_bytes()


class _Builder:
    def __init__(self, data, path):
        self.path = path
        self.where = str(path) if path else "scene"

    def fail(self, field, message):
        raise SceneError(f"{self.where}: {field}: {message}")

    def colour(self, value, field, kind):
        """RGB of a colour field: a triple, a grey number, or a spectrum (kind: reflectance|radiance)."""
        if isinstance(value, (int, float)):
            rgb = np.full(3, float(value))
        elif isinstance(value, dict):
            wl, vals = value["wavelengths"], value["values"]
            if len(wl) != len(vals):
                self.fail(field, f"a spectrum needs as many values ({len(vals)}) as wavelengths ({len(wl)})")
            convert = spectra.reflectance_to_rgb if kind == "reflectance" else spectra.radiance_to_rgb
            rgb = np.asarray(convert(wl, vals), np.float64)
        else:
            rgb = np.asarray(value, np.float64)
        if kind == "radiance" and not np.all(np.abs(rgb) <= MAX_RADIANCE):
            self.fail(field, f"{float(np.max(np.abs(rgb))):.4g} is beyond the {MAX_RADIANCE:.0e} the oracle renders "
                             f"(its Monte Carlo estimates and their variances must stay finite in float32): "
                             f"change the scene's units")
        return rgb


def _normalize(v):
    return v / np.linalg.norm(v)


def _camera(b, cam, width, height):
    position = np.asarray(cam["position"], np.float64)
    if "look_at" in cam:
        forward = np.asarray(cam["look_at"], np.float64) - position
    else:
        forward = np.asarray(cam["direction"], np.float64)
    if np.linalg.norm(forward) == 0:
        b.fail("camera.look_at", "the camera looks at its own position (zero direction)")
    forward = _normalize(forward)
    right = np.cross(forward, np.asarray(cam["up"], np.float64))
    if np.linalg.norm(right) < 1e-12:
        b.fail("camera.up", "is parallel to the viewing direction")
    right = _normalize(right)
    up = np.cross(right, forward)
    if "fov_y_deg" in cam:
        tan_y = math.tan(math.radians(cam["fov_y_deg"]) / 2)
    else:
        film = cam["film_size"]
        film_h = film[1] if isinstance(film, list) else film
        tan_y = (film_h / 2) / cam["focal_length"]
    tan_x = (width / height) * tan_y
    field = "camera.fov_y_deg" if "fov_y_deg" in cam else "camera.focal_length"
    limit = math.tan(math.radians(MAX_HALF_FOV_DEG))
    if not (math.isfinite(tan_x) and MIN_TAN_HALF_FOV <= min(tan_x, tan_y) and max(tan_x, tan_y) <= limit):
        fov = lambda t: 2 * math.degrees(math.atan(t)) if math.isfinite(t) else 180.0
        b.fail(field, f"a degenerate camera: the field of view is {fov(tan_x):.6g}° × {fov(tan_y):.6g}° "
                      f"(across × up); it must be below {2 * MAX_HALF_FOV_DEG:g}° and above "
                      f"{fov(MIN_TAN_HALF_FOV):.2g}° both ways, or the pixels' directions are degenerate")
    aperture = float(cam.get("aperture_radius", 0.0))
    if "focus_distance" in cam:
        focus = float(cam["focus_distance"])
    elif "look_at" in cam:
        focus = float(np.linalg.norm(np.asarray(cam["look_at"]) - position))
    elif aperture > 0:
        b.fail("camera.focus_distance", "is needed for a thin lens (aperture_radius > 0) without look_at")
    else:
        focus = 1.0
    shutter = np.asarray(cam.get("shutter", [0.0, 0.0]), np.float64)
    if shutter[1] < shutter[0]:
        b.fail("camera.shutter", f"closes ({shutter[1]}) before it opens ({shutter[0]})")
    return Camera(position, forward, right, up, np.array([tan_x, tan_y]), np.float64(aperture),
                  np.float64(focus), shutter)


def _materials(b, mats):
    names = list(mats)
    rows = {k: [] for k in Materials._fields}
    for name in names:
        m = mats[name]
        f = f"materials.{name}"
        col = lambda key, kind="reflectance", default=0.0: (
            b.colour(m[key], f"{f}.{key}", kind) if key in m else np.full(3, default))
        albedo_given = "albedo" in m
        albedo = col("albedo")
        no_ka_kd = "ka" not in m and "kd" not in m
        # docs/scene_format.md §Materials: whitted/distribution read an albedo-only material as ka = kd = albedo
        rows["ka"].append(albedo if no_ka_kd else col("ka"))
        rows["kd"].append(albedo if no_ka_kd else col("kd"))
        rows["ks"].append(col("ks"))
        rows["ns"].append(float(m.get("ns", 1.0)))
        rows["kr"].append(col("kr"))
        rows["kt"].append(col("kt"))
        rows["ior"].append(float(m.get("ior", 1.0)))
        rows["glossiness"].append(float(m.get("glossiness", 0.0)))
        # docs/scene_format.md §Materials: path/radiosity read kd as the albedo when there is none, kr without kt as a
        # mirror, kt with ior as a smooth dielectric
        rows["albedo"].append(albedo if albedo_given else col("kd"))
        rows["mirror"].append(col("kr") if ("kr" in m and "kt" not in m) else np.zeros(3))
        rows["dielectric"].append(bool("kt" in m and "ior" in m and np.any(col("kt") > 0)))
        rows["emission"].append(col("emission", "radiance"))
    arrays = {}
    for k, v in rows.items():
        dtype = bool if k == "dielectric" else np.float64
        arrays[k] = np.asarray(v, dtype)
    return names, Materials(**arrays)


def scene_from_dict(data, path=None, width=None, height=None, memory_budget=None) -> LoadedScene:
    """Build a LoadedScene from the parsed JSON of a scene file (`path` for messages and meshes);
    a scene whose counts need more than `memory_budget` bytes (default MEMORY_BUDGET) is refused."""
    b = _Builder(data, path)
    budget = MEMORY_BUDGET if memory_budget is None else memory_budget
    size = scene_size(data, width, height)
    _check_budget(b, size, budget)  # from the counts, before the schema's slower look at every shape
    validate(data, b.where)
    cam = data["camera"]
    least, greatest = image_size_bounds()
    for name, value in (("width", width), ("height", height)):
        if value is not None and not least <= value <= greatest:
            b.fail(f"camera.{name}", f"the {name} asked for, {value}, must be between {least} and {greatest}")
    width = int(width or cam["width"])
    height = int(height or cam["height"])
    names, materials = _materials(b, data["materials"])
    index = {n: k for k, n in enumerate(names)}

    tris, tri_mat, tri_vel = [], [], []
    spheres, polygons = [], []
    folder = path.parent.resolve() if path else Path.cwd().resolve()
    for s_idx, shape in enumerate(data["shapes"]):
        f = f"shapes[{s_idx}]"
        if shape["material"] not in index:
            b.fail(f"{f}.material", f"no material named {shape['material']!r} (materials: {', '.join(names)})")
        mat = index[shape["material"]]
        vel = np.asarray(shape.get("velocity", [0.0, 0.0, 0.0]), np.float64)
        kind = shape["type"]
        if kind == "sphere":
            spheres.append((np.asarray(shape["center"], np.float64), float(shape["radius"]), mat, vel))
            continue
        if kind in ("triangle", "quad"):
            v = np.asarray(shape["vertices"], np.float64)
            if kind == "quad":
                normal = np.cross(v[1] - v[0], v[2] - v[0])
                scale = np.linalg.norm(normal) * max(np.linalg.norm(v[3] - v[0]), 1e-300)
                if scale == 0:
                    b.fail(f"{f}.vertices", "the quad is degenerate (zero area)")
                off_plane = abs(np.dot(v[3] - v[0], normal)) / scale
                # published data is not always exactly planar (the Cornell box's red wall is off by
                # 0.3 %): such a quad is split v0-v2 like any other, and meshed as its two triangles
                if off_plane > QUAD_PLANARITY_TOLERANCE:
                    b.fail(f"{f}.vertices", f"the quad's 4 vertices are not coplanar (the 4th is off the plane "
                           f"of the first three by {off_plane:.2%} of the quad's size)")
                faces = [(0, 1, 2), (0, 2, 3)]
            else:
                faces = [(0, 1, 2)]
            if kind == "quad" and off_plane > 1e-9:
                polygons += [(v[list(face)], mat, s_idx) for face in faces]
            else:
                polygons.append((v, mat, s_idx))
        else:
            try:
                mesh_path = (folder / shape["file"]).resolve()
            except (RuntimeError, OSError) as e:  # a symbolic link loop (RuntimeError up to Python 3.12)
                b.fail(f"{f}.file", f"{shape['file']!r} cannot be resolved: a symbolic link loop ({e})")
            if Path(shape["file"]).is_absolute() or not mesh_path.is_relative_to(folder):
                b.fail(f"{f}.file", f"{shape['file']!r} lies outside the scene's folder; meshes must be inside it")
            if not mesh_path.is_file():
                b.fail(f"{f}.file", f"no such mesh file {shape['file']!r} (looked in {folder})")
            room = max(0, (budget - memory_estimate(size)) // BYTES_PER_TRIANGLE)
            try:
                v, faces = load_mesh(mesh_path, max_triangles=room)
            except MeshError as e:
                b.fail(f"{f}.file", f"{shape['file']}: {e}")
            size = size._replace(triangles=size.triangles + len(faces))
            for face in faces:
                polygons.append((v[list(face)], mat, s_idx))
        for face in faces:
            tris.append(v[list(face)])
            tri_mat.append(mat)
            tri_vel.append(vel)

    lights = []
    for l_idx, light in enumerate(data.get("lights", [])):
        intensity = b.colour(light["intensity"], f"lights[{l_idx}].intensity", "radiance")
        lights.append((np.asarray(light["position"], np.float64), intensity,
                       light.get("falloff", "inverse_square") == "inverse_square"))

    return _assemble(b, data, path, width, height, names, materials, tris, tri_mat, tri_vel,
                     spheres, polygons, lights)


def _assemble(b, data, path, width, height, names, materials, tris, tri_mat, tri_vel, spheres,
              polygons, lights):
    camera = _camera(b, data["camera"], width, height)
    tris = np.asarray(tris, np.float64).reshape(-1, 3, 3)
    tri_mat = np.asarray(tri_mat, np.int32)
    tri_vel = np.asarray(tri_vel, np.float64).reshape(-1, 3)
    order, bvh = bvh_builder.scene_bvh(tris[:, 0], tris[:, 1], tris[:, 2], tri_vel, tuple(camera.shutter))
    tris, tri_mat, tri_vel = tris[order], tri_mat[order], tri_vel[order]
    n_real_tris = len(tris)
    if n_real_tris == 0:  # padding: a degenerate triangle is never hit
        tris = np.zeros((1, 3, 3))
        tri_mat = np.zeros(1, np.int32)
        tri_vel = np.zeros((1, 3))

    if spheres:
        s_c = np.array([s[0] for s in spheres])
        s_r = np.array([s[1] for s in spheres])
        s_m = np.array([s[2] for s in spheres], np.int32)
        s_v = np.array([s[3] for s in spheres])
    else:  # padding: radius −1 is never hit
        s_c, s_r, s_m, s_v = np.zeros((1, 3)), -np.ones(1), np.zeros(1, np.int32), np.zeros((1, 3))

    if lights:
        lp = np.array([l[0] for l in lights])
        li = np.array([l[1] for l in lights])
        lq = np.array([l[2] for l in lights], bool)
    else:
        lp, li, lq = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, bool)
    point_lights = PointLights(lp, li, lq, np.int32(len(lights)))

    emitters = _emitters(tris[:n_real_tris], tri_mat[:n_real_tris], materials)

    pts = [tris[:n_real_tris].reshape(-1, 3)]
    if spheres:
        pts += [s_c - s_r[:, None], s_c + s_r[:, None]]
    pts = np.concatenate(pts) if sum(len(p) for p in pts) else np.zeros((1, 3))
    diagonal = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) or 1.0
    background = b.colour(data.get("background", [0.0, 0.0, 0.0]), "background", "radiance")
    ambient = b.colour(data.get("ambient", [0.0, 0.0, 0.0]), "ambient", "radiance")

    scene = Scene(
        tri_v0=tris[:, 0].copy(), tri_v1=tris[:, 1].copy(), tri_v2=tris[:, 2].copy(),
        tri_material=tri_mat, tri_velocity=tri_vel,
        sphere_center=s_c, sphere_radius=s_r, sphere_material=s_m, sphere_velocity=s_v,
        materials=materials, lights=point_lights, emitters=emitters,
        bvh=BVH(*bvh),
        camera=camera, background=background, ambient=ambient,
        epsilon=np.float64(EPSILON_SCALE * diagonal),
    )
    scene = _read_only(scene)
    polys = [Polygon(v, m, s) for v, m, s in polygons]
    sph = [(s[0], s[1], s[2]) for s in spheres]
    name = data.get("name") or (path.stem if path else "scene")
    max_depth = int(data.get("max_depth", 5))
    max_depth = -1 if max_depth == -1 else min(max_depth, MAX_DEPTH_LIMIT)
    return LoadedScene(scene, width, height, max_depth, polys, sph, names,
                       name, data.get("description", ""), path, data)


def _read_only(scene: Scene) -> Scene:
    """The scene with every NumPy array read-only, as JAX's arrays are: a change is a new scene
    (`_replace`), never a write into one that the oracle has placed on its devices. A read-only
    array need not be compared with its placed copy at every call (gi_oracle.runtime.rays._placed_scene)."""

    def freeze(x):
        if hasattr(x, "_fields"):  # the scene's NamedTuples
            return type(x)(*map(freeze, x))
        if isinstance(x, (tuple, list)):
            return type(x)(map(freeze, x))
        if isinstance(x, np.ndarray):
            x.flags.writeable = False
        return x

    return freeze(scene)


def _emitters(tris, tri_mat, materials):
    emission = materials.emission[tri_mat] if len(tris) else np.zeros((0, 3))
    luminance = emission @ np.array([0.2126, 0.7152, 0.0722])
    idx = np.nonzero(np.any(emission > 0, axis=1))[0] if len(tris) else np.zeros(0, np.int64)
    if len(idx) == 0:
        return Emitters(np.zeros(1, np.int32), np.zeros(1), np.ones(1), np.zeros(1), np.int32(0))
    e1 = tris[idx, 1] - tris[idx, 0]
    e2 = tris[idx, 2] - tris[idx, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    weight = area * np.maximum(luminance[idx], 1e-12)
    pmf = weight / weight.sum()
    cdf = np.cumsum(pmf)
    cdf[-1] = 1.0
    return Emitters(idx.astype(np.int32), area, cdf, pmf, np.int32(len(idx)))
