"""Radiosity throughput: time to compute form factors and to solve, against the number of patches.

    python -m gi_oracle.benchmarks.radiosity_bench [--scene cornell_box] [--patches 100 300 1000 3000 10000]
        [--solvers jacobi gauss-seidel progressive] [--matrix-free] [--shots 200] [--json R.json]

For each target count N the scene is meshed at patch size √(total area / N); the table gives the
patches P, the pairs whose form factor is not 0, the shadow rays cast, the seconds for the
form-factor matrix (unoccluded contour integrals and visibility, JIT compilation included: a new
P is a new shape) and, for each solver, the seconds of a second, compiled solve with its
iterations and residual; "peak MB" is the process's peak resident memory so far.

Above radiosity.MATRIX_MAX_PATCHES patches (or with --matrix-free) there is no matrix: for
`progressive` the row gives the seconds of the rest of the system (exposed shares, point lights)
and then `--shots` shots of progressive refinement without the matrix (compilation included), with
the unshot fraction left as the residual; for `jacobi` and `gauss-seidel` the two-level solve
(radiosity.two_level, what solve_scene runs there): the links from every patch to the clusters
with a form factor above 0 ("pairs"), their shadow rays, the seconds of the system and the links,
then of the clusters' solve and the gather. A script, not a test: nothing here asserts a time.
"""

import argparse
import json
import math
import platform
import sys
import time

DEFAULT_PATCHES = (100, 300, 1000, 3000, 10000)
SOLVERS = ("jacobi", "gauss-seidel", "progressive")


def _peak_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def bench(scene="cornell_box", patches=DEFAULT_PATCHES, solvers=SOLVERS, progress=True, out=sys.stdout,
          matrix_free=False, shots=200):
    import jax
    import numpy as np

    from gi_oracle.reference import radiosity as R
    from gi_oracle.reference.meshing import mesh_scene, polygon_normal_area
    from gi_oracle.scenes import load_scene

    loaded = load_scene(scene)
    area = sum(float(polygon_normal_area(p.vertices)[1]) for p in loaded.polygons)
    area += sum(4 * math.pi * r * r for _, r, _ in loaded.spheres)
    rows = []
    header = f"{'target':>7} {'P':>6} {'pairs':>10} {'rays':>10} {'form factors s':>15}" + "".join(
        f" {s + ' s':>16} {'iter':>7} {'residual':>9}" for s in solvers) + f" {'peak MB':>8}"
    print(f"radiosity benchmark: {loaded.name}, {jax.devices()[0].platform}, "
          f"{platform.processor() or platform.machine()}", file=out)
    print(header, file=out)
    for n in patches:
        mesh = mesh_scene(loaded, math.sqrt(area / n))
        if matrix_free or mesh.num_patches > R.MATRIX_MAX_PATCHES:
            rows.append(_bench_matrix_free(R, loaded, mesh, n, shots, progress, out, solvers))
            continue
        t0 = time.perf_counter()
        system = R.build_system(loaded, mesh, progress=progress)
        t_ff = time.perf_counter() - t0
        row = {"target": n, "patches": mesh.num_patches, "pairs": int(np.count_nonzero(system.form_factors)),
               "rays": system.shadow_rays, "form_factors_s": t_ff, "solvers": {}}
        for solver in solvers:
            args = (system.form_factors, system.reflectance, system.emission, system.area, solver)
            jax.block_until_ready(R.solve(*args).radiosity)  # compile
            t0 = time.perf_counter()
            result = R.solve(*args)
            jax.block_until_ready(result.radiosity)
            row["solvers"][solver] = {"seconds": time.perf_counter() - t0, "iterations": int(result.iterations),
                                      "residual": float(result.residual)}
        rows.append(row)
        line = f"{n:>7} {row['patches']:>6} {row['pairs']:>10} {row['rays']:>10} {t_ff:>15.2f}" + "".join(
            f" {row['solvers'][s]['seconds']:>16.3f} {row['solvers'][s]['iterations']:>7} "
            f"{row['solvers'][s]['residual']:>9.1e}" for s in solvers) + f" {_peak_mb():>8.0f}"
        row["peak_mb"] = _peak_mb()
        print(line, file=out, flush=True)
    return {"scene": loaded.name, "device": str(jax.devices()[0]), "rows": rows}


def _bench_matrix_free(R, loaded, mesh, n, shots, progress, out, solvers=("progressive",)):
    import jax

    from gi_oracle.reference.radiosity import two_level

    t0 = time.perf_counter()
    system = R.build_system(loaded, mesh, progress=progress, matrix=False)
    t_sys = time.perf_counter() - t0
    row = {"target": n, "patches": mesh.num_patches, "matrix": False, "system_s": t_sys}
    for solver in solvers:
        if solver == "progressive":
            t0 = time.perf_counter()
            result = R.shoot_without_matrix(system, loaded.scene, max_shots=shots)
            jax.block_until_ready(result.radiosity)
            t_shots = time.perf_counter() - t0
            row.update(shots=int(result.iterations), shots_s=t_shots, unshot_fraction=float(result.residual),
                       peak_mb=_peak_mb())
            print(f"{n:>7} {mesh.num_patches:>6} {'no matrix':>10} {'':>10} {t_sys:>15.2f}  progressive without the "
                  f"matrix: {row['shots']} shots in {t_shots:.2f} s ({t_shots / max(row['shots'], 1):.3f} s/shot), "
                  f"unshot {row['unshot_fraction']:.2e}, peak {row['peak_mb']:.0f} MB", file=out, flush=True)
            continue
        t0 = time.perf_counter()
        groups = two_level.clusters(mesh, two_level.cluster_factor(mesh.num_patches))
        result = two_level.solve_two_level(system, loaded.scene, solver, groups=groups, progress=progress)
        t_all = time.perf_counter() - t0
        row.setdefault("two_level", {})[solver] = {
            "factor": groups.factor, "clusters": groups.num_patches, "links": result.links,
            "rays": result.shadow_rays, "links_s": result.seconds_links, "seconds": t_all,
            "iterations": result.iterations, "residual": result.residual, "peak_mb": _peak_mb()}
        r = row["two_level"][solver]
        print(f"{n:>7} {mesh.num_patches:>6} {r['links']:>10} {r['rays']:>10} {t_sys + r['links_s']:>15.2f}  two-level "
              f"({solver} on {r['clusters']} clusters of {groups.factor}×{groups.factor}): links {r['links_s']:.2f} s, "
              f"solve and gather {t_all - r['links_s']:.2f} s, {r['iterations']} sweeps, residual {r['residual']:.1e}, "
              f"peak {r['peak_mb']:.0f} MB", file=out, flush=True)
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m gi_oracle.benchmarks.radiosity_bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default="cornell_box", help="scene file or bundled scene (default cornell_box)")
    parser.add_argument("--patches", type=int, nargs="+", default=list(DEFAULT_PATCHES),
                        help="target patch counts (default 100 300 1000 3000 10000)")
    parser.add_argument("--solvers", nargs="+", choices=SOLVERS, default=list(SOLVERS))
    parser.add_argument("--matrix-free", action="store_true",
                        help="progressive refinement without the matrix at every size (default: above "
                             "radiosity.MATRIX_MAX_PATCHES patches)")
    parser.add_argument("--shots", type=int, default=200, help="shots of the matrix-free solve (default 200)")
    parser.add_argument("--json", default=None, help="also write the figures as JSON")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--processes", type=int, nargs="+", default=None, metavar="N",
                        help="instead: `gi-oracle radiosity SCENE --patch-size S` as N local processes of one "
                             "jax.distributed run, time and efficiency for each N (benchmarks.scaling), e.g. 1 2 4")
    parser.add_argument("--patch-size", type=float, default=None, help="with --processes: the patch size")
    args = parser.parse_args(argv)
    if args.processes:
        return _scaling(args)
    if any(n < 1 for n in args.patches):
        parser.error("patch counts must be positive")
    if args.shots < 1:
        parser.error("--shots must be positive")
    report = bench(args.scene, args.patches, args.solvers, progress=not args.no_progress,
                   matrix_free=args.matrix_free, shots=args.shots)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


def _scaling(args):
    """`--processes`: strong scaling of one radiosity solution over local processes (benchmarks.scaling)."""
    import os

    from .scaling import scaling

    if any(n < 1 for n in args.processes):
        raise SystemExit("--processes: counts must be positive")
    size = [] if args.patch_size is None else ["--patch-size", str(args.patch_size)]

    def command(i, folder):
        return ["radiosity", args.scene, *size, "--solver", args.solvers[0], "--no-progress"]

    print(f"radiosity {args.scene} {' '.join(size)} {args.solvers[0]} over local processes, one device each "
          f"({len(os.sched_getaffinity(0))} cores, load {os.getloadavg()[0]:.2f})")
    report = scaling(command, args.processes)
    report.update(scene=args.scene, patch_size=args.patch_size, solver=args.solvers[0])
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
