"""gi-oracle render SCENE -o OUT.{exr,png,pfm,ppm} [--method M] [--spp N] [--seed S] [--width W --height H]"""


from . import distributed
from .errors import UsageError, output_path

METHODS = ("whitted", "distribution", "path", "radiosity")
FORMATS = (".exr", ".png", ".pfm", ".ppm", ".hdr")


def add_arguments(p):
    p.add_argument("scene", help="a scene file, or the name of a bundled scene (gi-oracle scenes)")
    p.add_argument("-o", "--output", required=True, help="image to write: .exr (linear float32), .png/.ppm (sRGB), .pfm")
    p.add_argument("--method", choices=METHODS, default="whitted", help="rendering method (default: whitted)")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel (Monte Carlo methods)")
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed gives the same image")
    p.add_argument("--width", type=int, default=None, help="override the camera's width")
    p.add_argument("--height", type=int, default=None, help="override the camera's height")
    p.add_argument("--sampler", choices=("grid", "jitter", "adaptive"), default=None,
                   help="pixel sampler for distribution/path (default: jitter)")
    p.add_argument("--precision", choices=("float32", "float64"), default="float32")
    p.add_argument("--patch-size", type=float, default=None, help="radiosity: largest patch edge (scene units)")
    p.add_argument("--solver", choices=("jacobi", "gauss-seidel", "progressive"), default=None,
                   help="radiosity: linear solver")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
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

    loaded = load_scene(args.scene, width=args.width, height=args.height)
    if args.method == "whitted":
        finite_max_depth(loaded, "whitted")
    options = {}
    if args.method == "radiosity":
        if args.patch_size is not None:
            options["patch_size"] = args.patch_size
        if args.solver is not None:
            options["solver"] = args.solver
    result = render(loaded, args.method, spp=args.spp, seed=args.seed, precision=args.precision,
                    sampler=args.sampler, progress=not args.no_progress, **options)
    if not distributed.writes():  # another process of a distributed run: process 0 writes
        return 0
    metadata = {"spp": result.spp, "method": args.method, "seed": args.seed} if out.suffix.lower() == ".exr" else None
    write_image(out, result.rgb, variance=result.variance, metadata=metadata)
    h, w, _ = result.rgb.shape
    print(f"wrote {out} ({w}×{h}, {args.method}, {result.spp} spp)")
    return 0
