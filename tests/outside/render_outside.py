#!/usr/bin/env python3
"""Render gi-oracle scenes with two production renderers, LuxCoreRender and Blender Cycles.

Run with a Python that has `pyluxcore` (2.11.2) and `bpy` (5.0.1), never with gi-oracle's own
environment; this script does not import gi_oracle (it only runs its CLI, to export the scenes as
JSON, unless --box-json / --spheres-json give exported files):

    /tmp/outside/bin/python tests/outside/render_outside.py --out tests/outside/images

pyluxcore and bpy cannot share one process (their bundled libraries clash: "free(): invalid
pointer"), so the script runs itself once per engine (--engine lux / --engine cycles).

Each engine builds the scene from the exported JSON (camera basis and fields of view, polygons in
their vertex order, Lambertian albedos, mirror, glass, emission, point lights) with the
conventions written next to each setting below and in tests/outside/README.md. What it writes:

    LuxCore (PATHCPU):  lux_correct.exr, lux_correct.png, lux_default.png, lux_reinhard02.png,
                        lux_gamma22.exr, lux_red_mild.exr, lux_spheres_correct.exr,
                        lux_point_light_4pi.exr
    Cycles (CPU):       cycles_correct.exr, cycles_correct.png, cycles_filmic.png, cycles_agx.png,
                        cycles_fov45.exr, cycles_red_wall.exr
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
BOX_SCENE = HERE / "cornell_box_64.json"
SPHERES_SCENE = HERE / "cornell_spheres_64.json"
SEED = 1  # LuxCore's renderengine.seed must be >= 1; Cycles gets the same number
LUX_SPP = 1024
LUX_THREADS = os.cpu_count() or 1
LUX_ENGINE = "PATHCPU"
CYCLES_SPP = 1024


# --------------------------------------------------------------------------------------------
# scene (the JSON export of `gi-oracle scenes export SCENE --to json`)
# --------------------------------------------------------------------------------------------

def export_scene(gi_oracle: str, scene: Path, tmp: Path) -> Path:
    out = tmp / scene.stem
    subprocess.run([gi_oracle, "scenes", "export", str(scene), "--to", "json", "-o", str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    (path,) = sorted(out.glob("*.json"))
    return path


def load(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def triangles(polygon) -> list[tuple[int, int, int]]:
    """The oracle's split of a polygon: a fan (v0, v1, v2), (v0, v2, v3), ... in file order."""
    n = len(polygon["vertices"])
    return [(0, k, k + 1) for k in range(1, n - 1)]


def material_index(scene: dict, name: str) -> int:
    return [m["name"] for m in scene["materials"]].index(name)


def luminance(rgb) -> float:
    return 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]


def uv_sphere(center, radius, n_theta=256, n_phi=512):
    """A finely tessellated sphere (neither engine has an analytic one) with its outward normals;
    triangles counter-clockwise seen from outside."""
    c = np.asarray(center, float)
    th = np.linspace(0.0, math.pi, n_theta + 1)
    ph = np.linspace(0.0, 2.0 * math.pi, n_phi + 1)[:-1]
    T, P = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    v = c + radius * n
    idx = lambda i, j: i * n_phi + (j % n_phi)
    tris = []
    for i in range(n_theta):
        for j in range(n_phi):
            a, b, cc, d = idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j)
            if i != 0:
                tris.append((a, b, d))
            if i != n_theta - 1:
                tris.append((b, cc, d))
    tris = np.asarray(tris, np.int64)
    # orient counter-clockwise seen from outside
    p0, p1, p2 = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    outward = np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), (p0 + p1 + p2) / 3 - c) > 0
    tris[~outward] = tris[~outward][:, [0, 2, 1]]
    return v, tris, n


# --------------------------------------------------------------------------------------------
# image files
# --------------------------------------------------------------------------------------------

def write_exr(path: Path, rgb: np.ndarray) -> None:
    """A scanline OpenEXR of float32 R, G, B, uncompressed, row 0 at the top.

    Written by hand: the OpenEXR module cannot be imported once pyluxcore is loaded (their
    bundled libraries clash: "free(): invalid pointer")."""
    import struct
    rgb = np.ascontiguousarray(rgb, "<f4")
    H, W, _ = rgb.shape

    def attr(name, typ, data):
        return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<i", len(data)) + data

    chlist = b"".join(c.encode() + b"\0" + struct.pack("<iB3xii", 2, 0, 1, 1) for c in "BGR") + b"\0"
    box = struct.pack("<iiii", 0, 0, W - 1, H - 1)
    header = (b"\x76\x2f\x31\x01" + struct.pack("<i", 2)
              + attr("channels", "chlist", chlist)
              + attr("compression", "compression", b"\0")
              + attr("dataWindow", "box2i", box)
              + attr("displayWindow", "box2i", box)
              + attr("lineOrder", "lineOrder", b"\0")
              + attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
              + attr("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0))
              + attr("screenWindowWidth", "float", struct.pack("<f", 1.0))
              + b"\0")
    line = W * 3 * 4
    start = len(header) + 8 * H
    offsets = struct.pack(f"<{H}Q", *(start + y * (8 + line) for y in range(H)))
    blocks = b"".join(struct.pack("<ii", y, line) + rgb[y, :, 2].tobytes() + rgb[y, :, 1].tobytes()
                      + rgb[y, :, 0].tobytes() for y in range(H))
    Path(path).write_bytes(header + offsets + blocks)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def write_png8(path: Path, display: np.ndarray) -> None:
    from PIL import Image
    a = np.round(np.clip(display, 0, 1) * 255.0).astype(np.uint8)
    Image.fromarray(a, "RGB").save(path)


# --------------------------------------------------------------------------------------------
# LuxCoreRender
# --------------------------------------------------------------------------------------------

def _quiet(msg: str) -> None:
    pass


def lux_render(scene: dict, out: Path, name: str, spp: int, *, albedo_override=None,
               point_light_mode="intensity", pipelines=None) -> dict:
    """Render `scene` with LuxCore PATHCPU.

    pipelines: {output file name: (list of image-pipeline plugin property dicts, file type)}
    where file type "exr-linear" is the film's RGB output (radiance, no pipeline at all),
    "png-srgb" that output sRGB-encoded by this script (LuxCore has no sRGB plugin), and
    "png"/"exr" LuxCore's RGB_IMAGEPIPELINE output of that pipeline saved by LuxCore itself.
    """
    import pyluxcore

    pyluxcore.Init(_quiet)
    W, H = scene["width"], scene["height"]
    cam = scene["camera"]
    lscene = pyluxcore.Scene()
    props = pyluxcore.Properties()

    # camera: LuxCore's look-at camera has the oracle's handedness (its right is forward x up,
    # with GetOutputFloat's rows read bottom first); its film is one row lower than the oracle's
    # camera (graded `misaligned`, shifted 1 px down): the screen window is moved by one pixel,
    # 2/H of its height of 2, to put each row where the oracle's is.
    pos = np.asarray(cam["position"])
    tgt = pos + np.asarray(cam["forward"])
    ax = W / H
    dy = 2.0 / H * LUX_ROW_SHIFT
    props.Set(pyluxcore.Property("scene.camera.type", "perspective"))
    props.Set(pyluxcore.Property("scene.camera.lookat.orig", [float(x) for x in pos]))
    props.Set(pyluxcore.Property("scene.camera.lookat.target", [float(x) for x in tgt]))
    props.Set(pyluxcore.Property("scene.camera.up", [float(x) for x in cam["up"]]))
    # fieldofview is of the image's shorter side; the scenes here are square
    fov = cam["fov_y_deg"] if H <= W else cam["fov_x_deg"]
    props.Set(pyluxcore.Property("scene.camera.fieldofview", float(fov)))
    sx = -1.0 if LUX_MIRROR_X else 1.0
    props.Set(pyluxcore.Property("scene.camera.screenwindow",
                                 [-sx * ax, sx * ax, -1.0 + dy, 1.0 + dy] if ax >= 1 else
                                 [-sx, sx, -1 / ax + dy, 1 / ax + dy]))

    # materials
    for k, m in enumerate(scene["materials"]):
        p = f"scene.materials.m{k}"
        albedo = m["albedo"]
        if albedo_override and m["name"] in albedo_override:
            albedo = albedo_override[m["name"]]
        if m["dielectric"]:
            # the oracle's smooth dielectric is untinted: kr = kt = 1, Fresnel-weighted
            props.Set(pyluxcore.Property(p + ".type", "glass"))
            props.Set(pyluxcore.Property(p + ".kr", [1.0, 1.0, 1.0]))
            props.Set(pyluxcore.Property(p + ".kt", [1.0, 1.0, 1.0]))
            props.Set(pyluxcore.Property(p + ".interiorior", float(m["ior"])))
            props.Set(pyluxcore.Property(p + ".exteriorior", 1.0))
        elif max(m["mirror"]) > 0:
            assert max(albedo) == 0, "mixed lobes not built"
            props.Set(pyluxcore.Property(p + ".type", "mirror"))
            props.Set(pyluxcore.Property(p + ".kr", [float(x) for x in m["mirror"]]))
        else:
            # matte: Lambertian, reflecting on both sides like the oracle's surfaces
            props.Set(pyluxcore.Property(p + ".type", "matte"))
            props.Set(pyluxcore.Property(p + ".kd", [float(x) for x in albedo]))
        if max(m["emission"]) > 0:
            # radiance: gain 1 and no power/efficiency, so the emitted radiance is the colour;
            # a LuxCore triangle light emits on its geometric normal's side only, and its normal
            # is (v1 - v0) x (v2 - v0), the oracle's front
            props.Set(pyluxcore.Property(p + ".emission", [float(x) for x in m["emission"]]))
            props.Set(pyluxcore.Property(p + ".emission.gain", [1.0, 1.0, 1.0]))
            props.Set(pyluxcore.Property(p + ".emission.power", 0.0))
            props.Set(pyluxcore.Property(p + ".emission.efficency", 0.0))

    # polygons: one mesh per material
    by_mat: dict[int, list] = {}
    for poly in scene["polygons"]:
        by_mat.setdefault(poly["material"], []).append(poly)
    for k, polys in by_mat.items():
        verts, tris = [], []
        for poly in polys:
            base = len(verts)
            verts += [tuple(float(c) for c in v) for v in poly["vertices"]]
            tris += [(base + a, base + b, base + c) for a, b, c in triangles(poly)]
        lscene.DefineMesh(f"mesh{k}", verts, tris, None, None, None, None)
        props.Set(pyluxcore.Property(f"scene.objects.o{k}.shape", f"mesh{k}"))
        props.Set(pyluxcore.Property(f"scene.objects.o{k}.material", f"m{k}"))
    for s, sph in enumerate(scene.get("spheres", [])):
        v, t, n = uv_sphere(sph["center"], sph["radius"])
        lscene.DefineMesh(f"sphere{s}", [tuple(x) for x in v.tolist()], [tuple(x) for x in t.tolist()],
                          [tuple(x) for x in n.tolist()], None, None, None)
        props.Set(pyluxcore.Property(f"scene.objects.s{s}.shape", f"sphere{s}"))
        props.Set(pyluxcore.Property(f"scene.objects.s{s}.material", f"m{sph['material']}"))

    # point lights. In pyluxcore 2.11.2 a point light's gain x color is its power-like value:
    # the radiance it delivers is gain * color / (4 pi d^2) (graded: gain = I gives 1/(4 pi) of
    # the oracle's intensity), so the oracle's intensity I (W/sr) is gain = 4 pi I, color 1.
    for i, pl in enumerate(scene.get("point_lights", [])):
        assert pl["falloff"] == "inverse_square"
        p = f"scene.lights.pl{i}"
        I = [float(x) for x in pl["intensity"]]
        k = 4.0 * math.pi if point_light_mode == "intensity" else 1.0  # "power": the defect
        props.Set(pyluxcore.Property(p + ".type", "point"))
        props.Set(pyluxcore.Property(p + ".position", [float(x) for x in pl["position"]]))
        props.Set(pyluxcore.Property(p + ".color", [1.0, 1.0, 1.0]))
        props.Set(pyluxcore.Property(p + ".gain", [k * x for x in I]))
        props.Set(pyluxcore.Property(p + ".power", 0.0))
        props.Set(pyluxcore.Property(p + ".efficency", 0.0))
    bg = scene.get("background", [0, 0, 0])
    assert max(bg) == 0, "background not built"
    lscene.Parse(props)

    cfg = pyluxcore.Properties()
    S = lambda k, v: cfg.Set(pyluxcore.Property(k, v))
    S("renderengine.type", LUX_ENGINE)
    if LUX_ENGINE == "TILEPATHCPU":
        # tiles of aa.size^2 samples a pixel, one pass: the same image every run
        S("tilepath.sampling.aa.size", int(round(spp ** 0.5)))
        S("tile.multipass.enable", False)
    S("renderengine.seed", SEED)
    # PATHCPU stops when a polled check sees batch.haltspp reached, so a few extra samples
    # (about 1-3 %) land in some pixels: reruns with the same seed differ by noise.
    # --lux-engine TILEPATHCPU renders exactly spp samples a pixel and repeats bit for bit.
    S("native.threads.count", LUX_THREADS)
    S("sampler.type", "SOBOL" if LUX_ENGINE == "PATHCPU" else "TILEPATHSAMPLER")
    # no adaptive sampling (on by default, 0.95): every pixel gets spp samples, and the
    # noise estimate that steers it, taken at times of its own, cannot change the image
    S("sampler.sobol.adaptive.strength", 0.0)
    S("path.pathdepth.total", 1024)      # no depth limit in the oracle's `path`
    S("path.pathdepth.diffuse", 1024)
    S("path.pathdepth.glossy", 1024)
    S("path.pathdepth.specular", 1024)
    S("path.russianroulette.depth", 3)
    S("path.clamping.variance.maxvalue", 0.0)   # no clamping
    S("path.clamping.pdf.value", 0.0)
    S("path.hybridbackforward.enable", False)
    S("path.forceblackbackground.enable", False)
    S("film.width", W)
    S("film.height", H)
    S("film.filter.type", "NONE")   # each sample in the pixel it falls in: the oracle's box pixel
    S("batch.haltspp", spp)
    S("batch.halttime", 0)
    # image pipelines: pipeline 0 is a plain linear one (no plugin that changes values);
    # one more per requested pipeline output
    pipelines = pipelines or {}
    outputs = []  # (file, kind, pipeline index)
    S("film.imagepipelines.0.0.type", "TONEMAP_LINEAR")
    S("film.imagepipelines.0.0.scale", 1.0)
    pi = 1
    for fname, (plugins, kind) in pipelines.items():
        if kind in ("exr-linear", "png-srgb"):
            outputs.append((fname, kind, 0))
            continue
        for j, plug in enumerate(plugins):
            for key, val in plug.items():
                S(f"film.imagepipelines.{pi}.{j}.{key}", val)
        outputs.append((fname, kind, pi))
        pi += 1
    S("film.outputs.0.type", "RGB")
    S("film.outputs.0.filename", str(out / f"_{name}_rgb.exr"))
    for o, (fname, kind, idx) in enumerate(outputs, start=1):
        if kind in ("png", "exr"):
            S(f"film.outputs.{o}.type", "RGB_IMAGEPIPELINE")
            S(f"film.outputs.{o}.index", idx)
            S(f"film.outputs.{o}.filename", str(out / fname))
    config = pyluxcore.RenderConfig(cfg, lscene)
    session = pyluxcore.RenderSession(config)
    t0 = time.perf_counter()
    session.Start()
    while not session.HasDone():
        time.sleep(0.05)
        session.UpdateStats()
    dt = time.perf_counter() - t0
    session.UpdateStats()
    film = session.GetFilm()
    buf = np.zeros(W * H * 3, np.float32)
    film.GetOutputFloat(pyluxcore.FilmOutputType.RGB, buf)
    rgb = buf.reshape(H, W, 3)[::-1] if LUX_FLIP_ROWS else buf.reshape(H, W, 3)
    written = []
    for o, (fname, kind, idx) in enumerate(outputs, start=1):
        if kind == "exr-linear":
            write_exr(out / fname, rgb)
        elif kind == "png-srgb":
            write_png8(out / fname, srgb_encode(rgb))
        elif kind == "png":
            (out / fname).unlink(missing_ok=True)  # LuxCore keeps an old file as NAME.bak
            film.SaveOutput(str(out / fname), pyluxcore.FilmOutputType.RGB_IMAGEPIPELINE,
                            pyluxcore.Properties().Set(pyluxcore.Property("index", idx)))
        elif kind == "exr":
            # LuxCore's own EXR of the pipeline's float output is written as a float32 EXR here
            # (LuxCore's writer adds an alpha and uses its own compression; same values)
            b = np.zeros(W * H * 3, np.float32)
            film.GetOutputFloat(pyluxcore.FilmOutputType.RGB_IMAGEPIPELINE, b, idx)
            write_exr(out / fname, b.reshape(H, W, 3)[::-1] if LUX_FLIP_ROWS else b.reshape(H, W, 3))
        written.append(fname)
    session.Stop()
    pyluxcore.SetLogHandler(None)  # a Python log handler left set crashes at exit
    return {"render": name, "engine": f"LuxCore {pyluxcore.Version()} {LUX_ENGINE}", "spp": spp,
            "seconds": round(dt, 2), "files": written}


# The conventions found by grading (see README.md): set here so that they are easy to find.
LUX_MIRROR_X = False   # no mirroring: LuxCore's camera right is the oracle's (forward x up)
LUX_ROW_SHIFT = -1     # LuxCore's film is 1 px lower than the oracle's: move the window 1 px
LUX_FLIP_ROWS = True   # GetOutputFloat's row 0 is the picture's bottom: flip to top-first


def run_lux(box: dict, spheres: dict, out: Path, spp: int, only: set[str] | None) -> list[dict]:
    done = []
    want = lambda n: only is None or n in only
    if want("lux_box"):
        done.append(lux_render(box, out, "lux_box", spp, pipelines={
            "lux_correct.exr": ([], "exr-linear"),
            "lux_correct.png": ([], "png-srgb"),
            "lux_default.png": ([{"type": "TONEMAP_AUTOLINEAR"},
                                 {"type": "GAMMA_CORRECTION", "value": 2.2}], "png"),
            "lux_reinhard02.png": ([{"type": "TONEMAP_REINHARD02"},
                                    {"type": "GAMMA_CORRECTION", "value": 2.2}], "png"),
            # LuxCore's gamma is a lookup table (default 4096 entries, floor-indexed: values
            # below 1/4096 become 0, dark ones are biased low); a large table makes it the
            # power 1/2.2 of the radiance, clamped to [0, 1] as the plugin always does
            "lux_gamma22.exr": ([{"type": "GAMMA_CORRECTION", "value": 2.2,
                                  "table.size": 1 << 24}], "exr"),
            # ... and with LuxCore's own table, as a student gets it
            "lux_gamma22_table.exr": ([{"type": "GAMMA_CORRECTION", "value": 2.2}], "exr"),
        }))
    if want("lux_red_mild"):
        red = box["materials"][material_index(box, "red")]["albedo"]
        done.append(lux_render(box, out, "lux_red_mild", spp,
                               albedo_override={"red": [0.8 * x for x in red]},
                               pipelines={"lux_red_mild.exr": ([], "exr-linear")}))
    if want("lux_spheres"):
        done.append(lux_render(spheres, out, "lux_spheres", spp,
                               pipelines={"lux_spheres_correct.exr": ([], "exr-linear")}))
    if want("lux_point_4pi"):
        done.append(lux_render(spheres, out, "lux_point_4pi", spp, point_light_mode="power",
                               pipelines={"lux_point_light_4pi.exr": ([], "exr-linear")}))
    for f in out.glob("_lux_*"):
        f.unlink()
    return done


# --------------------------------------------------------------------------------------------
# Blender Cycles
# --------------------------------------------------------------------------------------------

def cycles_build(scene: dict, *, fov_y_deg=None, albedo_override=None, spp=CYCLES_SPP):
    import bpy
    from mathutils import Matrix

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    W, H = scene["width"], scene["height"]
    sc.render.engine = "CYCLES"
    cy = sc.cycles
    cy.device = "CPU"
    cy.samples = spp
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    cy.seed = SEED
    cy.use_animated_seed = False
    cy.pixel_filter_type = "BOX"          # box filter 1 px wide: the oracle's pixel
    cy.filter_width = 1.0
    cy.sample_clamp_direct = 0.0          # no clamping (indirect's default is 10)
    cy.sample_clamp_indirect = 0.0
    cy.use_light_tree = False
    cy.light_sampling_threshold = 0.0     # no light-sample cut-off
    cy.use_guiding = False
    cy.max_bounces = 1024                 # no depth limit in the oracle's `path`
    cy.diffuse_bounces = 1024
    cy.glossy_bounces = 1024
    cy.transmission_bounces = 1024
    cy.transparent_max_bounces = 1024
    cy.volume_bounces = 0
    cy.min_light_bounces = 0
    cy.min_transparent_bounces = 0
    cy.blur_glossy = 0.0
    cy.caustics_reflective = True
    cy.caustics_refractive = True
    cy.film_exposure = 1.0
    cy.auto_scrambling_distance = False
    cy.scrambling_distance = 1.0
    sc.render.film_transparent = False
    sc.render.resolution_x, sc.render.resolution_y = W, H
    sc.render.resolution_percentage = 100
    sc.render.pixel_aspect_x = sc.render.pixel_aspect_y = 1.0
    sc.render.use_border = False
    sc.render.use_compositing = False
    sc.render.use_sequencer = False
    sc.render.dither_intensity = 0.0       # no dither noise added to 8-bit outputs
    for k in dir(sc.render):               # no date / render-time stamps in the files' metadata
        if k.startswith("use_stamp"):
            setattr(sc.render, k, False)
    sc.display_settings.display_device = "sRGB"
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.view_settings.exposure = 0.0
    sc.view_settings.gamma = 1.0
    sc.view_settings.use_curve_mapping = False

    world = bpy.data.worlds.new("world")
    world.color = tuple(scene.get("background", [0, 0, 0]))
    world.use_nodes = True
    bgn = world.node_tree.nodes.get("Background")
    bgn.inputs["Color"].default_value = (*scene.get("background", [0, 0, 0]), 1.0)
    bgn.inputs["Strength"].default_value = 1.0
    sc.world = world

    # camera: Blender's camera looks down its local -Z with +Y up and +X right; the oracle's
    # basis (right = f x up, true up = right x f) is a rotation with the same handedness, so the
    # matrix's columns are right, up, -forward.
    c = scene["camera"]
    f, r, u = (np.asarray(c[k], float) for k in ("forward", "right", "up"))
    M = Matrix([[r[0], u[0], -f[0], c["position"][0]],
                [r[1], u[1], -f[1], c["position"][1]],
                [r[2], u[2], -f[2], c["position"][2]],
                [0, 0, 0, 1]])
    cam = bpy.data.cameras.new("camera")
    cam.type = "PERSP"
    cam.sensor_fit = "VERTICAL"           # the oracle's field of view is the vertical one
    cam.sensor_height = 24.0
    fy = math.radians(fov_y_deg if fov_y_deg is not None else c["fov_y_deg"])
    cam.lens = (cam.sensor_height / 2) / math.tan(fy / 2)
    cam.shift_x = cam.shift_y = 0.0
    cam.clip_start = 1e-3
    cam.clip_end = 1e7
    cam.dof.use_dof = False
    co = bpy.data.objects.new("camera", cam)
    sc.collection.objects.link(co)
    co.matrix_world = M
    sc.camera = co

    mats = []
    for m in scene["materials"]:
        albedo = m["albedo"]
        if albedo_override and m["name"] in albedo_override:
            albedo = albedo_override[m["name"]]
        mat = bpy.data.materials.new(m["name"])
        mat.use_nodes = True
        nt = mat.node_tree
        nt.nodes.clear()
        outn = nt.nodes.new("ShaderNodeOutputMaterial")
        assert not m["dielectric"] and max(m["mirror"]) == 0, "only Lambertian + emission built"
        diff = nt.nodes.new("ShaderNodeBsdfDiffuse")   # Lambertian (roughness 0), two-sided
        diff.inputs["Color"].default_value = (*albedo, 1.0)
        diff.inputs["Roughness"].default_value = 0.0
        shader = diff.outputs["BSDF"]
        if max(m["emission"]) > 0:
            # Cycles' mesh lights emit from both sides: mask the back with Backfacing, and let
            # light sampling pick the front only. Strength 1 with colour = radiance.
            em = nt.nodes.new("ShaderNodeEmission")
            em.inputs["Color"].default_value = (*m["emission"], 1.0)
            geo = nt.nodes.new("ShaderNodeNewGeometry")
            inv = nt.nodes.new("ShaderNodeMath")
            inv.operation = "SUBTRACT"
            inv.inputs[0].default_value = 1.0
            nt.links.new(geo.outputs["Backfacing"], inv.inputs[1])
            nt.links.new(inv.outputs["Value"], em.inputs["Strength"])
            add = nt.nodes.new("ShaderNodeAddShader")
            nt.links.new(shader, add.inputs[0])
            nt.links.new(em.outputs["Emission"], add.inputs[1])
            shader = add.outputs["Shader"]
            mat.cycles.emission_sampling = "FRONT"
        nt.links.new(shader, outn.inputs["Surface"])
        mats.append(mat)

    # polygons in their vertex order, split like the oracle's; Blender's face normal is the
    # counter-clockwise side, the oracle's front
    by_mat: dict[int, list] = {}
    for poly in scene["polygons"]:
        by_mat.setdefault(poly["material"], []).append(poly)
    for k, polys in by_mat.items():
        verts, faces = [], []
        for poly in polys:
            base = len(verts)
            verts += [tuple(v) for v in poly["vertices"]]
            faces += [(base + a, base + b, base + cc) for a, b, cc in triangles(poly)]
        me = bpy.data.meshes.new(f"mesh{k}")
        me.from_pydata(verts, [], faces)
        me.update()
        me.materials.append(mats[k])
        ob = bpy.data.objects.new(f"obj{k}", me)
        sc.collection.objects.link(ob)
    assert not scene.get("spheres") and not scene.get("point_lights"), "not built for Cycles"
    return sc


def cycles_save(sc, path: Path, fmt: str, view: str = "Standard", look: str = "None"):
    import bpy
    img = bpy.data.images["Render Result"]
    s = sc.render.image_settings
    sc.view_settings.view_transform = view
    sc.view_settings.look = look
    if fmt == "exr":
        s.file_format = "OPEN_EXR"
        s.color_mode = "RGB"
        s.color_depth = "32"
        s.exr_codec = "ZIP"
    else:
        s.file_format = "PNG"
        s.color_mode = "RGB"
        s.color_depth = "8"
        s.compression = 15
    img.save_render(str(path), scene=sc)
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"


def cycles_render(scene, out: Path, name: str, spp: int, saves, **kw) -> dict:
    import bpy
    sc = cycles_build(scene, spp=spp, **kw)
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=False)
    dt = time.perf_counter() - t0
    for fname, fmt, view in saves:
        cycles_save(sc, out / fname, fmt, view)
    return {"render": name, "engine": f"Blender Cycles {bpy.app.version_string}", "spp": spp,
            "seconds": round(dt, 2), "files": [s[0] for s in saves]}


def run_cycles(box: dict, out: Path, spp: int, only: set[str] | None) -> list[dict]:
    done = []
    want = lambda n: only is None or n in only
    if want("cycles_box"):
        done.append(cycles_render(box, out, "cycles_box", spp, [
            ("cycles_correct.exr", "exr", "Standard"),
            ("cycles_correct.png", "png", "Standard"),
            ("cycles_filmic.png", "png", "Filmic"),
            ("cycles_agx.png", "png", "AgX"),
        ]))
    if want("cycles_fov45"):
        done.append(cycles_render(box, out, "cycles_fov45", spp,
                                  [("cycles_fov45.exr", "exr", "Standard")], fov_y_deg=45.0))
    if want("cycles_red_wall"):
        done.append(cycles_render(box, out, "cycles_red_wall", spp,
                                  [("cycles_red_wall.exr", "exr", "Standard")],
                                  albedo_override={"red": [0.8, 0.1, 0.1]}))
    return done


# --------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "images")
    ap.add_argument("--engine", choices=["all", "lux", "cycles"], default="all")
    ap.add_argument("--only", nargs="*", help="renders to make (lux_box lux_red_mild lux_spheres "
                    "lux_point_4pi cycles_box cycles_fov45 cycles_red_wall); default all")
    ap.add_argument("--lux-spp", type=int, default=LUX_SPP)
    ap.add_argument("--cycles-spp", type=int, default=CYCLES_SPP)
    ap.add_argument("--lux-threads", type=int, default=LUX_THREADS,
                    help="LuxCore render threads (default: all cores)")
    ap.add_argument("--lux-engine", choices=["PATHCPU", "TILEPATHCPU"], default=LUX_ENGINE,
                    help="PATHCPU (default; reruns differ by noise) or TILEPATHCPU (the same "
                         "path tracer by tiles, exactly spp a pixel, bit-for-bit repeatable; "
                         "spp must be a square)")
    ap.add_argument("--gi-oracle", default=str(REPO / ".venv" / "bin" / "gi-oracle"),
                    help="the gi-oracle CLI, used only to export the scenes as JSON")
    ap.add_argument("--box-json", type=Path, help="cornell_box_64 already exported as JSON")
    ap.add_argument("--spheres-json", type=Path, help="cornell_spheres_64 already exported")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    only = set(a.only) if a.only else None

    with tempfile.TemporaryDirectory() as tmp:
        box_json = a.box_json or export_scene(a.gi_oracle, BOX_SCENE, Path(tmp))
        sph_json = a.spheres_json or export_scene(a.gi_oracle, SPHERES_SCENE, Path(tmp))
        if a.engine == "all":
            # one process per engine: pyluxcore and bpy cannot be loaded together
            rc = 0
            for eng in ("lux", "cycles"):
                cmd = [sys.executable, __file__, "--engine", eng, "--out", str(a.out),
                       "--box-json", str(box_json), "--spheres-json", str(sph_json),
                       "--lux-spp", str(a.lux_spp), "--cycles-spp", str(a.cycles_spp),
                       "--lux-threads", str(a.lux_threads), "--lux-engine", a.lux_engine]
                if a.only:
                    cmd += ["--only", *a.only]
                rc |= subprocess.run(cmd).returncode
            return rc
        box, sph = load(box_json), load(sph_json)
        if a.engine == "lux":
            globals()["LUX_THREADS"] = a.lux_threads
            globals()["LUX_ENGINE"] = a.lux_engine
            done = run_lux(box, sph, a.out.resolve(), a.lux_spp, only)
        else:
            done = run_cycles(box, a.out.resolve(), a.cycles_spp, only)
        for d in done:
            print(json.dumps(d), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
