"""A scene as other renderers read it: its geometry, linear-sRGB materials, emitters, lights and
camera written in each engine's own format and conventions (docs/other_renderers.md).

- `to_json`: every value the oracle uses, geometry included (each polygon's vertices, each sphere),
  for a renderer of one's own;
- `to_obj`: the polygons as Wavefront OBJ with an MTL of their materials (Kd the albedo, Ke the
  emission, Ks the mirror, Ni the index of a dielectric); OBJ has no camera, no lights and no
  spheres, so those go to the JSON beside it;
- `to_mitsuba`: a Mitsuba 3 XML scene (`mitsuba scene.xml`), one OBJ per polygon.

The exports describe the model of `--method path` (and radiosity): Lambertian albedo, a perfect
mirror, a smooth dielectric, emitters that emit from their front, point lights of inverse-square
falloff. The Whitted coefficients (ka, kd, ks, ns, kr, kt) are in the JSON only.
"""

import json
import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

FORMATS = ("json", "obj", "mitsuba")


class ExportError(ValueError):
    """The scene holds what the target format cannot say (a message naming the field, exit 2)."""


def _vec(a):
    return [float(x) + 0.0 for x in np.asarray(a, np.float64).ravel()]  # + 0.0: no "-0"


def _num(x):
    return repr(float(x) + 0.0)


def _triple(a):
    return ", ".join(_num(x) for x in np.asarray(a, np.float64).ravel())


def description(loaded):
    """The scene as a JSON-ready dict: the camera, every material's values for each method, the
    polygons (their vertices in order: the front is the side their winding turns counter-clockwise
    towards), the spheres, the point lights and the background."""
    s, m = loaded.scene, loaded.scene.materials
    cam = s.camera
    tan_x, tan_y = (float(t) for t in cam.tan_half_fov)
    lights = s.lights
    return {
        "name": loaded.name, "width": loaded.width, "height": loaded.height, "max_depth": loaded.max_depth,
        "epsilon": float(s.epsilon),
        "camera": {"position": _vec(cam.position), "forward": _vec(cam.forward), "right": _vec(cam.right),
                   "up": _vec(cam.up), "look_at": _vec(np.asarray(cam.position) + np.asarray(cam.forward)),
                   "fov_x_deg": math.degrees(2 * math.atan(tan_x)), "fov_y_deg": math.degrees(2 * math.atan(tan_y)),
                   "aperture_radius": float(cam.aperture_radius), "focus_distance": float(cam.focus_distance)},
        "background": _vec(s.background), "ambient": _vec(s.ambient),
        "materials": [{"name": name, "albedo": _vec(m.albedo[k]), "mirror": _vec(m.mirror[k]),
                       "dielectric": bool(m.dielectric[k]), "ior": float(m.ior[k]), "emission": _vec(m.emission[k]),
                       "ka": _vec(m.ka[k]), "kd": _vec(m.kd[k]), "ks": _vec(m.ks[k]), "ns": float(m.ns[k]),
                       "kr": _vec(m.kr[k]), "kt": _vec(m.kt[k]), "glossiness": float(m.glossiness[k])}
                      for k, name in enumerate(loaded.material_names)],
        "polygons": [{"vertices": [_vec(v) for v in np.asarray(p.vertices)], "material": int(p.material),
                      "shape": int(p.shape)} for p in loaded.polygons],
        "spheres": [{"center": _vec(c), "radius": float(r), "material": int(k)} for c, r, k in loaded.spheres],
        "point_lights": [{"position": _vec(lights.position[i]), "intensity": _vec(lights.intensity[i]),
                          "falloff": "inverse_square" if bool(lights.inverse_square[i]) else "none"}
                         for i in range(int(lights.count))],
    }


def to_json(loaded, folder, stem):
    """STEM.json (`description`); returns the files written."""
    path = Path(folder) / f"{stem}.json"
    path.write_text(json.dumps(description(loaded), indent=1) + "\n", encoding="utf-8")
    return [path]


def _obj_lines(vertices, start=1):
    lines = [f"v {_num(x)} {_num(y)} {_num(z)}" for x, y, z in vertices]
    lines.append("f " + " ".join(str(start + i) for i in range(len(vertices))))
    return lines


def to_obj(loaded, folder, stem):
    """STEM.obj and STEM.mtl (the polygons, a material each) and STEM.json (what OBJ cannot say)."""
    d = description(loaded)
    folder = Path(folder)
    mtl = []
    for mat in d["materials"]:
        mtl += [f"newmtl {mat['name']}", f"Kd {_triple(mat['albedo'])}", f"Ke {_triple(mat['emission'])}",
                f"Ks {_triple(mat['mirror'])}"]
        if mat["dielectric"]:
            mtl += [f"Ni {_num(mat['ior'])}", "illum 7"]
        mtl.append("")
    obj = [f"# {d['name']}: polygons of gi-oracle's scene (camera, lights, spheres: {stem}.json)",
           f"mtllib {stem}.mtl"]
    count = 1
    for p in d["polygons"]:
        obj.append(f"usemtl {d['materials'][p['material']]['name']}")
        obj += _obj_lines(p["vertices"], count)
        count += len(p["vertices"])
    (folder / f"{stem}.obj").write_text("\n".join(obj) + "\n", encoding="utf-8")
    (folder / f"{stem}.mtl").write_text("\n".join(mtl), encoding="utf-8")
    return [folder / f"{stem}.obj", folder / f"{stem}.mtl", *to_json(loaded, folder, stem)]


def _mitsuba_bsdf(mat):
    if mat["dielectric"]:
        return (f'<bsdf type="dielectric"><float name="int_ior" value="{_num(mat["ior"])}"/>'
                '<float name="ext_ior" value="1"/></bsdf>')
    if max(mat["mirror"]) > 0 and max(mat["albedo"]) > 0:
        return _mitsuba_mixed(mat)
    if max(mat["mirror"]) > 0:
        return (f'<bsdf type="conductor"><string name="material" value="none"/>'
                f'<rgb name="specular_reflectance" value="{_triple(mat["mirror"])}"/></bsdf>')
    # both sides of a surface reflect in the oracle; Mitsuba's diffuse reflects on the front alone
    return (f'<bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="{_triple(mat["albedo"])}"/>'
            '</bsdf></bsdf>')


def _mitsuba_mixed(mat):
    """A Lambertian lobe and a mirror lobe, which the oracle sums (it picks one per bounce in
    proportion to its mean reflectance): Mitsuba's blend (1 − w)·f0 + w·f1 with w = M/(A + M) and
    each lobe divided by its weight (A, M the lobes' mean reflectances)."""
    a, m = sum(mat["albedo"]) / 3, sum(mat["mirror"]) / 3
    w = m / (a + m)
    diffuse = [v / (1 - w) for v in mat["albedo"]]
    mirror = [v / w for v in mat["mirror"]]
    return (f'<bsdf type="twosided"><bsdf type="blendbsdf"><float name="weight" value="{_num(w)}"/>'
            f'<bsdf type="diffuse"><rgb name="reflectance" value="{_triple(diffuse)}"/></bsdf>'
            f'<bsdf type="conductor"><string name="material" value="none"/>'
            f'<rgb name="specular_reflectance" value="{_triple(mirror)}"/></bsdf></bsdf></bsdf>')


def _mitsuba_emitter(mat):
    if max(mat["emission"]) <= 0:
        return ""
    return f'<emitter type="area"><rgb name="radiance" value="{_triple(mat["emission"])}"/></emitter>'


def to_mitsuba(loaded, folder, stem, spp=256):
    """STEM.xml, a Mitsuba 3 scene of `spp` samples per pixel (box pixel filter, the path
    integrator without a depth limit, as `--method path` reads none), and STEM_shapes/k.obj, one per
    polygon (its front: Mitsuba's face normal of the same winding)."""
    d = description(loaded)
    if d["camera"]["aperture_radius"] > 0:
        raise ExportError("camera.aperture: Mitsuba's thin lens is not exported yet; export a pinhole camera")
    folder = Path(folder)
    shapes = folder / f"{stem}_shapes"
    shapes.mkdir(parents=True, exist_ok=True)
    cam = d["camera"]
    xml = ['<scene version="3.0.0">',
           '  <integrator type="path"><integer name="max_depth" value="-1"/></integrator>',
           '  <sensor type="perspective">',
           f'    <float name="fov" value="{_num(cam["fov_y_deg"])}"/><string name="fov_axis" value="y"/>',
           f'    <transform name="to_world"><lookat origin="{_triple(cam["position"])}" '
           f'target="{_triple(cam["look_at"])}" up="{_triple(cam["up"])}"/></transform>',
           f'    <sampler type="independent"><integer name="sample_count" value="{int(spp)}"/></sampler>',
           f'    <film type="hdrfilm"><integer name="width" value="{d["width"]}"/>'
           f'<integer name="height" value="{d["height"]}"/><rfilter type="box"/>'
           '<string name="pixel_format" value="rgb"/></film>',
           '  </sensor>']
    if max(d["background"]) > 0:
        xml.append(f'  <emitter type="constant"><rgb name="radiance" value="{_triple(d["background"])}"/></emitter>')
    written = []
    for k, p in enumerate(d["polygons"]):
        mat = d["materials"][p["material"]]
        obj = shapes / f"{k}.obj"
        lines = _obj_lines(p["vertices"])
        # Mitsuba reads an OBJ face of n vertices as a fan: the polygon's own triangles
        obj.write_text("\n".join(lines) + "\n", encoding="utf-8")
        written.append(obj)
        xml.append(f'  <shape type="obj"><string name="filename" value={quoteattr(f"{stem}_shapes/{k}.obj")}/>'
                   f'<boolean name="face_normals" value="true"/>{_mitsuba_bsdf(mat)}{_mitsuba_emitter(mat)}</shape>')
    for s in d["spheres"]:
        mat = d["materials"][s["material"]]
        cx, cy, cz = s["center"]
        xml.append(f'  <shape type="sphere"><point name="center" x="{_num(cx)}" y="{_num(cy)}" z="{_num(cz)}"/>'
                   f'<float name="radius" value="{_num(s["radius"])}"/>{_mitsuba_bsdf(mat)}{_mitsuba_emitter(mat)}'
                   '</shape>')
    for light in d["point_lights"]:
        x, y, z = light["position"]
        kind = "point" if light["falloff"] == "inverse_square" else "point_nofalloff"
        xml.append(f'  <emitter type="{kind}"><point name="position" x="{_num(x)}" y="{_num(y)}" z="{_num(z)}"/>'
                   f'<rgb name="intensity" value="{_triple(light["intensity"])}"/></emitter>')
    xml.append("</scene>")
    path = folder / f"{stem}.xml"
    path.write_text("\n".join(xml) + "\n", encoding="utf-8")
    if any(light["falloff"] != "inverse_square" for light in d["point_lights"]):
        # Mitsuba's point light falls off as 1/d²: the one that does not is a plugin, registered by
        # STEM_render.py, which renders the scene (`mitsuba STEM.xml` alone cannot load it)
        render = folder / f"{stem}_render.py"
        render.write_text((Path(__file__).parent / "data" / "mitsuba_render.py").read_text(encoding="utf-8"),
                          encoding="utf-8")
        written.append(render)
    return [path, *written]


def export(loaded, to, folder, stem=None, spp=256):
    """The files of `loaded` in format `to` (one of FORMATS) in `folder`."""
    if to not in FORMATS:
        raise ExportError(f"--to {to!r}: choose one of {', '.join(FORMATS)}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stem = stem or loaded.name
    if to == "json":
        return to_json(loaded, folder, stem)
    if to == "obj":
        return to_obj(loaded, folder, stem)
    return to_mitsuba(loaded, folder, stem, spp)
