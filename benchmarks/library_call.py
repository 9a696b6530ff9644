"""The oracle as a renderer author calls it: a plain Python process (no pinning, no flags) that
calls `gi_oracle.runtime.configure()` (the README's one call), imports
`gi_oracle.reference.intersection` and calls `closest_hit` / `occluded` once per set of rays,
beside Embree on one thread, on the same rays.

    python -m gi_oracle.benchmarks.library_call [--meshes 200000] [--rays 65536] [--repeat 3]
                                                [--kinds primary,diffuse,shadow] [--jax-first] [--devices N]
                                                [--without-runtime] [--inside-jit]
                                                [--json R.json]

Scenes: the Cornell box and, for each of --meshes, a torus of about that many triangles standing
in the Cornell room (floor, ceiling, back wall, light). Each figure is the best of --repeat calls
after a first one (which compiles: reported apart), by wall time (the process's CPU time beside
it), the oracle's and Embree's calls interleaved; agreement is the fraction of rays whose hit (t
within 1e-4 relative, or both missing; shadow rays: the same verdict) is Embree's. `--jax-first`
imports JAX and runs a computation before the oracle is imported, as a user's script may: then
XLA's flags can no longer be set, and the header's configuration line says so. `--without-runtime`
leaves that call out: reference.intersection's closest_hit / occluded, the traversal jitted on one
device. `--inside-jit` also times the calls traced inside the user's own program,
`jax.jit(lambda o, d: closest_hit(scene, o, d))` (the scene closed over, as a user writes it),
interleaved with the plain calls: its column and its ratio to the plain call. The machine's load
average is printed with the figures: compare the ratios of one run on a quiet machine.
"""

import argparse
import json
import os
import sys
import time

import numpy as np


def torus(n_triangles, major=1.0, minor=0.35):
    """A closed torus of about n_triangles triangles (vertices (V, 3), faces (F, 3), CCW outward)."""
    n_v = max(3, int(np.sqrt(n_triangles / 2 / (major / minor))))
    n_u = max(3, int(n_triangles / 2 / n_v))
    u = 2 * np.pi * np.arange(n_u) / n_u
    v = 2 * np.pi * np.arange(n_v) / n_v
    uu, vv = np.meshgrid(u, v, indexing="ij")
    ring = major + minor * np.cos(vv)
    points = np.stack([ring * np.cos(uu), minor * np.sin(vv), ring * np.sin(uu)], -1).reshape(-1, 3)
    a, b = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
    p, q = a * n_v + b, ((a + 1) % n_u) * n_v + b
    r, s = a * n_v + (b + 1) % n_v, ((a + 1) % n_u) * n_v + (b + 1) % n_v
    faces = np.concatenate([np.stack([p, r, q], -1).reshape(-1, 3), np.stack([q, r, s], -1).reshape(-1, 3)])
    return points, faces


def _once(call):
    """(answer, wall seconds, CPU seconds) of one call."""
    c0, t0 = time.process_time(), time.perf_counter()
    answer = call()
    return answer, time.perf_counter() - t0, time.process_time() - c0


def _call(closest_hit, occluded, scene, any_hit, o, d, t_max, wrap=None):
    """A call of the oracle on these rays, as (distances, hit flags) like Embree's; `wrap` (jax.jit):
    inside the user's own program, the scene closed over and the rays its arguments."""
    if any_hit:
        def shadow(o, d, t_max):
            return occluded(scene, o, d, t_max)

        run = wrap(shadow) if wrap else shadow

        def call():
            b = np.asarray(run(o, d, t_max))
            return np.where(b, 0.0, np.inf), np.where(b, 0, -1)
        return call

    def nearest(o, d):
        return closest_hit(scene, o, d).t

    run = wrap(nearest) if wrap else nearest

    def call():
        t = np.asarray(run(o, d), np.float64)
        return np.where(np.isfinite(t), t, np.inf), np.where(np.isfinite(t), 0, -1)
    return call


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m gi_oracle.benchmarks.library_call",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", default="200000", help="triangle counts of tori in the room, comma-separated")
    parser.add_argument("--rays", type=int, default=65536)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--kinds", default="primary,diffuse,shadow")
    parser.add_argument("--no-box", action="store_true", help="meshes only")
    parser.add_argument("--jax-first", action="store_true", help="JAX imported and started before the oracle")
    parser.add_argument("--devices", type=int, default=None,
                        help="XLA host devices, set in XLA_FLAGS before JAX starts, as a user may (default: the oracle's)")
    parser.add_argument("--without-runtime", action="store_true",
                        help="reference.intersection's functions alone (jitted, one device), not gi_oracle.runtime.rays'")
    parser.add_argument("--inside-jit", action="store_true",
                        help="also time the calls inside the user's own jax.jit, beside the plain ones")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.devices:  # the user's own flag, which the oracle keeps
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={args.devices}"
    if args.jax_first:
        import jax.numpy as jnp

        float(jnp.ones(2).sum())  # the backend starts here, with JAX's defaults
    from gi_oracle import runtime

    if not args.without_runtime:
        runtime.configure()  # the one call the README asks of a user (a no-op once JAX has started)
    import jax
    import jax.numpy as jnp

    from gi_oracle.reference.intersection import closest_hit, occluded

    from . import engines as E
    from . import rays as R
    from .throughput import mesh_in_room

    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores; "
          f"wall seconds, best of {args.repeat} calls after the first, interleaved with Embree (1 thread)")
    print(runtime.describe())
    scenes = [] if args.no_box else [("cornell_box", None)]
    scenes += [(f"torus_{n}", n) for n in (int(s) for s in args.meshes.split(",") if s)]
    embree = E.Embree()
    results = []
    jit_head = f"{'in-jit s':>10}{'×embree':>9}{'×plain':>8}{'agree %':>9}{'first s':>9}" if args.inside_jit else ""
    print(f"{'scene':<14}{'triangles':>10} {'kind':<8}{'oracle s':>10}{'cpu s':>8}{'embree s':>10}{'×embree':>9}"
          f"{'agree %':>9}{'first s':>9}{jit_head}")
    for name, n in scenes:
        if n is None:
            from gi_oracle.scenes import load_scene

            loaded = load_scene("cornell_box")
        else:
            loaded = mesh_in_room(*torus(n), name)
        for kind in args.kinds.split(","):
            rays = R.make_rays(loaded, kind, args.rays, 0, name)
            embree.prepare(rays)
            o, d = rays.origins.astype(np.float32), rays.directions.astype(np.float32)
            t_max = rays.t_max.astype(np.float32)
            scene = loaded.scene
            oracle = _call(closest_hit, occluded, scene, rays.any_hit, o, d, t_max)
            # the user's own program: the scene closed over, the rays its arguments
            in_jit = _call(closest_hit, occluded, scene, rays.any_hit, o, d, t_max, jax.jit) if args.inside_jit else None
            answer, first, _ = _once(oracle)  # compiles
            answer_jit, first_jit, _ = _once(in_jit) if in_jit else (None, None, None)
            ref, _, _ = _once(lambda: embree.run(rays))
            best_e, best_o, cpu_o, best_j = np.inf, np.inf, np.inf, np.inf
            for _ in range(args.repeat):  # interleaved: a burst of load falls on all
                _, b_o, c_o = _once(oracle)
                if b_o < best_o:
                    best_o, cpu_o = b_o, c_o
                if in_jit:
                    best_j = min(best_j, _once(in_jit)[1])
                best_e = min(best_e, _once(lambda: embree.run(rays))[1])
            ref = (ref[0], np.where(np.isfinite(ref[0]), 0, -1))  # compare distances: numbering differs
            agree = float(R.agreement(rays, ref, answer).mean())
            row = {"scene": name, "triangles": len(rays.triangles), "kind": kind, "oracle_s": best_o,
                   "oracle_cpu_s": cpu_o, "embree_s": best_e, "vs_embree": best_e / best_o, "agreement": agree,
                   "first_s": first}
            jit_cols = ""
            if in_jit:
                row.update(in_jit_s=best_j, in_jit_vs_embree=best_e / best_j, in_jit_vs_plain=best_o / best_j,
                           in_jit_agreement=float(R.agreement(rays, ref, answer_jit).mean()), in_jit_first_s=first_jit)
                jit_cols = (f"{best_j:>10.4f}{row['in_jit_vs_embree']:>9.3f}{row['in_jit_vs_plain']:>8.3f}"
                            f"{100 * row['in_jit_agreement']:>9.2f}{first_jit:>9.1f}")
            results.append(row)
            print(f"{name:<14}{row['triangles']:>10} {kind:<8}{best_o:>10.4f}{cpu_o:>8.3f}{best_e:>10.4f}"
                  f"{row['vs_embree']:>9.3f}{100 * agree:>9.2f}{first:>9.1f}{jit_cols}", flush=True)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} after the run")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"configuration": runtime.describe(), "load_average": os.getloadavg(), "results": results}, f,
                      indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
