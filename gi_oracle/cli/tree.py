"""gi-oracle tree SCENE --pixel I J [-o tree.png | --vtk tree.vtm | --json tree.json | --show]

One pixel's Whitted ray tree (docs/command_line.md §tree), or with --sampler cone its tree of cones: drawn off
screen to a PNG by default, or written as a
VTK MultiBlock ParaView opens, or as JSON in the contract's form, or shown in a window. The
outputs may be combined; with none given, the tree is drawn to tree.png.
"""

import json
import os
import sys

from .errors import UsageError, output_path
from .render import check_image_size


def add_arguments(p):
    p.add_argument("scene", help="a scene file, or the name of a bundled scene (gi-oracle scenes)")
    p.add_argument("--pixel", nargs=2, type=int, metavar=("I", "J"), required=True,
                   help="column I from the left, row J from the top")
    p.add_argument("-o", "--output", default=None, help="PNG of the tree drawn in the scene (default: tree.png)")
    p.add_argument("--vtk", default=None, help="VTK MultiBlock (.vtm): rays, hit points, lights, scene mesh")
    p.add_argument("--json", default=None, help="the tree as JSON: pixel, value, nodes")
    p.add_argument("--show", action="store_true", help="open an interactive pyvista window")
    p.add_argument("--width", type=int, default=None, help="override the camera's width (as for render)")
    p.add_argument("--height", type=int, default=None, help="override the camera's height (as for render)")
    p.add_argument("--precision", choices=("float32", "float64"), default="float32")
    p.add_argument("--sampler", choices=("ray", "cone"), default="ray",
                   help="ray: Whitted's tree of the centre ray (default); cone: the pixel's tree of "
                        "Amanatides' cones (render --sampler cone), drawn with their radii")


def _has_display():
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def run(args):
    check_image_size(args)
    if not (args.output or args.vtk or args.json or args.show):
        args.output = "tree.png"
    png = output_path(args.output, "-o", (".png",))
    vtm = output_path(args.vtk, "--vtk", (".vtm",))
    js = output_path(args.json, "--json", (".json",))
    if args.show and not _has_display():
        raise UsageError("--show needs a display (none found: DISPLAY is not set); write a PNG with -o instead")

    from gi_oracle.cli import tree_view
    from gi_oracle.scenes import load_scene
    from gi_oracle.scenes.loader import finite_max_depth

    loaded = load_scene(args.scene, width=args.width, height=args.height)
    finite_max_depth(loaded, "whitted (the method `tree` draws)")
    i, j = args.pixel
    tree_view.check_pixel(loaded, i, j)
    if args.sampler == "cone":
        doc = tree_view.pixel_cone_tree(loaded, i, j, precision=args.precision)
    else:
        doc = tree_view.pixel_tree(loaded, i, j, precision=args.precision)
    n_rays = sum(n["kind"] != "shadow" for n in doc["nodes"])
    v = doc["value"]
    print(f"pixel ({i}, {j}) of {loaded.name}: value ({v[0]:.6g}, {v[1]:.6g}, {v[2]:.6g}), "
          f"{n_rays} {'cones' if args.sampler == 'cone' else 'rays'}, {len(doc['nodes']) - n_rays} shadow rays")
    if js:
        js.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {js}")
    if vtm:
        tree_view.tree_blocks(loaded, doc).save(str(vtm))
        print(f"wrote {vtm}")
    if png:
        tree_view.render_png(loaded, doc, png)
        print(f"wrote {png}")
    if args.show:
        tree_view.show(loaded, doc)
    return 0
