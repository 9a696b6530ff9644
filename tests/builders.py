"""Builders the tests share: scene dicts (docs/scene_format.md) and synthetic images with known truth.

Test modules import from here, never from one another (a test module imported elsewhere runs its
collection twice and ties unrelated files together).
"""

import numpy as np


# --- Scene pieces ---------------------------------------------------------------------------------

def quad(center, normal, size, material):
    """A square of side `size` about `center`, its front side (counter-clockwise) facing `normal`."""
    c, n = np.asarray(center, float), np.asarray(normal, float)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t = np.cross(n, a)
    t /= np.linalg.norm(t)
    b = np.cross(n, t)
    h = size / 2
    v = [c - h * t - h * b, c + h * t - h * b, c + h * t + h * b, c - h * t + h * b]
    if np.dot(np.cross(v[1] - v[0], v[2] - v[0]), n) < 0:
        v = v[::-1]
    return {"type": "quad", "vertices": [[float(x) for x in p] for p in v], "material": material}


# --- Radiosity's small scenes ---------------------------------------------------------------------

def box_quads(size):
    """The six faces of an axis-aligned box [0, X]×[0, Y]×[0, Z], CCW seen from inside (normals inward)."""
    X, Y, Z = size
    return [
        [[0, 0, 0], [0, 0, Z], [X, 0, Z], [X, 0, 0]],  # floor, normal +y
        [[0, Y, 0], [X, Y, 0], [X, Y, Z], [0, Y, Z]],  # ceiling, normal −y
        [[0, 0, 0], [0, Y, 0], [0, Y, Z], [0, 0, Z]],  # x = 0, normal +x
        [[X, 0, 0], [X, 0, Z], [X, Y, Z], [X, Y, 0]],  # x = X, normal −x
        [[0, 0, 0], [X, 0, 0], [X, Y, 0], [0, Y, 0]],  # z = 0, normal +z
        [[0, 0, Z], [0, Y, Z], [X, Y, Z], [X, 0, Z]],  # z = Z, normal −z
    ]


def furnace_box(size=(2.0, 1.0, 1.5), albedo=0.7, emission=0.4, width=24, height=16):
    """A closed box whose every wall has the same albedo and emission; the camera inside."""
    X, Y, Z = size
    return {
        "format": "gi-oracle-scene", "version": 1, "name": "furnace_box",
        "camera": {"position": [0.3 * X, 0.55 * Y, 0.15 * Z], "look_at": [0.6 * X, 0.4 * Y, Z], "up": [0, 1, 0],
                   "fov_y_deg": 90, "width": width, "height": height},
        "materials": {"wall": {"albedo": albedo, "emission": emission}},
        "shapes": [{"type": "quad", "vertices": q, "material": "wall"} for q in box_quads(size)],
    }


def small_cornell(width=16, height=16, point_light=False):
    """A 1 m Cornell-like box in RGB: white, red and green walls, a block on the floor, a ceiling light."""
    quads = box_quads((1.0, 1.0, 1.0))
    mats = ["white", "white", "red", "green", "white", "white"]
    shapes = [{"type": "quad", "vertices": q, "material": m} for q, m in zip(quads, mats)]
    # a block 0.3 × 0.4 × 0.3 standing on the floor, faces outward (CCW seen from outside)
    x0, x1, z0, z1, h = 0.2, 0.5, 0.4, 0.7, 0.4
    block = [
        [[x0, h, z0], [x0, h, z1], [x1, h, z1], [x1, h, z0]],  # top, normal +y
        [[x0, 0, z0], [x0, h, z0], [x1, h, z0], [x1, 0, z0]],  # z = z0, normal −z
        [[x0, 0, z1], [x1, 0, z1], [x1, h, z1], [x0, h, z1]],  # z = z1, normal +z
        [[x0, 0, z0], [x0, 0, z1], [x0, h, z1], [x0, h, z0]],  # x = x0, normal −x
        [[x1, 0, z0], [x1, h, z0], [x1, h, z1], [x1, 0, z1]],  # x = x1, normal +x
    ]
    shapes += [{"type": "quad", "vertices": q, "material": "white"} for q in block]
    y = 0.999
    shapes.append({"type": "quad", "material": "light",
                   "vertices": [[0.4, y, 0.4], [0.6, y, 0.4], [0.6, y, 0.6], [0.4, y, 0.6]]})  # faces down
    data = {
        "format": "gi-oracle-scene", "version": 1, "name": "small_cornell",
        "camera": {"position": [0.5, 0.5, 0.02], "look_at": [0.5, 0.5, 1.0], "up": [0, 1, 0],
                   "fov_y_deg": 80, "width": width, "height": height},  # inside: the box is closed
        "materials": {"white": {"albedo": [0.75, 0.75, 0.75]}, "red": {"albedo": [0.65, 0.06, 0.05]},
                      "green": {"albedo": [0.12, 0.45, 0.1]}, "light": {"emission": [8.0, 7.0, 5.0]}},
        "shapes": shapes,
    }
    if point_light:
        data["lights"] = [{"type": "point", "position": [0.5, 0.9, 0.5], "intensity": [1.0, 1.0, 1.0]}]
    return data


def load(data, **kw):
    from gi_oracle.scenes import scene_from_dict

    return scene_from_dict(data, None, **kw)


def solid_angle_of_centred_rectangle(a, b, h):
    """Solid angle of an a × b rectangle seen from a point at height h above its centre."""
    return 4.0 * np.arcsin(a * b / np.sqrt((a * a + 4 * h * h) * (b * b + 4 * h * h)))


# --- The grading tests' synthetic scene -----------------------------------------------------------
# Walls, a checkered floor, a bright emitter, a diffuse ball with its shadow, a mirror ball and a
# glass ball, each of the last three with a variant without that feature, rendered at any sub-pixel
# offset. Monte Carlo noise is Gaussian with a known per-sample variance s², so a render at n spp
# is μ + N(0, s²/n).

H, W = 72, 96
REF_SPP = 256


def _disk(x, y, cx, cy, r):
    return ((x - cx) ** 2 + (y - cy) ** 2) < r * r


def synthetic_image(shift=(0.0, 0.0), features=("shadows", "reflection", "refraction"), aa=3):
    """The true image μ: the analytic scene box-filtered over each pixel (aa × aa samples),
    pixel centres moved by `shift` = (dx, dy) pixels."""
    offs = (np.arange(aa) + 0.5) / aa - 0.5
    acc = np.zeros((H, W, 3))
    for oy in offs:
        for ox in offs:
            y, x = np.mgrid[0:H, 0:W].astype(np.float64)
            x = x + 0.5 + ox + shift[0]
            y = y + 0.5 + oy + shift[1]
            acc += _scene(x, y, features)
    return (acc / aa ** 2).astype(np.float32)


def synthetic_image_filtered(weight, radius, n=8):
    """The true image through another renderer's pixel filter: `weight(offset)` (separable, in
    pixels, zero beyond `radius`) over n × n sub-pixel samples per pixel."""
    offs = (np.arange(-radius * n, radius * n) + 0.5) / n
    w = np.array([weight(o) for o in offs])
    acc, total = np.zeros((H, W, 3)), 0.0
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    for oy, wy in zip(offs, w):
        for ox, wx in zip(offs, w):
            if wy * wx:
                acc += wy * wx * _scene(x + 0.5 + ox, y + 0.5 + oy, ("shadows", "reflection", "refraction"))
                total += wy * wx
    return (acc / total).astype(np.float32)


def synthetic_material_ids():
    """What each pixel centre of the synthetic scene sees, as the oracle's material-index buffer."""
    y, x = np.mgrid[0:H, 0:W] + 0.5
    ids = np.zeros((H, W), int)
    ids[x < W * 0.2], ids[x > W * 0.8] = 1, 2
    ids[y > H * 0.62] = 3
    ids[(np.abs(x - W / 2) < 12) & (y < 4)] = 4
    ids[(x - 34) ** 2 + (y - 42) ** 2 < 121] = 5
    ids[(x - 70) ** 2 + (y - 44) ** 2 < 100] = 6
    ids[(x - 50) ** 2 + (y - 22) ** 2 < 64] = 7
    return ids


def _scene(x, y, features):
    img = np.zeros(x.shape + (3,))
    wall = 0.35 + 0.25 * (1 - y / H)
    img[...] = np.stack([wall, wall, wall * 0.95], -1)
    img[x < W * 0.2] = [0.55, 0.08, 0.07]
    img[x > W * 0.8] = [0.09, 0.5, 0.1]
    floor = y > H * 0.62
    checker = ((np.floor(x / 8) + np.floor(y / 8)) % 2) * 0.25 + 0.3
    img[floor] = np.stack([checker, checker, checker], -1)[floor] * (0.7 + 0.6 * (y[floor] / H))[..., None]
    light = (np.abs(x - W / 2) < 12) & (y < 4)
    img[light] = 8.0
    if "shadows" in features:
        shadow = floor & (((x - 34) / 16) ** 2 + ((y - 58) / 4) ** 2 < 1)
        img[shadow] *= 0.25
    ball = _disk(x, y, 34, 42, 11)
    shade = np.clip(0.2 + 0.8 * ((34 - x) * 0.3 + (30 - y) * 0.7) / 11, 0.05, 1.2)
    img[ball] = np.stack([0.7 * shade, 0.6 * shade, 0.2 * shade], -1)[ball]
    mirror = _disk(x, y, 70, 44, 10)
    if "reflection" in features:
        stripes = 0.15 + 0.5 * (np.sin((y - 44) * 0.9 + (x - 70) * 0.3) > 0)
        img[mirror] = np.stack([stripes * 0.9, stripes, stripes * 1.1], -1)[mirror]
    else:
        img[mirror] = 0.04
    glass = _disk(x, y, 50, 22, 8)
    if "refraction" in features:
        inner = 0.3 + 0.4 * (np.cos((x - 50) * 1.2) > 0) * (1 - ((y - 22) / 8) ** 2)
        img[glass] = np.stack([inner, inner * 0.8, inner * 0.6], -1)[glass] + 0.03
    else:
        img[glass] = 0.03
    return img


def per_sample_variance(mu):
    """s² of one Monte Carlo sample: relative noise of 0.8 plus a floor."""
    return (0.8 * mu + 0.03) ** 2


def mc(mu, spp, seed, s2=None):
    rng = np.random.default_rng(seed)
    s2 = per_sample_variance(mu) if s2 is None else s2
    return (mu + rng.standard_normal(mu.shape) * np.sqrt(s2 / spp)).astype(np.float32)


def synthetic_reference(truth):
    """The oracle's reference of the synthetic scene: `truth` at REF_SPP samples (seed 1), its variance."""
    from gi_oracle.benchmarks.grading import Reference

    return Reference(mc(truth, REF_SPP, seed=1), (per_sample_variance(truth) / REF_SPP).astype(np.float32),
                     REF_SPP, "path", "synthetic")


# --- Hostile image files --------------------------------------------------------------------------
# Each is small on disk and claims (or is) something a grader must refuse before decoding.

def _png_chunk(kind, data):
    import struct
    import zlib

    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_claiming(path, width, height, depth=8, colour_type=0, zeros=None):
    """A PNG whose IHDR says width × height; its zlib stream inflates to `zeros` zero bytes
    (default 64 rows' worth: a few KB on disk)."""
    import struct
    import zlib

    row = 1 + width * {0: 1, 2: 3, 4: 2, 6: 4}[colour_type] * depth // 8
    zeros = 64 * row if zeros is None else zeros
    stream, block = zlib.compressobj(9), b"\0" * min(zeros, 1 << 20)
    idat = b"".join(stream.compress(block[:min(len(block), zeros - i)]) for i in range(0, zeros, len(block)))
    idat += stream.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour_type, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", idat)
                     + _png_chunk(b"IEND", b""))
    return path


def exr_claiming(path, width, height, data_window_only=False):
    """A 5 × 4 EXR whose header is patched to claim a width × height data (and display) window."""
    import struct

    from gi_oracle.images import write_image

    write_image(path, np.ones((4, 5, 3), np.float32))
    data = bytearray(path.read_bytes())
    for key in (b"dataWindow\0box2i\0",) + (() if data_window_only else (b"displayWindow\0box2i\0",)):
        i = data.index(key) + len(key) + 4
        data[i:i + 16] = struct.pack("<4i", 0, 0, width - 1, height - 1)
    path.write_bytes(bytes(data))
    return path


def hostile_images(folder):
    """{name: path} of files no grader may decode: a PNG claiming 13000², a 16-bit PNG claiming
    8000², an EXR claiming 50000², one whose data window alone is 50000², a FIFO, a link to
    /dev/zero, a PPM claiming 10⁹ pixels, and a folder named like an image."""
    import os

    files = {
        "big.png": png_claiming(folder / "big.png", 13000, 13000),
        "big16.png": png_claiming(folder / "big16.png", 8000, 8000, depth=16, colour_type=2),
        "big.exr": exr_claiming(folder / "big.exr", 50000, 50000),
        "window.exr": exr_claiming(folder / "window.exr", 50000, 50000, data_window_only=True),
        "fifo.exr": folder / "fifo.exr",
        "zero.pfm": folder / "zero.pfm",
        "big.ppm": folder / "big.ppm",
        "folder.png": folder / "folder.png",
    }
    os.mkfifo(files["fifo.exr"])
    os.symlink("/dev/zero", files["zero.pfm"])
    files["big.ppm"].write_bytes(b"P6\n100000 10000\n255\n" + b"\0" * 100)
    files["folder.png"].mkdir()
    return files


# --- A grading worker with planted misbehaviour ---------------------------------------------------

def planted_grader(task):
    """A worker for `gi_oracle.cli.grade.grade_in_workers` whose student's name says how the
    submission misbehaves: kills its worker, exits it, floods its memory, hangs in Python, or hangs
    where no signal reaches. Any other student is graded for real (`grade_student`)."""
    import os
    import signal
    import time

    student = task[0]
    if student == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    if student == "exit":
        os._exit(3)
    if student == "flood":  # 3 GiB: refused under a 2 GiB address-space limit; untouched, so harmless without
        np.empty(3 << 30, np.uint8)
    if student == "hang":
        time.sleep(3600)
    if student == "stuck":
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})  # the worker's own timer cannot stop it
        time.sleep(3600)
    from gi_oracle.cli.grade import grade_student

    return grade_student(task)


# -- a long-running command's output, read line by line (grade --watch, check --watch) ----------------

def output_lines(proc):
    """A queue of proc's stdout lines, filled by a daemon thread (read with `next_line`)."""
    import queue
    import threading

    lines = queue.Queue()

    def read():
        for line in proc.stdout:
            lines.put(line.rstrip("\n"))

    threading.Thread(target=read, daemon=True).start()
    return lines


def next_line(lines, seen, prefixes, timeout_s=180):
    """The next line starting with one of `prefixes` (every line read goes to `seen`)."""
    import queue
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1)
        except queue.Empty:
            continue
        seen.append(line)
        if line.startswith(prefixes):
            return line
    raise AssertionError(f"no line starting {prefixes} within {timeout_s} s: {seen[-20:]}")


def student_module(name):
    """A module of tests/students/ imported in this process (a stand-in for a student's submission)."""
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students", name)
    spec = importlib.util.spec_from_file_location(f"student_{name[:-3]}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
