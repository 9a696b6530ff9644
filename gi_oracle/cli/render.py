"""gi-oracle render SCENE -o OUT.{exr,png,pfm,ppm} [--method M] [--spp N] [--seed S] [--width W --height H]

Before any work: the scene file is read only if it is a regular file (a FIFO or /dev/zero is
refused unread) of at most 32 MiB; a scene whose film and counts need more memory than
--memory-budget (default 8 GiB, by `scenes.loader.memory_estimate`) is refused from its counts,
before a mesh is read; a render estimated to take over a minute says so first, with the estimate
(`time_estimate`). An image that came out non-finite (radiance beyond float32) is refused, not
written.
"""

import sys

from gi_oracle import timings
from gi_oracle.methods import METHODS

from . import distributed
from .errors import UsageError, output_path

FORMATS = (".exr", ".png", ".pfm", ".ppm", ".hdr")


def add_arguments(p):
    p.add_argument("scene", help="a scene file, or the name of a bundled scene (gi-oracle scenes)")
    p.add_argument("-o", "--output", required=True, help="image to write: .exr (linear float32), .png/.ppm (sRGB), .pfm")
    p.add_argument("--method", choices=METHODS, default="whitted", help="rendering method (default: whitted)")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel (Monte Carlo methods)")
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed gives the same image")
    p.add_argument("--width", type=int, default=None, help="override the camera's width")
    p.add_argument("--height", type=int, default=None, help="override the camera's height")
    p.add_argument("--sampler", choices=("grid", "jitter", "adaptive", "cone"), default=None,
                   help="pixel sampler for distribution/path (default: jitter); with --method whitted: "
                        "grid, k×k rays per pixel (--spp k²), or cone, Amanatides' cones, one per pixel")
    p.add_argument("--precision", choices=("float32", "float64"), default="float32")
    p.add_argument("--patch-size", type=float, default=None, help="radiosity: largest patch edge (scene units)")
    p.add_argument("--solver", choices=("jacobi", "gauss-seidel", "progressive"), default=None,
                   help="radiosity: linear solver")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--memory-budget", type=float, default=None, metavar="GIB",
                   help="refuse a scene whose render needs more memory than this (default 8 GiB)")
    distributed.add_arguments(p)


def check_image_size(args):
    """--width and --height: given together, within the bounds the scene schema gives a camera."""
    from gi_oracle.scenes.loader import image_size_bounds

    least, greatest = image_size_bounds()
    for name in ("width", "height"):
        value = getattr(args, name)
        if value is not None and not least <= value <= greatest:
            raise UsageError(f"--{name} must be an integer from {least} to {greatest}, not {value}")
    if (args.width is None) != (args.height is None):
        raise UsageError("give --width and --height together")


def run(args):
    out = output_path(args.output, "-o", FORMATS)
    if args.spp is not None and args.spp < 1:
        raise UsageError(f"--spp must be a positive integer, not {args.spp}")
    if args.seed < 0:
        raise UsageError(f"--seed must be 0 or more, not {args.seed}")
    check_image_size(args)

    from gi_oracle.images import write_image
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene
    from gi_oracle.scenes.loader import finite_max_depth

    timings.mark("modules")
    budget = memory_budget(args.memory_budget)
    loaded = load_scene(args.scene, width=args.width, height=args.height, memory_budget=budget)
    timings.mark("scene")
    if args.method == "whitted":
        finite_max_depth(loaded, "whitted")
    options = {}
    if args.method == "radiosity":
        if args.patch_size is not None:
            options["patch_size"] = args.patch_size
        if args.solver is not None:
            options["solver"] = args.solver
    warn_if_slow(loaded, args.method, args.spp)
    result = render(loaded, args.method, spp=args.spp, seed=args.seed, precision=args.precision,
                    sampler=args.sampler, progress=not args.no_progress, **options)
    timings.mark("render")
    if not distributed.writes():  # another process of a distributed run: process 0 writes
        return 0
    require_finite(result, args.scene)
    metadata = {"spp": result.spp, "method": args.method, "seed": args.seed} if out.suffix.lower() == ".exr" else None
    write_image(out, result.rgb, variance=result.variance, metadata=metadata)
    timings.mark("write")
    h, w, _ = result.rgb.shape
    print(f"wrote {out} ({w}×{h}, {args.method}, {result.spp} spp)")
    return 0


def memory_budget(gib):
    """--memory-budget GIB in bytes (None: the loader's default)."""
    if gib is None:
        return None
    if not gib > 0:
        raise UsageError(f"--memory-budget must be a positive number of GiB, not {gib:g}")
    return int(gib * 2 ** 30)


# CPU seconds per sample of the oracle, programs cached, for the estimate of a render's time (how
# they were found: docs/performance.md §Runtime); what each sphere, point light and BVH level adds
# to a sample, relative to it, is a rough figure (about one triangle test of a tile each).
SECONDS_PER_SAMPLE = {"whitted": 2e-6, "distribution": 1.6e-5, "path": 1.6e-5}
SPHERE_COST, LIGHT_COST, TRIANGLE_LEVEL_COST = 0.01, 0.01, 0.1
SLOW_SECONDS = 60.0


def time_estimate(loaded, method, spp=None) -> float:
    """A rough estimate of a render's seconds on one idle core (a loaded machine takes longer: a
    512² path render at 16 spp, estimated at 67 s, took 665 s with 15 processes on 2 cores):
    samples × seconds per sample × (1 + per-sphere + per-light + per-BVH-level costs), compile
    time excluded. 0 for radiosity, whose cost is its patches' (bounded by its own options)."""
    import math

    from gi_oracle.reference.estimator import DEFAULT_SPP

    if method not in SECONDS_PER_SAMPLE:
        return 0.0

    samples = loaded.width * loaded.height * ((spp or 1) if method == "whitted" else (spp or DEFAULT_SPP))
    triangles = len(loaded.polygons)
    lights = int(loaded.scene.lights.count)
    work = (1 + SPHERE_COST * len(loaded.spheres) + LIGHT_COST * lights
            + TRIANGLE_LEVEL_COST * math.log2(1 + triangles / 256))
    return samples * SECONDS_PER_SAMPLE[method] * work


def warn_if_slow(loaded, method, spp=None, stream=None):
    """Say so before a render estimated to take more than a minute, with the estimate."""
    seconds = time_estimate(loaded, method, spp)
    if seconds > SLOW_SECONDS:
        shown = (f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} minutes" if seconds < 7200
                 else f"{seconds / 3600:.0f} hours")
        print(f"gi-oracle render: warning: this render will take about {shown} ({loaded.width}×{loaded.height} "
              f"pixels, {len(loaded.polygons)} triangles, {len(loaded.spheres)} spheres, "
              f"{int(loaded.scene.lights.count)} point lights, by {method}); Ctrl-C stops it",
              file=stream or sys.stderr, flush=True)
    return seconds


def require_finite(result, scene):
    """UsageError (exit 2) for an image with a NaN or an infinity: the scene's radiance overflowed float32."""
    import numpy as np

    for name, image in (("radiance", result.rgb), ("variance", result.variance)):
        if image is not None and not np.all(np.isfinite(image)):
            bad = int(np.sum(~np.isfinite(image)))
            raise UsageError(f"{scene}: the render's {name} overflowed float32 in {bad} values: the scene's "
                             f"emission or intensities are too large for it (rescale the scene's units)")
