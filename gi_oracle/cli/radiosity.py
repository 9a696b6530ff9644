"""gi-oracle radiosity SCENE [--patch-size S] [--solver jacobi|gauss-seidel|progressive] [-o solution.vtp]
[--view OUT.exr] [--passes-png PREFIX] [--passes-image STRIP.png]

Meshes the scene into patches, computes the form factors, solves B = E + ρ F B and says how it
went (patches, time, iterations, residual). `-o` writes the patch mesh coloured by radiosity for
pyvista / ParaView: cell data 'radiosity' (B, RGB) and 'radiance' (B/π) per patch, point data of
the same names per vertex. `--view` renders the solution from the scene's camera (Gouraud by
default). `--passes-png PREFIX` shows progressive refinement pass by pass, off-screen: PREFIX_00.png
before any shot (the emitters, with the ambient term), then after each pass; pass k ends after
n·(2^k − 1) shots, n the number of emitting patches, so pass 1 is the direct light.
`--passes-image STRIP.png` puts the same pictures side by side in one image, left to right (the
lecture's "slow pictures" of progressive refinement).

Above 20,000 patches (radiosity.MATRIX_MAX_PATCHES) the N² matrix is not built: Jacobi and
Gauss–Seidel solve the two-level system (each patch gathering from clusters of patches,
radiosity/two_level.py), the progressive solver shoots without it (`--max-shots` bounds it), and
the vertices take the average of their patches.
"""

from pathlib import Path

from . import distributed
from .errors import UsageError, output_path
from .render import FORMATS as RENDER_FORMATS

SOLVERS = ("jacobi", "gauss-seidel", "progressive")
IMAGE_FORMATS = RENDER_FORMATS  # a view is written as `render` writes an image
MESH_FORMATS = (".vtp", ".vtk", ".ply", ".stl", ".obj", ".vtu")


def add_arguments(p):
    p.add_argument("scene", help="a scene file, or the name of a bundled scene (gi-oracle scenes)")
    p.add_argument("--patch-size", type=float, default=None,
                   help="largest patch edge in scene units (default: about 2000 patches over the scene)")
    p.add_argument("--solver", choices=SOLVERS, default="gauss-seidel", help="linear solver (default: gauss-seidel)")
    p.add_argument("-o", "--output", default=None, help="write the coloured patch mesh (.vtp for ParaView/pyvista)")
    p.add_argument("--view", default=None, help="render the solution from the scene's camera (.exr, .png, .pfm, .ppm)")
    p.add_argument("--shading", choices=("gouraud", "flat"), default="gouraud", help="how --view shows patches")
    p.add_argument("--width", type=int, default=None, help="override the camera's width (--view, --passes-png)")
    p.add_argument("--height", type=int, default=None, help="override the camera's height")
    p.add_argument("--passes-png", default=None, metavar="PREFIX",
                   help="write progressive-refinement pass images PREFIX_00.png, PREFIX_01.png, ...")
    p.add_argument("--passes-image", default=None, metavar="STRIP.png",
                   help="the pass images side by side in one picture, before any shot on the left")
    p.add_argument("--passes", type=int, default=6,
                   help="number of progressive passes for --passes-png / --passes-image (default 6)")
    p.add_argument("--tol", type=float, default=1e-6, help="convergence tolerance of the solver (default 1e-6)")
    p.add_argument("--max-shots", type=int, default=None,
                   help="progressive: stop after this many shots (default: when the unshot fraction is below --tol)")
    p.add_argument("--seed", type=int, default=0, help="seed of the shadow rays' sample points")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    distributed.add_arguments(p)


def run(args):
    if args.patch_size is not None and not (args.patch_size > 0):
        raise UsageError(f"--patch-size must be a positive length, not {args.patch_size}")
    if not (args.tol > 0):
        raise UsageError(f"--tol must be positive, not {args.tol}")
    if args.passes < 1:
        raise UsageError(f"--passes must be at least 1, not {args.passes}")
    if args.max_shots is not None and args.max_shots < 1:
        raise UsageError(f"--max-shots must be at least 1, not {args.max_shots}")
    if args.seed < 0:
        raise UsageError(f"--seed must be 0 or more, not {args.seed}")
    for name in ("width", "height"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise UsageError(f"--{name} must be a positive integer, not {value}")
    if (args.width is None) != (args.height is None):
        raise UsageError("give --width and --height together")
    out = output_path(args.output, "-o", MESH_FORMATS)
    view = output_path(args.view, "--view", IMAGE_FORMATS)
    passes = output_path(args.passes_png, "--passes-png")
    strip = output_path(args.passes_image, "--passes-image", (".png",))

    from gi_oracle.reference.meshing import mesh_scene
    from gi_oracle.reference.radiosity import MATRIX_MAX_PATCHES, solve_scene
    from gi_oracle.scenes import load_scene

    loaded = load_scene(args.scene, width=args.width, height=args.height)
    if not loaded.polygons and not loaded.spheres:
        raise UsageError(f"{args.scene}: the scene has no surfaces to mesh")
    progress = not args.no_progress
    try:
        mesh = mesh_scene(loaded, args.patch_size)
    except ValueError as e:
        raise UsageError(f"{args.scene}: {e}") from None
    if (passes is not None or strip is not None) and mesh.num_patches > MATRIX_MAX_PATCHES:
        raise UsageError(f"{args.scene}: --passes-png and --passes-image need the form-factor matrix, at most "
                         f"{MATRIX_MAX_PATCHES} "
                         f"patches (this mesh has {mesh.num_patches}); give a larger --patch-size")
    solution = solve_scene(loaded, solver=args.solver, tol=args.tol, seed=args.seed, progress=progress, mesh=mesh,
                           max_shots=args.max_shots)
    if not distributed.writes():  # another process of a distributed run: process 0 writes and reports
        return 0
    print(f"{loaded.name}: {mesh.num_patches} patches (patch size {mesh.patch_size:.4g}), {mesh.num_vertices} vertices; "
          f"form factors {solution.seconds_form_factors:.2f} s, {args.solver} {solution.seconds_solve:.2f} s, "
          f"{solution.iterations} {'shots' if args.solver == 'progressive' else 'sweeps'}, "
          f"residual {solution.residual:.2e}")
    if out is not None:
        from gi_oracle.reference.radiosity_view import solution_polydata

        solution_polydata(solution).save(str(out))
        print(f"wrote {out} (cell and point data 'radiosity', 'radiance')")
    if view is not None:
        from gi_oracle.images import write_image
        from gi_oracle.reference.radiosity_view import view_solution

        img = view_solution(solution, shading=args.shading)
        write_image(view, img)
        print(f"wrote {view} ({img.shape[1]}×{img.shape[0]}, radiosity, {args.shading})")
    if passes is not None:
        files = write_passes(solution, passes, args.passes, progress)
        print(f"wrote {len(files)} progressive-refinement passes {files[0]} … {files[-1]}")
    if strip is not None:
        count = write_passes_strip(solution, strip, args.passes, progress)
        print(f"wrote {strip} ({count} pictures: before any shot, then after each pass)")
    return 0


STRIP_GAP = 4  # white pixels between two pictures of the strip


def write_passes_strip(solution, path, passes, progress=False):
    """The pass images of `write_passes` side by side in one PNG, left to right; returns how many."""
    import tempfile

    import numpy as np
    from PIL import Image

    with tempfile.TemporaryDirectory(prefix="gi-oracle-passes-") as tmp:
        files = write_passes(solution, str(Path(tmp) / "pass"), passes, progress)
        pictures = [np.asarray(Image.open(f).convert("RGB")) for f in files]
    h = max(p.shape[0] for p in pictures)
    gap = np.full((h, STRIP_GAP, 3), 255, np.uint8)
    row = []
    for k, picture in enumerate(pictures):
        padded = np.full((h, picture.shape[1], 3), 255, np.uint8)
        padded[:picture.shape[0]] = picture
        row += [gap, padded] if k else [padded]
    Image.fromarray(np.concatenate(row, axis=1)).save(path)
    return len(pictures)


def pass_shots(num_sources, num_patches, passes):
    """Shots at the end of each pass: n·(2^k − 1), n = max(1, emitting patches)."""
    n = max(1, num_sources)
    return [min(n * (2 ** k - 1), 50 * num_patches) for k in range(1, passes + 1)]


def write_passes(solution, prefix, passes, progress=False):
    """PNG of the displayed progressive solution (B + ρ·ambient) before and after each pass."""
    import numpy as np

    from gi_oracle.reference import radiosity as R

    system = solution.system
    F, rho, E, area = (np.asarray(a) for a in (system.form_factors, system.reflectance, system.emission,
                                               system.mesh.area))
    ends = pass_shots(int(np.count_nonzero(system.sources)), system.mesh.num_patches, passes)
    shown, _ = R.progressive_passes(F, rho, E, area, np.diff([0] + ends).tolist())
    files = []
    for k, B in enumerate(shown):
        path = Path(f"{prefix}_{k:02d}.png")
        _render_pass(solution, B, path)
        files.append(path)
    return files


def _render_pass(solution, B, path):
    """One pass image: the patches flat-coloured by B/π, rendered off-screen by pyvista from the
    scene's camera; where no off-screen OpenGL works, the oracle's own view of the same values."""
    import numpy as np

    from gi_oracle.images import srgb_encode, write_image

    loaded = solution.loaded
    radiance = np.asarray(B, np.float64) / np.pi
    try:
        import pyvista as pv

        from gi_oracle.reference.radiosity_view import solution_polydata

        pv.OFF_SCREEN = True
        poly = solution_polydata(solution)
        poly.cell_data["pass"] = (np.clip(srgb_encode(radiance[:, :3]), 0, 1) * 255).astype(np.uint8)
        cam = loaded.scene.camera
        plotter = pv.Plotter(off_screen=True, window_size=(loaded.width, loaded.height))
        plotter.set_background([float(c) for c in np.clip(srgb_encode(np.asarray(loaded.scene.background)), 0, 1)])
        plotter.add_mesh(poly, scalars="pass", rgb=True, preference="cell", lighting=False, show_edges=False)
        pos = np.asarray(cam.position, np.float64)
        plotter.camera.position = tuple(pos)
        plotter.camera.focal_point = tuple(pos + np.asarray(cam.forward, np.float64))
        plotter.camera.up = tuple(np.asarray(cam.up, np.float64))
        plotter.camera.view_angle = float(np.degrees(2 * np.arctan(np.asarray(cam.tan_half_fov)[1])))
        plotter.screenshot(str(path))
        plotter.close()
        return
    except Exception:  # no off-screen OpenGL on this machine: the oracle renders the same thing
        pass
    import copy

    from gi_oracle.reference.radiosity_view import view_solution

    shown = copy.copy(solution)
    shown.radiosity = np.asarray(B)
    write_image(path, view_solution(shown, shading="flat"))
