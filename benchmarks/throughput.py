"""Intersection throughput across engines: `gi-oracle bench intersect`, `bench rays`, `bench score`.

    gi-oracle bench intersect [--scenes cornell_box] [--meshes 1000,200000] [--mesh-file F.ply]
                              [--kinds primary,diffuse,shadow] [--engines oracle-float32,...]
                              [--rays 65536] [--repeat 3] [--json R.json] [--plot R.png]
    gi-oracle bench rays --scene S --kind K [--rays N] [--seed S] -o rays.npz
    gi-oracle bench score --rays rays.npz --hits hits.npz [--seconds S] [--json R.json]

Scenes: bundled ones (or scene files), and generated meshes in the Cornell room: a closed bumpy
sphere of about the asked number of triangles (or a mesh file, scaled into the room) standing in
the box's floor, back wall and ceiling. Ray kinds as in benchmarks.rays. Each engine runs the
same rays; the engines' runs are interleaved (engine A, B, C, A, B, C, ...) and each figure is the
best of `--repeat` runs after a warm-up (compilation is reported apart), timed by the process's CPU
time (`--clock wall` for wall time), so that a shared machine's load falls on none: compare the
ratios of one run, not figures of different runs (the header says how XLA is set up: devices, vector
width, cache; `python -m gi_oracle.benchmarks.library_call` measures a user's plain process). Every
engine's answers are scored against the oracle in float64 (`--reference`): agreement is the
fraction of rays with the same verdict (benchmarks.rays.agreement), so a fast wrong engine shows
as wrong. The machine's load (os.getloadavg) is printed with the figures.
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from . import engines as E
from . import rays as R

DEFAULT_MESHES = "1000,200000"
ROOM = np.array([278.0, 200.0, 280.0]), 150.0  # centre and radius of the generated mesh in the Cornell box (mm)


def bumpy_sphere(n_triangles, center, radius, seed=0):
    """A closed latitude–longitude sphere of about n_triangles triangles with random radii."""
    lat = max(4, int(np.sqrt(n_triangles / 4)))
    lon = 2 * lat
    rng = np.random.default_rng(seed)
    th = np.pi * np.arange(lat + 1) / lat
    ph = 2 * np.pi * np.arange(lon) / lon
    r = radius * (1 + 0.05 * rng.random((lat + 1, lon)))
    r[0], r[-1] = radius, radius
    x = r * np.sin(th)[:, None] * np.cos(ph)[None]
    y = r * np.cos(th)[:, None] * np.ones_like(ph)[None]
    z = r * np.sin(th)[:, None] * np.sin(ph)[None]
    v = np.stack([x, y, z], -1).reshape(-1, 3) + center
    a, b = np.meshgrid(np.arange(lat), np.arange(lon), indexing="ij")
    p, q = a * lon + b, a * lon + (b + 1) % lon
    s, t = (a + 1) * lon + b, (a + 1) * lon + (b + 1) % lon
    upper = np.stack([p, t, q], -1)[1:].reshape(-1, 3)
    lower = np.stack([p, s, t], -1)[:-1].reshape(-1, 3)
    return v, np.concatenate([upper, lower])


def _write_ply(path, v, f):
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\n"
              f"property float y\nproperty float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\n"
              "end_header\n").encode()
    faces = np.zeros(len(f), np.dtype([("n", "u1"), ("i", "<i4", 3)]))
    faces["n"], faces["i"] = 3, f
    path.write_bytes(header + np.asarray(v, "<f4").tobytes() + faces.tobytes())


def mesh_in_room(v, f, name):
    """The Cornell box's floor, ceiling, back wall and light with a mesh (scaled into the room) on show."""
    from gi_oracle.scenes import load_scene, scene_from_dict

    box = load_scene("cornell_box")
    center, radius = ROOM
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - (lo + hi) / 2) * (2 * radius / max(float(np.max(hi - lo)), 1e-12)) + center
    raw = json.loads(json.dumps(box.raw))
    raw["shapes"] = [s for s in raw["shapes"] if s.get("name") in ("floor", "ceiling", "back_wall", "light")]
    folder = Path(tempfile.mkdtemp(prefix="gi-oracle-bench-"))
    _write_ply(folder / "mesh.ply", v, f)
    raw["shapes"].append({"type": "mesh", "file": "mesh.ply", "material": "white"})
    loaded = scene_from_dict(raw, folder / "scene.json")
    return loaded._replace(name=name)


def bench_scenes(scene_names, mesh_sizes, mesh_files):
    """[(name, LoadedScene)] of the bundled scenes, generated meshes and mesh files asked for."""
    from gi_oracle.scenes import load_scene
    from gi_oracle.scenes.meshes import load_mesh

    out = [(name, load_scene(name)) for name in scene_names]
    for n in mesh_sizes:
        v, f = bumpy_sphere(n, np.zeros(3), 1.0)
        out.append((f"mesh_{len(f)}", mesh_in_room(v, f, f"mesh_{len(f)}")))
    for path in mesh_files:
        v, f = load_mesh(Path(path))
        out.append((Path(path).stem, mesh_in_room(v, f, Path(path).stem)))
    return out


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


def compare(rays, engine_list, reference, repeat, notes, clock="cpu"):
    """{engine name: score dict (with compile_s)} for one ray set, the engines' runs interleaved.

    `cpu` times by the process's CPU time: on a shared machine another program's slice of the
    cores does not count against whichever engine happened to be running (every peer runs on one
    thread; the oracle's CPU time counts all of XLA's threads, which is no advantage to it)."""
    now = CLOCKS[clock]
    ready = []
    for engine in engine_list:
        try:
            engine.prepare(rays)
            ready.append(engine)
        except E.EngineUnavailable as e:
            notes.append(f"{engine.name}: skipped: {e}")
    answers, first, best = {}, {}, {}
    for engine in ready:  # warm-up: compilation, caches
        t0 = now()
        answers[engine.name] = engine.run(rays)
        first[engine.name] = now() - t0
        best[engine.name] = np.inf
    for _ in range(repeat):
        for engine in ready:
            t0 = now()
            engine.run(rays)
            best[engine.name] = min(best[engine.name], now() - t0)
    if reference.name in answers:
        ref = answers[reference.name]
    else:
        reference.prepare(rays)
        ref = reference.run(rays)
    out = {}
    for name, answer in answers.items():
        s = R.score(rays, ref, answer, best[name] if repeat else first[name])
        s["compile_s"] = max(0.0, first[name] - s["seconds"])
        out[name] = s
    return out


def plot(results, path):
    """rays/s against triangles, log–log, one line per engine and ray kind."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    lines = {}
    for r in results:
        lines.setdefault((r["engine"], r["kind"]), []).append((r["triangles"], r["rays_per_s"]))
    styles = {"primary": "-", "diffuse": "--", "shadow": ":"}
    names = sorted({engine for engine, _ in lines})
    colours = {e: f"C{i}" for i, e in enumerate(names)}  # one colour per engine, one line style per ray kind
    for (engine, kind), pts in sorted(lines.items()):
        pts.sort()
        x, y = zip(*pts)
        ax.plot(x, y, styles.get(kind, "-"), color=colours[engine], marker="o", label=f"{engine} {kind}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("triangles")
    ax.set_ylabel("rays per second")
    ax.set_title("Ray intersection throughput (same rays, one run)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _csv(text):
    return [s for s in text.split(",") if s]


def main(argv=None):
    parser = argparse.ArgumentParser(prog="gi-oracle bench intersect", description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="cornell_box", help="bundled scene names or scene files, comma-separated")
    parser.add_argument("--meshes", default=DEFAULT_MESHES, help="triangle counts of generated meshes in the room")
    parser.add_argument("--mesh-file", action="append", default=[], help="an OBJ or PLY mesh to show in the room")
    parser.add_argument("--kinds", default=",".join(R.KINDS))
    parser.add_argument("--engines", default=",".join(E.ENGINES))
    parser.add_argument("--reference", default="oracle-float64", help="the engine every engine is scored against")
    parser.add_argument("--rays", type=int, default=65536, help="rays per set")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                        help="time by the process's CPU time (default: fair on a shared machine) or wall time")
    parser.add_argument("--json", default=None)
    parser.add_argument("--plot", default=None)
    args = parser.parse_args(argv)
    kinds = _csv(args.kinds)
    for k in kinds:
        if k not in R.KINDS:
            raise R.RaySetError(f"--kinds: unknown kind {k!r}: use {', '.join(R.KINDS)}")
    try:
        sizes = [int(n) for n in _csv(args.meshes)]
        engine_list = E.engines(_csv(args.engines))
        reference = next((e for e in engine_list if e.name == args.reference), None) or E.engines([args.reference])[0]
    except ValueError as e:
        raise R.RaySetError(f"bench intersect: {e}") from None
    results, notes = [], []
    try:
        on = sorted(os.sched_getaffinity(0))
        where = f"this process on core {on[0]}" if len(on) == 1 else f"this process on {len(on)} cores"
    except (AttributeError, OSError):
        where = "this process on every core"
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} on "
          f"{os.cpu_count()} cores ({where}); rays per {args.clock} second, best of {args.repeat} interleaved runs")
    from gi_oracle import runtime

    print(runtime.describe())  # the configuration the oracle runs with here
    header = f"{'scene':<16}{'triangles':>10} {'kind':<8} {'engine':<15}{'rays/s':>12}{'×embree':>9}{'agree %':>9}{'compile s':>10}"
    print(header)
    for name, loaded in bench_scenes(_csv(args.scenes), sizes, args.mesh_file):
        for kind in kinds:
            rays = R.make_rays(loaded, kind, args.rays, args.seed, name)
            scores = compare(rays, engine_list, reference, args.repeat, notes, args.clock)
            base = scores.get("embree", {}).get("rays_per_s")
            for engine, s in scores.items():
                row = dict(s, scene=name, triangles=len(rays.triangles), kind=kind, engine=engine,
                           vs_embree=(s["rays_per_s"] / base) if base else None)
                results.append(row)
                ratio = f"{row['vs_embree']:9.3f}" if base else f"{'':>9}"
                print(f"{name:<16}{row['triangles']:>10} {kind:<8} {engine:<15}{s['rays_per_s']:>12,.0f}{ratio}"
                      f"{100 * s['agreement']:>9.2f}{s['compile_s']:>10.1f}", flush=True)
    for note in dict.fromkeys(notes):
        print("note:", note)
    print(f"load average {os.getloadavg()[0]:.2f} after the run")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"load_average": os.getloadavg(), "clock": args.clock, "results": results, "notes": list(dict.fromkeys(notes))},
                      f, indent=1)
    if args.plot and results:
        plot(results, args.plot)
    return 0


def rays_main(argv=None):
    parser = argparse.ArgumentParser(prog="gi-oracle bench rays", description="write a ray set (.npz) any program can read")
    parser.add_argument("--scene", required=True, help="bundled scene name or scene file")
    parser.add_argument("--kind", required=True, choices=R.KINDS)
    parser.add_argument("--rays", type=int, default=65536)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args(argv)
    from gi_oracle.scenes import load_scene

    rays = R.make_rays(load_scene(args.scene), args.kind, args.rays, args.seed)
    R.save_rays(args.output, rays)
    print(f"{rays.n} {rays.kind} rays of {rays.scene} ({len(rays.triangles)} triangles, {len(rays.spheres)} spheres)"
          f" -> {args.output}")
    return 0


def score_main(argv=None):
    parser = argparse.ArgumentParser(prog="gi-oracle bench score",
                                     description="score another engine's hits (t, prim) against the oracle's")
    parser.add_argument("--rays", required=True, help="a ray set from gi-oracle bench rays")
    parser.add_argument("--hits", required=True, help=".npz with t (N,) and prim (N,)")
    parser.add_argument("--seconds", type=float, default=None, help="the engine's time for all rays: gives rays/s")
    parser.add_argument("--reference", default="oracle-float64", choices=("oracle-float32", "oracle-float64"))
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    rays = R.load_rays(args.rays)
    answer = R.load_hits(args.hits, rays.n)
    reference = E.engines([args.reference])[0]
    reference.prepare(rays)
    s = R.score(rays, reference.run(rays), answer, args.seconds)
    line = f"{s['rays']} {rays.kind} rays of {rays.scene}: agreement {100 * s['agreement']:.3f} % " \
           f"({s['disagreeing']} disagree)"
    if "rays_per_s" in s:
        line += f", {s['rays_per_s']:,.0f} rays/s"
    print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(s, f, indent=1)
    return 0


if __name__ == "__main__":
    main()
