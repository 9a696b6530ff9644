"""Rendering speed per method and scene, beside Mitsuba 3 where it is installed (`gi-oracle bench render`).

    gi-oracle bench render [--cases path:cornell_box,distribution:cornell_box,whitted:whitted_1980]
                           [--size 128] [--spp 64] [--repeat 1] [--mitsuba auto|off]
                           [--baseline PYTHON] [--json R.json] [--plot R.png]

A benchmark, not a test. Two kinds of figures:

- in this process, per case: the compile time (the first render with JAX's persistent cache off,
  less the second) and samples/s of the second render (camera samples; pixels/s for whitted, one
  sample per pixel), over every local device;
- whole process against whole process, for the `path` cases: `gi-oracle render` as a user runs it
  (python start, imports, scene loading, compilation or the cache, rendering, writing the EXR),
  cold (a fresh $GI_ORACLE_CACHE), warm (the same cache again) and warm on one device (how the speed
  scales with cores), and Mitsuba 3 `scalar_rgb` on the same scene and spp in its own process: the
  scene converted as a user would, the path tracer's reading of each material (Lambertian, mirror,
  smooth dielectric) and area emitters as OBJ meshes, `path` integrator without a depth limit, box
  filter, independent sampler. The images' agreement: the median relative difference of 8×8-pixel
  blocks, and the ratio of the image means. `--repeat` interleaves the warm runs of both.
  Where a warm run's time goes, ours and Mitsuba's side by side (medians over the warm runs): the
  stages each process timed itself ($GI_ORACLE_TIMINGS, gi_oracle.timings; the Mitsuba script's
  own clock) and "interpreter start and exit", the wall time less them.
- `--baseline PYTHON`: the same warm command run by another installation's interpreter (a venv of
  an earlier commit, say), with a cache of its own, interleaved with ours: its time over ours, by
  the medians of the warm runs (a speed-up above 1). A machine whose speed drifts between runs
  moves both alike.

The machine's load (os.getloadavg) is reported with the figures: a shared machine's numbers are
only comparable within one run.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from gi_oracle.runtime import resident

DEFAULT_CASES = "path:cornell_box,distribution:cornell_box,whitted:whitted_1980"

MITSUBA = textwrap.dedent("""
    import time
    start = time.perf_counter()
    import json, sys
    import numpy as np
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    marks = [("import", time.perf_counter())]
    d = json.load(open(sys.argv[1]))
    def bsdf(m):
        if m["dielectric"]:
            return {"type": "dielectric", "int_ior": m["ior"], "ext_ior": 1.0}
        if max(m["mirror"]) > 0:
            return {"type": "conductor", "material": "none",
                    "specular_reflectance": {"type": "rgb", "value": m["mirror"]}}
        return {"type": "twosided", "b": {"type": "diffuse", "reflectance": {"type": "rgb", "value": m["albedo"]}}}
    pos, fwd, up = (np.array(d[k]) for k in ("position", "forward", "up"))
    scene = {"type": "scene", "integrator": {"type": "path", "max_depth": -1},
             "sensor": {"type": "perspective", "fov": d["fov_y"], "fov_axis": "y",
                        "to_world": mi.ScalarTransform4f().look_at(origin=pos.tolist(), target=(pos + fwd).tolist(),
                                                                   up=up.tolist()),
                        "film": {"type": "hdrfilm", "width": d["width"], "height": d["height"],
                                 "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                        "sampler": {"type": "independent", "sample_count": d["spp"]}}}
    if max(d["background"]) > 0:
        scene["environment"] = {"type": "constant", "radiance": {"type": "rgb", "value": d["background"]}}
    for k, p in enumerate(d["polygons"]):
        m = d["materials"][p["material"]]
        name = f"{sys.argv[2]}_{k}.obj"
        with open(name, "w") as f:
            f.writelines("v %.9g %.9g %.9g\\n" % tuple(v) for v in p["vertices"])
            f.writelines(f"f 1 {i + 1} {i + 2}\\n" for i in range(1, len(p["vertices"]) - 1))
        scene[f"poly{k}"] = {"type": "obj", "filename": name, "face_normals": True, "bsdf": bsdf(m)}
        if max(m["emission"]) > 0:
            scene[f"poly{k}"]["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": m["emission"]}}
    for k, s in enumerate(d["spheres"]):
        m = d["materials"][s["material"]]
        scene[f"sphere{k}"] = {"type": "sphere", "center": s["center"], "radius": s["radius"], "bsdf": bsdf(m)}
        if max(m["emission"]) > 0:
            scene[f"sphere{k}"]["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": m["emission"]}}
    for k, l in enumerate(d["lights"]):
        scene[f"light{k}"] = {"type": "point", "position": l["position"],
                              "intensity": {"type": "rgb", "value": l["intensity"]}}
    loaded = mi.load_dict(scene)
    marks.append(("scene", time.perf_counter()))
    image = mi.render(loaded)
    marks.append(("render", time.perf_counter()))
    np.save(sys.argv[2] + ".npy", np.array(image))
    marks.append(("write", time.perf_counter()))
    ends = [start] + [t for _, t in marks]
    json.dump({"stages": [[name, ends[k + 1] - ends[k]] for k, (name, _) in enumerate(marks)],
               "total_s": ends[-1] - start}, open(sys.argv[2] + ".timings.json", "w"))
""")


def cores():
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def load():
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def parse_cases(text):
    cases = []
    for item in text.split(","):
        method, _, scene = item.strip().partition(":")
        if not scene:
            raise SystemExit(f"bench render: a case is METHOD:SCENE, not {item!r}")
        cases.append((method, scene))
    return cases


# --- in this process ------------------------------------------------------------------------------

def in_process(method, scene, size, spp):
    """Compile time and samples/s of one method on one scene, rendered twice in this process."""
    import jax

    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene

    loaded = load_scene(scene, size, size)
    spp = 1 if method in ("whitted", "radiosity") else spp
    cached = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # a true compile time, whatever the user's cache
    try:
        t0 = time.perf_counter()
        render(loaded, method, spp=spp, seed=0, progress=False)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = render(loaded, method, spp=spp, seed=1, progress=False)
        second = time.perf_counter() - t0
    finally:
        jax.config.update("jax_enable_compilation_cache", cached)
    samples = size * size * spp
    return {"method": method, "scene": scene, "size": size, "spp": spp, "devices": jax.local_device_count(),
            "compile_s": round(max(first - second, 0.0), 3), "render_s": round(second, 3),
            "samples_per_s": round(samples / second), "mean": np.round(result.rgb.mean(axis=(0, 1)), 5).tolist(),
            "load": round(load(), 2)}


# --- whole processes --------------------------------------------------------------------------------

def timed(command, **kwargs):
    """(wall seconds, CPU seconds of the child, CompletedProcess)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, **kwargs)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), done


CPU = {}  # command label → CPU seconds of its last run (a shared machine's wall times need them beside)


STAGES = {}  # command label → the stages of each of its runs, with "interpreter start and exit"


def _stages(label, wall, path):
    """Record the stages a process wrote to `path` (gi_oracle.timings' form), and the rest of its wall time."""
    try:
        report = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return
    stages = dict(report["stages"])
    stages["interpreter start and exit"] = max(wall - report["total_s"], 0.0)
    STAGES.setdefault(label, []).append(stages)


def median_stages(runs):
    """{stage: median seconds} over runs (a stage missing from a run counts as 0 there), in the first run's order."""
    names = list(dict.fromkeys(["interpreter start and exit"] + [n for run in runs for n in run]))
    return {n: round(float(np.median([run.get(n, 0.0) for run in runs])), 3) for n in names}


def _environment(cache, resident=None):
    """The environment of a `gi-oracle` command of the bench's: its own cache, and the resident
    process of the folder `resident` (gi-oracle serve), or none."""
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "XLA_FLAGS")}
    env["GI_ORACLE_CACHE"] = str(cache)
    if resident is None:
        env["GI_ORACLE_RESIDENT"] = "0"
    else:
        env.pop("GI_ORACLE_RESIDENT", None)
        env["XDG_RUNTIME_DIR"] = str(resident)
    return env


def ours(scene, size, spp, out, cache, devices=None, python=None, label="ours", resident=None):
    """Wall time of `gi-oracle render SCENE --method path` in a process of its own (by `python`, this
    interpreter unless given; handed to the resident process of `resident` if given), its stages
    kept in STAGES."""
    env = _environment(cache, resident)
    timings_file = Path(out).with_suffix(".timings.json")
    timings_file.unlink(missing_ok=True)
    env["GI_ORACLE_TIMINGS"] = str(timings_file)
    command = [python or sys.executable, "-m", "gi_oracle"] + (["--devices", str(devices)] if devices else []) + [
        "render", scene, "--method", "path", "--spp", str(spp), "--width", str(size), "--height", str(size),
        "--no-progress", "-o", str(out)]
    # run from the bench's own folder: `python -m` puts the current folder first on sys.path, and a checkout
    # there (the bench started in ours) would lend the baseline its modules
    wall, cpu, done = timed(command, env=env, cwd=Path(out).parent)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)}: {done.stderr.strip()[-500:]}")
    run = f"{label}_{devices or 'all'}"
    CPU.setdefault(run, []).append(round(cpu, 2))
    _stages(run, wall, timings_file)
    return wall


class Resident:
    """`gi-oracle serve` for the bench's renders: its socket in `folder`, the bench's cache."""

    def __init__(self, folder, cache):
        folder.mkdir(mode=0o700, exist_ok=True)
        self.folder, self.env = folder, _environment(cache, folder)
        self.path = resident.socket_path(self.env)
        self.log = open(folder / "serve.log", "w")
        self.process = subprocess.Popen([sys.executable, "-m", "gi_oracle", "serve", "--idle-timeout", "30"],
                                        env=self.env, cwd=folder, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 120
        while resident.status(self.path) is None:
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"gi-oracle serve did not start: {(folder / 'serve.log').read_text()[-500:]}")
            time.sleep(0.1)

    def served(self):
        found = resident.status(self.path)
        return found["served"] if found else None

    def close(self):
        resident.stop(self.path)
        try:
            self.process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.process.kill()
        self.log.close()


def can_run_gi_oracle(python):
    """Whether `python` runs and imports an installed gi_oracle."""
    try:
        done = subprocess.run([python, "-c", "import gi_oracle"], capture_output=True, timeout=120)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


def mitsuba_python():
    python = os.environ.get("GI_ORACLE_MITSUBA_PYTHON", sys.executable)
    ok = subprocess.run([python, "-c", "import mitsuba"], capture_output=True).returncode == 0
    return python if ok else None


def mitsuba_description(scene, size, spp):
    """The scene as the path tracer reads it, for the Mitsuba script (None if Mitsuba cannot show it:
    a point light without inverse-square falloff)."""
    from gi_oracle.scenes import load_scene

    loaded = load_scene(scene, size, size)
    s, m = loaded.scene, loaded.scene.materials
    lights = s.lights
    count = int(lights.count)
    if not np.all(np.asarray(lights.inverse_square)[:count]):
        return None
    return {
        "width": size, "height": size, "spp": spp, "position": np.asarray(s.camera.position).tolist(),
        "forward": np.asarray(s.camera.forward).tolist(), "up": np.asarray(s.camera.up).tolist(),
        "fov_y": float(2 * np.degrees(np.arctan(s.camera.tan_half_fov[1]))),
        "background": np.asarray(s.background).tolist(),
        "materials": [dict(albedo=m.albedo[k].tolist(), mirror=m.mirror[k].tolist(), dielectric=bool(m.dielectric[k]),
                           ior=float(m.ior[k]), emission=m.emission[k].tolist()) for k in range(len(m.ior))],
        "polygons": [dict(vertices=np.asarray(p.vertices).tolist(), material=int(p.material)) for p in loaded.polygons],
        "spheres": [dict(center=np.asarray(c).tolist(), radius=float(r), material=int(k)) for c, r, k in loaded.spheres],
        "lights": [dict(position=np.asarray(lights.position[k]).tolist(), intensity=np.asarray(lights.intensity[k]).tolist())
                   for k in range(count)]}


def mitsuba(python, description, folder):
    """Wall time of Mitsuba 3 rendering the description in a process of its own, and its image."""
    (folder / "mitsuba.json").write_text(json.dumps(description))
    wall, cpu, done = timed([python, "-c", MITSUBA, str(folder / "mitsuba.json"), str(folder / "mitsuba")])
    CPU.setdefault("mitsuba", []).append(round(cpu, 2))
    if done.returncode != 0:
        raise RuntimeError(f"mitsuba: {done.stderr.strip()[-500:]}")
    _stages("mitsuba", wall, folder / "mitsuba.timings.json")
    return wall, np.load(folder / "mitsuba.npy").astype(np.float64)


def agreement(a, b, block=8):
    """Median relative difference of block×block means, and the ratio of the image means."""
    h, w = (a.shape[0] // block) * block, (a.shape[1] // block) * block
    blocks = lambda x: x[:h, :w].reshape(h // block, block, w // block, block, 3).mean(axis=(1, 3))
    ba, bb = blocks(a), blocks(b)
    lit = bb > 1e-3 * max(float(bb.mean()), 1e-30)
    rel = np.abs(ba - bb)[lit] / bb[lit]
    return {"block_median_rel": round(float(np.median(rel)), 4) if rel.size else None,
            "mean_ratio": round(float(a.mean() / b.mean()), 4) if b.mean() > 0 else None}


def head_to_head(scene, size, spp, repeat, use_mitsuba, baseline=None):
    """Whole-process times of ours (cold, warm, warm on one device), Mitsuba's and the `baseline`
    interpreter's (warm), interleaved."""
    from gi_oracle.images import read_image

    python = mitsuba_python() if use_mitsuba else None
    description = mitsuba_description(scene, size, spp) if python else None
    row = {"scene": scene, "size": size, "spp": spp, "cores": cores(), "load_before": round(load(), 2)}
    with tempfile.TemporaryDirectory(prefix="gi-oracle-bench-") as tmp:
        folder = Path(tmp)
        out = folder / "ours.exr"
        row["ours_cold_s"] = round(ours(scene, size, spp, out, folder / "cache"), 2)
        warm, one, theirs, base, kept = [], [], [], [], []
        if baseline:  # its first run fills its own cache
            ours(scene, size, spp, folder / "baseline.exr", folder / "baseline-cache", python=baseline, label="baseline")
        server = Resident(folder / "run", folder / "cache")
        try:
            ours(scene, size, spp, folder / "resident.exr", folder / "cache", label="resident_first", resident=server.folder)
            for _ in range(repeat):
                warm.append(round(ours(scene, size, spp, out, folder / "cache"), 2))
                kept.append(round(ours(scene, size, spp, folder / "resident.exr", folder / "cache", label="resident",
                                       resident=server.folder), 2))
                if baseline:
                    base.append(round(ours(scene, size, spp, folder / "baseline.exr", folder / "baseline-cache",
                                           python=baseline, label="baseline"), 2))
                if description is not None:
                    wall, image = mitsuba(python, description, folder)
                    theirs.append(round(wall, 2))
                one.append(round(ours(scene, size, spp, out, folder / "cache", devices=1), 2))
            served = server.served()
        finally:
            server.close()
        mine = np.asarray(read_image(out).rgb, np.float64)
        if served != repeat + 1:
            raise RuntimeError(f"gi-oracle serve served {served} of the {repeat + 1} renders handed to it")
        if not np.array_equal(np.asarray(read_image(folder / "resident.exr").rgb, np.float64), mine):
            raise RuntimeError("the resident process's render differs from the command's own")
        row.update(ours_warm_s=warm, ours_warm_one_device_s=one, ours_resident_s=kept)
        row["cold_over_warm"] = round(min(warm) / row["ours_cold_s"], 3)
        row["cores_speedup"] = round(min(one) / min(warm), 3)
        if theirs:
            row["mitsuba_s"] = theirs
            row["speed_vs_mitsuba_warm"] = round(min(theirs) / min(warm), 3)
            row["speed_vs_mitsuba_cold"] = round(min(theirs) / row["ours_cold_s"], 3)
            row["speed_vs_mitsuba_resident"] = round(min(theirs) / min(kept), 3)
            row["agreement"] = agreement(mine[..., :3], image)
        else:
            row["mitsuba_s"] = None
        if base:
            row.update(baseline=baseline, baseline_warm_s=base,
                       speed_vs_baseline=round(float(np.median(base)) / float(np.median(warm)), 3))
    row["cpu_s"] = dict(CPU)  # ours_all: cold first, then warm; ours_1: one device; mitsuba
    CPU.clear()
    warm_stages = STAGES.get("ours_all", [])[1:]  # the warm runs (the first filled the cache)
    row["ours_warm_stages_s"] = median_stages(warm_stages) if warm_stages else None
    row["mitsuba_stages_s"] = median_stages(STAGES["mitsuba"]) if STAGES.get("mitsuba") else None
    row["ours_resident_stages_s"] = median_stages(STAGES["resident_all"]) if STAGES.get("resident_all") else None
    STAGES.clear()
    row["load_after"] = round(load(), 2)
    return row


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    cases = results["cases"]
    axes[0].bar([f"{c['method']}\n{c['scene']}" for c in cases], [c["samples_per_s"] for c in cases])
    axes[0].set_ylabel("samples/s (whitted: pixels/s)")
    axes[0].set_title("in process, after compilation")
    labels, values = [], []
    for h in results["whole_process"]:
        for name, key in (("ours cold", "ours_cold_s"), ("ours warm", "ours_warm_s"),
                          ("ours 1 device", "ours_warm_one_device_s"), ("Mitsuba 3", "mitsuba_s")):
            v = h.get(key)
            if v:
                labels.append(f"{name}\n{h['scene']}")
                values.append(min(v) if isinstance(v, list) else v)
    axes[1].bar(labels, values)
    axes[1].set_ylabel("seconds, whole process")
    axes[1].set_title("path, whole command")
    for ax in axes:
        ax.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="gi-oracle bench render", description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=DEFAULT_CASES, help=f"METHOD:SCENE,... (default {DEFAULT_CASES})")
    parser.add_argument("--size", type=int, default=128, help="image width and height")
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=1, help="warm whole-process runs of each (interleaved)")
    parser.add_argument("--mitsuba", choices=("auto", "off"), default="auto")
    parser.add_argument("--baseline", default=None, metavar="PYTHON",
                        help="another installation's python (an earlier commit's venv): its warm `gi-oracle render` "
                             "interleaved with ours, and its time over ours")
    parser.add_argument("--no-whole", action="store_true", help="only the in-process figures")
    parser.add_argument("--json", default=None, help="write the results here")
    parser.add_argument("--plot", default=None, help="write a bar chart here (PNG)")
    parser.add_argument("--processes", type=int, nargs="+", default=None, metavar="N",
                        help="instead: the first case as N local processes of one jax.distributed run, "
                             "time and efficiency for each N (benchmarks.scaling), e.g. 1 2 4")
    args = parser.parse_args(argv)
    if args.baseline and not can_run_gi_oracle(args.baseline):
        parser.error(f"--baseline {args.baseline}: not a python that can import gi_oracle")
    cases = parse_cases(args.cases)
    if args.processes:
        return _scaling(cases[0], args)

    import jax

    devices = jax.local_devices()
    results = {"devices": len(devices), "device_kind": devices[0].device_kind, "cases": [], "whole_process": []}
    print(f"{len(devices)} × {devices[0].device_kind}, {args.size}×{args.size}, {args.spp} spp, load {load():.2f}")
    print(f"{'method':13s} {'scene':15s} {'compile s':>9s} {'render s':>9s} {'samples/s':>11s}")
    for method, scene in cases:
        r = in_process(method, scene, args.size, args.spp)
        results["cases"].append(r)
        print(f"{method:13s} {scene:15s} {r['compile_s']:9.2f} {r['render_s']:9.2f} {r['samples_per_s']:11.0f}",
              flush=True)
    if not args.no_whole:
        for scene in sorted({s for m, s in cases if m == "path"}):
            h = head_to_head(scene, args.size, args.spp, max(1, args.repeat), args.mitsuba == "auto", args.baseline)
            results["whole_process"].append(h)
            print(f"\npath on {scene}, whole process ({h['cores']} cores, load {h['load_before']} → {h['load_after']}):")
            print(f"  gi-oracle render, fresh cache   {h['ours_cold_s']:7.2f} s")
            print(f"  gi-oracle render, warm cache    {min(h['ours_warm_s']):7.2f} s   (second/first {h['cold_over_warm']})")
            print(f"  same, one device                {min(h['ours_warm_one_device_s']):7.2f} s   "
                  f"({h['cores_speedup']}× faster on {h['cores']} devices)")
            print(f"  same, by `gi-oracle serve`      {min(h['ours_resident_s']):7.2f} s   (the same image, bit for bit)")
            if h["mitsuba_s"]:
                print(f"  Mitsuba 3 scalar_rgb            {min(h['mitsuba_s']):7.2f} s   speed ratio (Mitsuba time / ours): "
                      f"{h['speed_vs_mitsuba_warm']} warm, {h['speed_vs_mitsuba_cold']} cold, "
                      f"{h['speed_vs_mitsuba_resident']} by gi-oracle serve")
                print(f"  agreement: 8×8 blocks median |rel| {h['agreement']['block_median_rel']}, "
                      f"mean ratio {h['agreement']['mean_ratio']}")
            else:
                print("  Mitsuba 3: not installed (pip install mitsuba) or not applicable")
            for who, key in (("ours, warm", "ours_warm_stages_s"), ("ours, by gi-oracle serve", "ours_resident_stages_s"),
                             ("Mitsuba 3", "mitsuba_stages_s")):
                if h.get(key):
                    shown = ", ".join(f"{name} {seconds:.2f}" for name, seconds in h[key].items())
                    print(f"  where a warm run's time goes, {who} (s, medians): {shown}")
            if "baseline_warm_s" in h:
                print(f"  baseline, warm cache            {min(h['baseline_warm_s']):7.2f} s   speed ratio (median "
                      f"baseline / median ours): {h['speed_vs_baseline']} ({h['baseline']})")
            print(f"  CPU seconds: {h['cpu_s']}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    if args.plot:
        plot(results, args.plot)
    return 0


def _scaling(case, args):
    """`--processes`: strong scaling of one case over local processes (benchmarks.scaling)."""
    from .scaling import scaling

    method, scene = case
    if any(n < 1 for n in args.processes):
        raise SystemExit("--processes: counts must be positive")

    def command(i, folder):
        return ["render", scene, "--method", method, "--spp", str(args.spp), "--width", str(args.size),
                "--height", str(args.size), "-o", os.path.join(folder, f"p{i}.exr"), "--no-progress"]

    print(f"{method} {scene} {args.size}×{args.size} {args.spp} spp over local processes, one device each "
          f"({len(os.sched_getaffinity(0))} cores, load {load():.2f})")
    report = scaling(command, args.processes)
    report.update(method=method, scene=scene, size=args.size, spp=args.spp)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
