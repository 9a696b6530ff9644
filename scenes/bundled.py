"""The bundled scenes, written as Python that produces their JSON files.

`python -m gi_oracle.scenes.bundled [--data scenes/data/cornell_box.md]` rewrites every
`<name>.json` beside this file. The Cornell box is built from the Cornell Program of Computer
Graphics' published data (geometry and measured spectra, transcribed in scenes/data/cornell_box.md);
the tests regenerate it from that file and compare it with the shipped JSON.
"""

import argparse
import json
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
LIGHT_DROP_MM = 0.5  # the light sits 0.5 mm below the ceiling: no coincident surfaces


def _header(name, description):
    return {"format": "gi-oracle-scene", "version": 1, "name": name, "description": description}


def parse_cornell_md(text):
    """Camera, quads and spectra from the Markdown transcription of the Cornell box data."""
    sections = {}
    current = None
    for line in text.splitlines():
        if line.startswith("#"):
            current = line.lstrip("#").strip()
            sections[current] = []
        elif current is not None:
            sections[current].append(line)

    def numbers(line):
        return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]

    quads = {}
    for title, lines in sections.items():
        if title.startswith("Walls"):
            name = None
            for line in lines:
                m = re.match(r"^(\w[\w ]*) \((\w+)\):", line.strip())
                if m:
                    name = (m.group(1).lower().replace(" ", "_"), m.group(2))
                    quads[name] = []
                elif name and numbers(line):
                    quads[name].append(numbers(line))
        if title.startswith("Short block") or title.startswith("Tall block"):
            block = "short_block" if title.startswith("Short") else "tall_block"
            faces = [numbers(l) for l in lines if "|" in l]
            quads[(block, "white")] = faces
    light = [numbers(l) for l in sections["Light source (emitter)"] if len(numbers(l)) == 3]
    em_pairs = re.findall(r"(\d+):\s*([\d.]+)", " ".join(sections["Light source (emitter)"]))
    table = [numbers(l) for l in sections["Surface reflectances (Lambertian), measured every 4 nm from 400 to 700 nm"]
             if len(numbers(l)) == 4]
    camera = {}
    for line in sections["Camera"]:
        line = line.strip().lstrip("- ")
        for key in ("position", "direction", "up"):
            if line.startswith(key + " "):
                camera[key] = numbers(line)
        if line.startswith("focal length"):
            focal, film = line.split(",")
            camera["focal_length_m"] = numbers(focal)[0]
            camera["film_m"] = numbers(film)
    return {
        "camera": camera, "quads": quads, "light": light,
        "emission": {"wavelengths": [float(w) for w, _ in em_pairs], "values": [float(v) for _, v in em_pairs]},
        "reflectance": {
            "wavelengths": [r[0] for r in table],
            "white": [r[1] for r in table], "green": [r[2] for r in table], "red": [r[3] for r in table],
        },
    }


def _quad(vertices, material, name):
    return {"type": "quad", "name": name, "vertices": vertices, "material": material}


def _flat_quads(quad_list):
    return [[q[3 * k:3 * k + 3] for k in range(4)] for q in quad_list]


def cornell_box(md_text, *, spheres=False):
    d = parse_cornell_md(md_text)
    cam = d["camera"]
    refl = d["reflectance"]
    wl = refl["wavelengths"]
    materials = {
        "white": {"albedo": {"wavelengths": wl, "values": refl["white"]}},
        "red": {"albedo": {"wavelengths": wl, "values": refl["red"]}},
        "green": {"albedo": {"wavelengths": wl, "values": refl["green"]}},
        "light": {"emission": d["emission"], "albedo": 0.0},
    }
    shapes = []
    for (name, colour), verts in d["quads"].items():
        if name in ("short_block", "tall_block"):
            if spheres:
                continue
            for k, q in enumerate(_flat_quads(verts)):
                shapes.append(_quad(q, "white", f"{name}_{k}"))
        else:
            shapes.append(_quad(verts, colour, name))
    light = [[x, y - LIGHT_DROP_MM, z] for x, y, z in d["light"]]
    shapes.append(_quad(light, "light", "light"))
    focal, film = cam["focal_length_m"] * 1000, cam["film_m"][1] * 1000  # m → mm: only the ratio counts
    scene = _header("cornell_spheres" if spheres else "cornell_box", "")
    scene.update({
        "camera": {"position": cam["position"], "direction": cam["direction"], "up": cam["up"],
                   "focal_length": focal, "film_size": [film, film], "width": 256, "height": 256},
        "background": [0.0, 0.0, 0.0],
        "ambient": [0.0, 0.0, 0.0],
        "max_depth": 5,
        "materials": materials,
        "shapes": shapes,
        "lights": [],
    })
    if not spheres:
        scene["description"] = (
            "The Cornell box from the published measurements (geometry in mm, measured reflectance "
            f"and emission spectra); the light is moved {LIGHT_DROP_MM} mm below the ceiling. Diffuse "
            "interreflection and colour bleeding: render with --method path or radiosity.")
        return scene
    scene["description"] = (
        "The Cornell box with a mirror sphere and a glass sphere (ior 1.5) instead of the blocks, lit by "
        "its area light and a point light just below it: reflection, refraction, caustics.")
    materials["mirror"] = {"kr": 0.95, "ks": 0.0}
    materials["glass"] = {"kr": 0.1, "kt": 0.9, "ior": 1.5}
    for m in ("white", "red", "green"):
        materials[m]["ks"] = 0.0
    shapes.append({"type": "sphere", "name": "mirror_sphere", "center": [400.0, 100.0, 380.0],
                   "radius": 100.0, "material": "mirror"})
    shapes.append({"type": "sphere", "name": "glass_sphere", "center": [170.0, 100.0, 200.0],
                   "radius": 100.0, "material": "glass"})
    scene["ambient"] = [0.02, 0.02, 0.02]
    scene["lights"] = [{"type": "point", "position": [278.0, 540.0, 279.5],
                        "intensity": [120000.0, 110000.0, 90000.0], "falloff": "inverse_square"}]
    return scene


def whitted_1980():
    tiles = []
    n, size = 8, 1.0
    for i in range(n):
        for j in range(n):
            x0, z0 = -n * size / 2 + i * size, -2.0 + j * size
            tiles.append(_quad([[x0, 0.0, z0 + size], [x0 + size, 0.0, z0 + size], [x0 + size, 0.0, z0],
                                [x0, 0.0, z0]], "red_tile" if (i + j) % 2 else "yellow_tile", f"tile_{i}_{j}"))
    scene = _header("whitted_1980", "After Whitted's 1980 picture: a mirror sphere and a glass sphere over a "
                    "checkered floor, under a point light and a blue sky: the recursive ray tree.")
    scene.update({
        "camera": {"position": [0.0, 1.6, -6.0], "look_at": [0.0, 0.9, 1.0], "up": [0.0, 1.0, 0.0],
                   "fov_y_deg": 40.0, "width": 320, "height": 240},
        "background": [0.35, 0.55, 0.95],
        "ambient": [0.15, 0.15, 0.15],
        "max_depth": 6,
        "materials": {
            "red_tile": {"ka": [0.6, 0.1, 0.1], "kd": [0.7, 0.1, 0.1], "ks": 0.0},
            "yellow_tile": {"ka": [0.6, 0.6, 0.1], "kd": [0.8, 0.8, 0.1], "ks": 0.0},
            "mirror": {"ka": 0.02, "kd": 0.05, "ks": 0.6, "ns": 60.0, "kr": 0.8},
            "glass": {"ka": 0.0, "kd": 0.0, "ks": 0.5, "ns": 120.0, "kr": 0.1, "kt": 0.85, "ior": 1.5},
        },
        "shapes": tiles + [
            {"type": "sphere", "name": "mirror_sphere", "center": [0.9, 1.0, 2.2], "radius": 1.0, "material": "mirror"},
            {"type": "sphere", "name": "glass_sphere", "center": [-0.6, 1.0, 0.4], "radius": 0.75, "material": "glass"},
        ],
        "lights": [{"type": "point", "position": [-4.0, 8.0, -4.0], "intensity": [1.0, 1.0, 1.0], "falloff": "none"}],
    })
    return scene


def _ground(material, half=6.0, y=0.0):
    return _quad([[-half, y, half], [half, y, half], [half, y, -half], [-half, y, -half]], material, "ground")


def shadows():
    scene = _header("shadows", "One effect: hard shadows. Two spheres and a cube on a plane under two point "
                    "lights (one inverse-square, one without falloff): each casts its own shadow.")
    scene.update({
        "camera": {"position": [0.0, 3.0, -7.0], "look_at": [0.0, 0.5, 0.0], "up": [0.0, 1.0, 0.0],
                   "fov_y_deg": 45.0, "width": 200, "height": 150},
        "background": [0.0, 0.0, 0.0], "ambient": [0.1, 0.1, 0.1], "max_depth": 1,
        "materials": {
            "floor": {"ka": 0.3, "kd": 0.8},
            "ball": {"ka": [0.3, 0.1, 0.1], "kd": [0.8, 0.2, 0.2], "ks": 0.3, "ns": 30.0},
            "box": {"ka": [0.1, 0.1, 0.3], "kd": [0.2, 0.3, 0.8]},
        },
        "shapes": [_ground("floor"),
                   {"type": "sphere", "center": [-1.2, 0.8, 0.0], "radius": 0.8, "material": "ball"},
                   {"type": "sphere", "center": [1.5, 0.5, 1.0], "radius": 0.5, "material": "ball"}]
                  + _box([0.2, 0.0, -1.5], 0.6, "box"),
        "lights": [{"type": "point", "position": [2.0, 6.0, -2.0], "intensity": [40.0, 40.0, 40.0],
                    "falloff": "inverse_square"},
                   {"type": "point", "position": [-4.0, 3.0, -1.0], "intensity": [0.3, 0.3, 0.25], "falloff": "none"}],
    })
    return scene


def _box(corner, size, material):
    """Six outward-facing quads of an axis-aligned cube (CCW seen from outside)."""
    x, y, z = corner
    s = size
    p = [[x, y, z], [x + s, y, z], [x + s, y + s, z], [x, y + s, z],
         [x, y, z + s], [x + s, y, z + s], [x + s, y + s, z + s], [x, y + s, z + s]]
    faces = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (3, 7, 6, 2), (0, 4, 7, 3), (1, 2, 6, 5)]
    return [_quad([p[k] for k in f], material, f"box_{i}") for i, f in enumerate(faces)]


def reflection():
    scene = _header("reflection", "One effect: mirror reflection. A mirror wall and a mirror sphere reflect "
                    "coloured spheres and each other (max_depth 4: reflections of reflections).")
    scene.update({
        "camera": {"position": [0.0, 2.0, -6.0], "look_at": [0.0, 1.0, 1.0], "up": [0.0, 1.0, 0.0],
                   "fov_y_deg": 50.0, "width": 200, "height": 150},
        "background": [0.05, 0.05, 0.1], "ambient": [0.1, 0.1, 0.1], "max_depth": 4,
        "materials": {
            "floor": {"ka": 0.2, "kd": 0.6},
            "mirror": {"ka": 0.0, "kd": 0.0, "kr": 0.9},
            "red": {"ka": [0.3, 0.0, 0.0], "kd": [0.9, 0.1, 0.1], "ks": 0.4, "ns": 50.0},
            "green": {"ka": [0.0, 0.3, 0.0], "kd": [0.1, 0.9, 0.1], "ks": 0.4, "ns": 50.0},
        },
        "shapes": [_ground("floor"),
                   _quad([[-3.0, 0.0, 3.0], [-3.0, 3.0, 3.0], [3.0, 3.0, 3.0], [3.0, 0.0, 3.0]], "mirror", "mirror_wall"),
                   {"type": "sphere", "center": [0.0, 1.0, 1.0], "radius": 1.0, "material": "mirror"},
                   {"type": "sphere", "center": [-2.0, 0.5, -0.5], "radius": 0.5, "material": "red"},
                   {"type": "sphere", "center": [2.0, 0.5, -0.5], "radius": 0.5, "material": "green"}],
        "lights": [{"type": "point", "position": [0.0, 6.0, -4.0], "intensity": [1.0, 1.0, 1.0], "falloff": "none"}],
    })
    # the wall's front side must face the camera (−z): vertices are CCW seen from −z
    return scene


def refraction():
    scene = _header("refraction", "One effect: refraction by Snell's law with total internal reflection. A glass "
                    "prism (ior 1.5) and a glass sphere before a striped wall; inside the prism, rays past the "
                    "critical angle (41.81°) reflect totally.")
    stripes = []
    for k in range(10):
        x0 = -5.0 + k
        stripes.append(_quad([[x0, 0.0, 4.0], [x0, 5.0, 4.0], [x0 + 1.0, 5.0, 4.0], [x0 + 1.0, 0.0, 4.0]],
                             "stripe_a" if k % 2 else "stripe_b", f"stripe_{k}"))
    # the prism stands 5 cm above the floor: a face coincident with the floor would z-fight
    a, b, c = [-2.2, 0.05, 0.0], [-0.2, 0.05, 0.0], [-1.2, 0.05, 1.7]
    top = lambda p: [p[0], 2.5, p[2]]
    prism = [
        {"type": "triangle", "vertices": [top(a), top(b), top(c)], "material": "glass"},
        {"type": "triangle", "vertices": [a, c, b], "material": "glass"},
        _quad([a, b, top(b), top(a)], "glass", "prism_front"),
        _quad([b, c, top(c), top(b)], "glass", "prism_right"),
        _quad([c, a, top(a), top(c)], "glass", "prism_left"),
    ]
    scene.update({
        "camera": {"position": [0.0, 1.5, -6.0], "look_at": [0.0, 1.2, 1.0], "up": [0.0, 1.0, 0.0],
                   "fov_y_deg": 45.0, "width": 200, "height": 150},
        "background": [0.2, 0.2, 0.2], "ambient": [0.2, 0.2, 0.2], "max_depth": 8,
        "materials": {
            "floor": {"ka": 0.2, "kd": 0.5},
            "stripe_a": {"ka": [0.5, 0.5, 0.1], "kd": [0.8, 0.8, 0.2]},
            "stripe_b": {"ka": [0.1, 0.1, 0.5], "kd": [0.2, 0.2, 0.8]},
            "glass": {"ka": 0.0, "kd": 0.0, "ks": 0.3, "ns": 80.0, "kr": 0.05, "kt": 0.95, "ior": 1.5},
        },
        "shapes": [_ground("floor")] + stripes + prism + [
            {"type": "sphere", "center": [1.6, 1.0, 0.5], "radius": 1.0, "material": "glass"}],
        "lights": [{"type": "point", "position": [0.0, 6.0, -3.0], "intensity": [1.0, 1.0, 1.0], "falloff": "none"}],
    })
    return scene


def all_scenes(md_text):
    return {
        "cornell_box": cornell_box(md_text),
        "cornell_spheres": cornell_box(md_text, spheres=True),
        "whitted_1980": whitted_1980(),
        "shadows": shadows(),
        "reflection": reflection(),
        "refraction": refraction(),
    }


def dumps(scene):
    return json.dumps(scene, indent=1) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(HERE / "data" / "cornell_box.md"))
    args = parser.parse_args(argv)
    for name, scene in all_scenes(Path(args.data).read_text()).items():
        (HERE / f"{name}.json").write_text(dumps(scene))
        print(f"wrote {name}.json")


if __name__ == "__main__":
    main()
