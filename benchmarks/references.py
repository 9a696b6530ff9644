"""The references a grade compares with: the oracle's renders, cached, or a reference image file.

References are cached in $GI_ORACLE_CACHE/references (default ~/.cache/gi-oracle/references),
keyed by the scene files' SHA-256, method, spp, seed, variant, the gi-oracle version and the file
format's version (gi_oracle.cache). A reference that is nearly all one value
(`metrics.one_value_share` ≥ 95 %, e.g. a Cornell box by Whitted's method, which shades by point
lights only) carries no information: a blank image would match it, so grading against it is
refused, naming the methods the scene needs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from gi_oracle import cache as gi_cache
from gi_oracle.images import read_image

from .metrics import one_value_share

# The oracle's renders a diagnosis compares with: without a feature, with paths cut after k
# bounces (`path`), and what each pixel centre sees (material indices, −1 for the background, in
# every channel; the names come with them as `material_names`). Rendered once, cached.
BOUNCE_CUTS = (0, 1, 2)
VARIANTS = ("no_shadows", "no_reflection", "no_refraction") + tuple(f"bounces_{k}" for k in BOUNCE_CUTS) + (
    "material_ids", "material_names")
# Each light alone (`only_light_k`, the scene's point lights then its emitting materials) and none
# (`no_lights`: ambient and background), for wrong_light; `light_names` names them.
MAX_LIGHTS = 8  # scenes with more lights are not searched light by light
BLANK_SHARE = 0.95  # an image this much one value shows nothing to grade


class GradingError(ValueError):
    """Grading cannot go on: an unusable submission, reference or option; the message says which."""


@dataclasses.dataclass
class Reference:
    """The oracle's image for a scene and method.

    variance: variance of the pixel estimate (of the mean, at `spp` samples), or None for a
    deterministic method. per_sample_variance = variance · spp is the variance of one sample."""

    rgb: np.ndarray
    variance: np.ndarray | None = None
    spp: int | None = None
    method: str | None = None
    label: str = "reference"

    @property
    def per_sample_variance(self):
        if self.variance is None or not self.spp:
            return None
        return self.variance * float(self.spp)


def require_information(reference: Reference, scene=None):
    """GradingError when the reference is nearly all one value (a blank image would pass), saying
    which method the scene needs."""
    share = one_value_share(reference.rgb)
    if share < BLANK_SHARE:
        return
    words = (f"{reference.label}: {100 * share:.1f} % of the reference's pixels hold one value, so a blank "
             f"image would match it: nothing can be graded.")
    raw = {}
    if scene is not None:
        from gi_oracle.scenes import load_scene

        try:
            raw = load_scene(scene).raw
        except Exception:  # the scene loaded once already; only the hint is lost
            raw = {}
    lights = scene_lights(raw)
    if reference.method == "whitted" and "emitter" in lights and "point" not in lights:
        words += (" The scene is lit by emitters only, which Whitted's method sees but does not shade by: "
                  "grade it with --method path, radiosity or distribution.")
    elif not lights and raw:
        words += " The scene has no light (no point light, no emitter)."
    else:
        words += " Grade a scene and method whose reference shows a picture."
    raise GradingError(words)


def scene_lights(raw):
    """{'point', 'emitter'}: the kinds of light a scene's raw JSON dict has."""
    kinds = set()
    if (raw or {}).get("lights"):
        kinds.add("point")
    mats = (raw or {}).get("materials", {}) or {}
    if any(isinstance(m, dict) and _nonzero(m.get("emission")) for m in mats.values()):
        kinds.add("emitter")
    return kinds


def _nonzero(v):
    if isinstance(v, (int, float)):
        return v != 0
    if isinstance(v, list):
        return any(_nonzero(e) for e in v)
    if isinstance(v, dict):
        return any(_nonzero(e) for e in v.get("values", []))
    return False


def expected_size(scene):
    """(width, height) of the scene's camera: what a submission must have."""
    from gi_oracle.scenes import load_scene

    loaded = load_scene(scene)
    return loaded.width, loaded.height


DEFAULT_SPP = {"whitted": 1, "radiosity": 1, "distribution": 256, "path": 256}
VARIANT_SPP_SHARE = 4  # variants are rendered at a quarter of the reference's spp (only for diagnosis)


REFERENCES = gi_cache.Cache("references", version=2)  # bumped when a reference file's arrays change


def cache_dir():
    """$GI_ORACLE_CACHE, else ~/.cache/gi-oracle; references under references/."""
    return REFERENCES.folder()


def scene_hash(path):
    """SHA-256 of the scene file and the mesh files it names."""
    path = Path(path)
    h = hashlib.sha256(path.read_bytes())
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        for shape in data.get("shapes", []):
            if isinstance(shape, dict) and isinstance(shape.get("file"), str):
                mesh = path.parent / shape["file"]
                if mesh.is_file():
                    h.update(mesh.read_bytes())
    except (ValueError, OSError, AttributeError):
        pass
    return h.hexdigest()


def _is_light_variant(variant):
    return variant == "no_lights" or ((variant or "").startswith("only_light_") and variant[11:].isdigit())


def _scene_lights(loaded):
    """The scene's lights in wrong_light's order: ("point", k) for its point lights, then
    ("emitter", m) for its emitting materials."""
    emission = np.asarray(loaded.scene.materials.emission)
    return ([("point", k) for k in range(int(loaded.scene.lights.count))] +
            [("emitter", m) for m in range(len(emission)) if np.any(emission[m] > 0)])


def scene_light_names(loaded):
    """The scene's lights, as wrong_light names them."""
    position = np.asarray(loaded.scene.lights.position)
    return [f"point light {i} at ({', '.join(f'{v:g}' for v in position[i])})" if kind == "point"
            else f"emitter {loaded.material_names[i]}" for kind, i in _scene_lights(loaded)]


def _with_lights(loaded, keep):
    """The loaded scene with only light `keep` (an index into _scene_lights; None: none) on."""
    scene = loaded.scene
    intensity = np.array(scene.lights.intensity, copy=True)
    emission = np.array(scene.materials.emission, copy=True)
    for j, (kind, i) in enumerate(_scene_lights(loaded)):
        if j != keep:
            (intensity if kind == "point" else emission)[i] = 0.0
    scene = scene._replace(lights=scene.lights._replace(intensity=intensity),
                           materials=scene.materials._replace(emission=emission))
    return loaded._replace(scene=scene)


def scene_features(raw):
    """Which variants make sense for a scene (its raw JSON dict): no_shadows needs lights,
    no_reflection a material with kr, no_refraction one with kt."""
    mats = (raw or {}).get("materials", {}) or {}
    out = []
    if scene_lights(raw):
        out.append("no_shadows")
    if any(isinstance(m, dict) and _nonzero(m.get("kr")) for m in mats.values()):
        out.append("no_reflection")
    if any(isinstance(m, dict) and _nonzero(m.get("kt")) for m in mats.values()):
        out.append("no_refraction")
    return out


def _features(variant):
    from gi_oracle.reference import render as render_module

    features = render_module.Features()
    if variant is None:
        return features
    field = {"no_shadows": "shadows", "no_reflection": "reflection", "no_refraction": "refraction"}[variant]
    return features._replace(**{field: False})


def _render_options(method, variant):
    """(features, keyword options of `render`) for a variant."""
    if variant is not None and variant.startswith("bounces_"):
        return _features(None), {"stop_after_bounces": int(variant.split("_")[1])}
    if method == "path" and variant in ("no_reflection", "no_refraction"):  # path's lobes, not Whitted's features
        return _features(None), {variant[3:]: False}
    return _features(variant), {}


def material_names(scene):
    """(M,) str: each material's name with the shapes that carry it, 'red (left_wall)'."""
    from gi_oracle.scenes import load_scene

    loaded = load_scene(scene)
    shapes = (loaded.raw or {}).get("shapes", []) or []
    out = []
    for name in loaded.material_names:
        named = [s.get("name") for s in shapes if isinstance(s, dict) and s.get("material") == name and s.get("name")]
        out.append(f"{name} ({', '.join(named[:3])}{', …' if len(named) > 3 else ''})" if named else name)
    return np.array(out)


def camera_fov_y_deg(scene):
    """The scene camera's vertical field of view, in degrees."""
    from gi_oracle.scenes import load_scene

    tan_y = float(np.asarray(load_scene(scene).scene.camera.tan_half_fov)[1])
    return np.array(np.degrees(2 * np.arctan(tan_y)))


def reference_file(scene, method="whitted", variant=None, *, spp=None, seed=0, cache=None) -> Path:
    """The cache's file of `reference_provider`'s image (there once it has been rendered)."""
    from gi_oracle import __version__
    from gi_oracle.scenes import resolve_scene_path

    if variant is not None and variant not in VARIANTS and not _is_light_variant(variant):
        raise ValueError(f"unknown variant {variant!r}")
    path = resolve_scene_path(scene)
    spp = int(spp or DEFAULT_SPP.get(method, 64))
    root = Path(cache) if cache else cache_dir()
    return REFERENCES.path(scene_hash(path), method, spp, seed, variant, __version__, folder=root, length=24,
                           prefix=f"{path.stem}-{method}-{spp}spp-{seed}-{variant or 'full'}-", suffix=".npz")


def reference_provider(scene, method="whitted", variant=None, *, spp=None, seed=0, cache=None, progress=False):
    """The oracle's image of `scene` by `method`, optionally a variant (one of VARIANTS: without a
    feature, paths cut after k bounces, the material indices seen); rendered once, then read
    from the cache (keyed by the scene files' hash, method, spp, seed and variant)."""
    from gi_oracle.scenes import load_scene, resolve_scene_path

    file = reference_file(scene, method, variant, spp=spp, seed=seed, cache=cache)
    path = resolve_scene_path(scene)
    spp = int(spp or DEFAULT_SPP.get(method, 64))

    def load(file):
        with np.load(file, allow_pickle=False) as z:
            var = z["variance"] if "variance" in z.files else None
            return Reference(z["rgb"], var, int(z["spp"]), method, f"{path.stem} ({method}, {spp} spp)")

    kept = gi_cache.read(file, load)  # a damaged entry is rendered again
    if kept is not None:
        return kept
    from gi_oracle.reference.render import render

    loaded = load_scene(path)
    if variant == "material_ids":
        from gi_oracle.reference.path import material_ids
        from gi_oracle.reference.scene import astype

        ids = np.asarray(material_ids(astype(loaded.scene, np.float32), loaded.width, loaded.height))
        rgb, var, spp_done = np.repeat(ids[..., None], 3, axis=-1).astype(np.float32), None, 1
    else:
        if _is_light_variant(variant):
            loaded = _with_lights(loaded, None if variant == "no_lights" else int(variant[11:]))
            variant = None
        features, options = _render_options(method, variant)
        result = render(loaded, method=method, spp=spp, seed=seed, features=features, progress=progress, **options)
        rgb = np.asarray(result.rgb, np.float32)
        var = None if result.variance is None else np.asarray(result.variance, np.float32)
        spp_done = int(getattr(result, "spp", spp) or spp)
    arrays = {"rgb": rgb, "spp": np.int64(spp_done)}
    if var is not None:
        arrays["variance"] = var
    gi_cache.write(file, lambda f: np.savez_compressed(f, **arrays))  # a read-only cache: rendered again next time
    return Reference(rgb, var, spp_done, method, f"{path.stem} ({method}, {spp_done} spp)")


def reference_from_file(path, spp=None):
    """A reference image read from a file (EXR with optional variance channels and an `spp` attribute)."""
    image = read_image(path)
    if not np.all(np.isfinite(image.rgb)):
        raise GradingError(f"{path}: the reference holds NaN or infinite pixels")
    spp = spp or image.metadata.get("spp") or image.metadata.get("gi_oracle.spp")
    return Reference(image.rgb, image.variance, int(spp) if spp else None, image.metadata.get("method"),
                     Path(path).name)


def scene_variants(scene, method, *, spp=None, seed=0, cache=None, provider=reference_provider):
    """A lazy variant → rgb function for `compare`, for the features the scene has."""
    from gi_oracle.scenes import load_scene

    try:
        raw = load_scene(scene).raw
    except Exception:
        raw = {}
    available = scene_features(raw) + ["material_ids", "material_names", "camera_fov_y_deg"]
    if method == "path":  # lobes, not shadows (next-event estimation is the estimator's own), and bounces
        available = [v for v in available if v != "no_shadows"] + [f"bounces_{k}" for k in BOUNCE_CUTS]
    elif method == "radiosity":
        available = ["material_ids", "material_names", "camera_fov_y_deg"]
    ref_spp = int(spp or DEFAULT_SPP.get(method, 64))
    vspp = max(1, ref_spp // VARIANT_SPP_SHARE)
    kept = {}  # each variant read (or rendered) once per grader: a class or a watch asks again and again

    def variant(name):
        if name not in kept:
            kept[name] = _variant(name)
        return kept[name]

    def _variant(name):
        if method != "radiosity" and name == "light_names":
            try:
                names = scene_light_names(load_scene(scene))
            except Exception:
                return None
            return np.array(names) if 2 <= len(names) <= MAX_LIGHTS else None
        if method != "radiosity" and _is_light_variant(name):
            names = variant("light_names")  # (kept: the scene is read once for them)
            if names is None or (name != "no_lights" and int(name[11:]) >= len(names)):
                return None
            return provider(scene, method, name, spp=vspp, seed=seed + 1, cache=cache).rgb
        if name not in available:
            return None
        if name == "material_names":
            return material_names(scene)
        if name == "camera_fov_y_deg":
            return camera_fov_y_deg(scene)
        # the material indices are the method's own neither: one cache entry per scene
        m, s = ("whitted", 1) if name == "material_ids" else (method, vspp)
        return provider(scene, m, name, spp=s, seed=seed + 1, cache=cache).rgb

    return variant

