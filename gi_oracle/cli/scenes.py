"""gi-oracle scenes: the bundled scenes, one line each; `scenes show SCENE`: what the oracle uses;
`scenes export SCENE --to FORMAT`: the scene as another renderer reads it (gi_oracle.scenes.export).

  gi-oracle scenes [--paths]
  gi-oracle scenes show SCENE [--json] [--width W --height H]
  gi-oracle scenes export SCENE --to json|obj|mitsuba [-o DIR] [--width W --height H] [--spp N]

`show` prints the values the loader hands the oracle, read from its own arrays (nothing is
computed again here beyond degrees from tangents): the camera basis (forward, right, true up),
the fields of view, each material's coefficients in linear sRGB after the spectral conversion, the
emitters' radiance and area, the point lights, max_depth and ε. A teacher setting the same scene
up in another renderer copies these numbers.
"""

import json
import math


def add_arguments(p):
    p.add_argument("--paths", action="store_true", help="also print each scene file's path")
    sub = p.add_subparsers(dest="action", metavar="show|export")
    show = sub.add_parser("show", help="the values the oracle uses for a scene (camera basis, linear-sRGB "
                                       "materials, emitters, lights)")
    show.add_argument("scene", help="a scene file, or the name of a bundled scene")
    show.add_argument("--json", action="store_true", help="print JSON instead of text")
    show.add_argument("--width", type=int, default=None, help="the image width asked for (default: the camera's)")
    show.add_argument("--height", type=int, default=None, help="the image height asked for (default: the camera's)")
    _add_export(sub)


def _add_export(sub):
    from gi_oracle.scenes.export import FORMATS

    export = sub.add_parser("export", help="the scene as another renderer reads it (docs/other_renderers.md)")
    export.add_argument("scene", help="a scene file, or the name of a bundled scene")
    export.add_argument("--to", required=True, choices=FORMATS, help="the format: " + ", ".join(FORMATS))
    export.add_argument("-o", "--output", default=".", metavar="DIR", help="the folder to write (default: here)")
    export.add_argument("--width", type=int, default=None, help="the image width (default: the camera's)")
    export.add_argument("--height", type=int, default=None, help="the image height (default: the camera's)")
    export.add_argument("--spp", type=int, default=256, help="samples per pixel a renderer's scene asks for (256)")


def run(args):
    if getattr(args, "action", None) == "show":
        return _show(args)
    if getattr(args, "action", None) == "export":
        return _export(args)
    from gi_oracle.scenes import bundled_scenes, resolve_scene_path

    scenes = bundled_scenes()
    width = max(len(n) for n in scenes)
    for name, description in scenes.items():
        print(f"{name:<{width}}  {description}")
        if args.paths:
            print(f"{'':<{width}}  {resolve_scene_path(name)}")
    return 0


def _export(args):
    from gi_oracle.scenes import load_scene
    from gi_oracle.scenes.export import export

    from .errors import UsageError
    from .render import check_image_size

    check_image_size(args)
    if args.spp < 1:
        raise UsageError(f"--spp must be at least 1, not {args.spp}")
    loaded = load_scene(args.scene, width=args.width, height=args.height)
    for path in export(loaded, args.to, args.output, spp=args.spp):
        print(f"wrote {path}")
    return 0


def _show(args):
    from gi_oracle.scenes import load_scene

    from .render import check_image_size

    check_image_size(args)
    loaded = load_scene(args.scene, width=args.width, height=args.height)
    view = scene_view(loaded)
    print(json.dumps(view, indent=2) if args.json else "\n".join(_text(view)))
    return 0


def _vector(a):
    return [float(x) + 0.0 for x in a]  # + 0.0: no "-0" in what a teacher copies


def scene_view(loaded):
    """The loaded scene's values as a JSON-ready dict (colours in linear sRGB)."""
    import numpy as np

    s = loaded.scene
    cam = s.camera
    tan_x, tan_y = (float(t) for t in cam.tan_half_fov)
    m = s.materials
    materials = {}
    for k, name in enumerate(loaded.material_names):
        materials[name] = {
            "whitted/distribution": {"ka": _vector(m.ka[k]), "kd": _vector(m.kd[k]), "ks": _vector(m.ks[k]),
                                     "ns": float(m.ns[k]), "kr": _vector(m.kr[k]), "kt": _vector(m.kt[k]),
                                     "ior": float(m.ior[k]), "glossiness": float(m.glossiness[k])},
            "path/radiosity": {"albedo": _vector(m.albedo[k]), "mirror": _vector(m.mirror[k]),
                               "dielectric": bool(m.dielectric[k]), "ior": float(m.ior[k])},
            "emission": _vector(m.emission[k]),
        }
    e = s.emitters
    count = int(e.count)
    emitters = {}
    for i in range(count):
        name = loaded.material_names[int(s.tri_material[int(e.triangle[i])])]
        row = emitters.setdefault(name, {"material": name, "radiance": materials[name]["emission"], "triangles": 0,
                                         "area": 0.0})
        row["triangles"] += 1
        row["area"] += float(e.area[i])
    sphere_emitters = sorted({loaded.material_names[mat] for _, _, mat in loaded.spheres
                              if np.any(m.emission[mat] > 0)})
    lights = s.lights
    point_lights = [{"position": _vector(lights.position[i]), "intensity": _vector(lights.intensity[i]),
                     "falloff": "inverse_square" if bool(lights.inverse_square[i]) else "none"}
                    for i in range(int(lights.count))]
    return {
        "name": loaded.name, "file": str(loaded.path) if loaded.path else None,
        "width": loaded.width, "height": loaded.height,
        "max_depth": loaded.max_depth, "epsilon": float(s.epsilon),
        "camera": {"position": _vector(cam.position), "forward": _vector(cam.forward), "right": _vector(cam.right),
                   "up": _vector(cam.up), "fov_x_deg": math.degrees(2 * math.atan(tan_x)),
                   "fov_y_deg": math.degrees(2 * math.atan(tan_y)), "tan_half_fov": [tan_x, tan_y],
                   "aperture_radius": float(cam.aperture_radius), "focus_distance": float(cam.focus_distance),
                   "shutter": _vector(cam.shutter)},
        "background": _vector(s.background), "ambient": _vector(s.ambient),
        "materials": materials,
        "emitters": list(emitters.values()),
        "emitting_spheres": sphere_emitters,
        "point_lights": point_lights,
        "shapes": {"polygons": len(loaded.polygons),
                   "triangles": sum(len(p.vertices) - 2 for p in loaded.polygons), "spheres": len(loaded.spheres)},
    }


def _f(x):
    return f"{x:.6g}"


def _v(v):
    return "(" + ", ".join(_f(x) for x in v) + ")"


def _text(view):
    cam = view["camera"]
    yield f"{view['name']}  ({view['file']})"
    yield f"image       {view['width']}×{view['height']}   max_depth {view['max_depth']}   ε {_f(view['epsilon'])}"
    yield f"background  {_v(view['background'])}   ambient {_v(view['ambient'])}   (linear sRGB radiance)"
    yield "camera"
    for key in ("position", "forward", "right", "up"):
        yield f"  {key:<15} {_v(cam[key])}"
    yield (f"  fov             x {_f(cam['fov_x_deg'])}°, y {_f(cam['fov_y_deg'])}°   "
           f"(tan half: {_f(cam['tan_half_fov'][0])}, {_f(cam['tan_half_fov'][1])})")
    if cam["aperture_radius"] > 0:
        yield f"  thin lens       aperture radius {_f(cam['aperture_radius'])}, focus distance {_f(cam['focus_distance'])}"
    if cam["shutter"][1] > cam["shutter"][0]:
        yield f"  shutter         {_v(cam['shutter'])}"
    yield "materials (linear sRGB, after the spectral conversion)"
    for name, mat in view["materials"].items():
        w, p = mat["whitted/distribution"], mat["path/radiosity"]
        yield f"  {name}"
        yield (f"    whitted/distribution  ka {_v(w['ka'])}  kd {_v(w['kd'])}  ks {_v(w['ks'])}  ns {_f(w['ns'])}  "
               f"kr {_v(w['kr'])}  kt {_v(w['kt'])}  ior {_f(w['ior'])}  glossiness {_f(w['glossiness'])}")
        yield (f"    path/radiosity        albedo {_v(p['albedo'])}  mirror {_v(p['mirror'])}  "
               f"dielectric {'yes' if p['dielectric'] else 'no'}  ior {_f(p['ior'])}")
        if any(mat["emission"]):
            yield f"    emission              {_v(mat['emission'])}"
    yield "emitters (radiance, front side only)"
    for e in view["emitters"]:
        yield f"  {e['material']}: radiance {_v(e['radiance'])}, {e['triangles']} triangles, area {_f(e['area'])}"
    for name in view["emitting_spheres"]:
        yield f"  {name}: on spheres (seen, not sampled as lights)"
    if not view["emitters"] and not view["emitting_spheres"]:
        yield "  none"
    yield "point lights"
    for light in view["point_lights"]:
        yield f"  position {_v(light['position'])}  intensity {_v(light['intensity'])}  falloff {light['falloff']}"
    if not view["point_lights"]:
        yield "  none"
    shapes = view["shapes"]
    yield (f"shapes      {shapes['polygons']} polygons ({shapes['triangles']} triangles), {shapes['spheres']} spheres"
           " (their vertices: scenes export --to json)")
