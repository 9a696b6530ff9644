"""One pixel's Whitted ray tree (docs/command_line.md §tree) drawn in 3-D with pyvista.

The tree is traced and listed by `gi_oracle.reference.tree` (`pixel_tree`: the contract's JSON form,
nodes depth first; `accumulate`: the post-order sum that equals the rendered pixel); this module
only draws it. `tree_blocks` turns a tree into a pyvista MultiBlock (the scene, the rays as lines
with cell data, the hit points, the lights) and `plot_tree` draws it: rays coloured by kind,
blocked shadow rays dashed red up to their blocker, hit points sized by contribution, labels and a
legend. A cone tree (`reference.cone_tree`, `tree --sampler cone`) is drawn the same way, each
cone's axis as its ray, with its cross-sections where it starts and ends and four of its edges.
"""

import numpy as np

from gi_oracle.reference.cone_tree import pixel_cone_tree
from gi_oracle.reference.tree import accumulate, check_pixel, pixel_tree, trace_pixel

__all__ = ["accumulate", "check_pixel", "pixel_tree", "pixel_cone_tree", "trace_pixel", "tree_blocks",
           "plot_tree", "render_png", "show", "cone_outlines"]

KINDS = ("primary", "reflected", "transmitted", "shadow")
BLOCKED = "blocked shadow"
COLOURS = {
    "primary": "#f5a623",  # orange
    "reflected": "#1e90ff",  # blue
    "transmitted": "#b84dff",  # violet
    "shadow": "#2fbf4f",  # green: the light is seen
    BLOCKED: "#e02020",  # red, dashed: the shadow ray meets a surface first
    "light": "#ffd400",
}
MISS_LENGTH = 0.35  # rays that hit nothing are drawn this fraction of the scene's diagonal long


# -- pyvista --------------------------------------------------------------------------------------

def scene_diagonal(loaded):
    pts = [np.asarray(p.vertices) for p in loaded.polygons]
    pts += [np.stack([c - r, c + r]) for c, r, _ in loaded.spheres]
    pts = np.concatenate(pts) if pts else np.zeros((1, 3))
    return float(np.linalg.norm(pts.max(0) - pts.min(0))) or 1.0


def _luminance(rgb):
    return float(np.dot(np.asarray(rgb, np.float64), [0.2126, 0.7152, 0.0722]))


def ray_segments(loaded, doc):
    """Each node's drawn segment: (node, start, end, end_kind) with end_kind 'hit', 'miss' or 'light'."""
    length = miss_length(loaded, doc)
    out = []
    for n in doc["nodes"]:
        o = np.asarray(n["origin"])
        if n["kind"] == "shadow":
            end = np.asarray(n["hit"]) if n["hit"] is not None else np.asarray(n["target"])
            out.append((n, o, end, "hit" if n["blocked"] else "light"))
        elif n["hit"] is not None:
            out.append((n, o, np.asarray(n["hit"]), "hit"))
        else:
            out.append((n, o, o + length * np.asarray(n["direction"]), "miss"))
    return out


CONE_RING = 32  # segments of a cone's cross-section circle


def cone_outlines(loaded, doc):
    """Line segments (a, b) that draw each cone of a cone tree: its cross-section circles where it
    starts and where it ends (the hit it draws to) and four of its edge lines between them."""
    pairs = []
    for n, start, end, _ in ray_segments(loaded, doc):
        cone = n.get("cone")
        if cone is None:
            continue
        axis = np.asarray(cone["axis"], np.float64)
        a = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(axis, a)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        depth = float(np.dot(end - start, axis))
        r_start, r_end = cone["radius"], cone["radius"] + cone["spread"] * max(depth, 0.0)
        phi = np.linspace(0, 2 * np.pi, CONE_RING + 1)
        ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        for centre, r in ((start, r_start), (start + depth * axis, r_end)):
            if r > 0:
                pts = centre + r * ring
                pairs += list(zip(pts[:-1], pts[1:]))
        for q in range(0, CONE_RING, CONE_RING // 4):
            pairs.append((start + r_start * ring[q], start + depth * axis + r_end * ring[q]))
    return pairs


def _tree_points(doc):
    """Where the tree touches the scene: hit points and shadow-ray blockers."""
    pts = [n["hit"] for n in doc["nodes"] if n["hit"] is not None]
    return np.asarray(pts, np.float64).reshape(-1, 3)


def miss_length(loaded, doc):
    """How long a ray that hits nothing is drawn: about the tree's own size, within limits."""
    diag = scene_diagonal(loaded)
    pts = _tree_points(doc)
    extent = float(np.linalg.norm(pts.max(0) - pts.min(0))) if len(pts) > 1 else MISS_LENGTH * diag
    return float(np.clip(0.6 * extent, 0.05 * diag, MISS_LENGTH * diag))


def glyph_scale(loaded, doc):
    """The radius of a hit glyph that adds the whole pixel: a few percent of the tree's size."""
    return 0.1 * miss_length(loaded, doc)


def scene_mesh(loaded):
    """The scene's polygons and (tessellated) spheres as one PolyData with cell data `material`."""
    import pyvista as pv

    parts = []
    for poly in loaded.polygons:
        v = np.asarray(poly.vertices, np.float64)
        mesh = pv.PolyData(v, np.hstack([[len(v)], np.arange(len(v))]))
        mesh.cell_data["material"] = np.full(1, poly.material, np.int32)
        parts.append(mesh)
    for center, radius, mat in loaded.spheres:
        mesh = pv.Sphere(radius=float(radius), center=np.asarray(center, np.float64),
                         theta_resolution=48, phi_resolution=24)
        mesh.cell_data["material"] = np.full(mesh.n_cells, mat, np.int32)
        parts.append(mesh)
    if not parts:
        return pv.PolyData()
    return pv.merge(parts, merge_points=False) if len(parts) > 1 else parts[0]


def tree_blocks(loaded, doc):
    """pyvista MultiBlock: 'scene' (mesh, cell data material), 'rays' (lines, cell data kind,
    level, node, parent, blocked, contribution, contribution_rgb), 'hits' (points, point data
    node, level, local, contribution), 'lights' (points); field data kind_names lists the kinds."""
    import pyvista as pv

    segments = ray_segments(loaded, doc)
    points = np.array([p for _, a, b, _ in segments for p in (a, b)], np.float64).reshape(-1, 3)
    lines = np.hstack([[2, 2 * s, 2 * s + 1] for s in range(len(segments))]).astype(np.int64)
    rays = pv.PolyData(points, lines=lines)
    node = lambda key, f: np.asarray([f(n[key]) for n, *_ in segments])
    rays.cell_data["kind"] = np.asarray([KINDS.index(n["kind"]) for n, *_ in segments], np.int32)
    rays.cell_data["level"] = node("level", int).astype(np.int32)
    rays.cell_data["node"] = node("id", int).astype(np.int32)
    rays.cell_data["parent"] = np.asarray([-1 if n["parent"] is None else n["parent"] for n, *_ in segments], np.int32)
    rays.cell_data["blocked"] = np.asarray([bool(n["blocked"]) for n, *_ in segments], np.uint8)
    rgb = np.asarray([n["pixel_contribution"] if n["kind"] == "shadow" else n["contribution"]
                      for n, *_ in segments], np.float64).reshape(-1, 3)
    rays.cell_data["contribution_rgb"] = rgb
    rays.cell_data["contribution"] = rgb @ np.array([0.2126, 0.7152, 0.0722])
    rays.field_data["kind_names"] = np.array(KINDS)

    hit_nodes = [n for n in doc["nodes"] if n["kind"] != "shadow" and n["hit"] is not None]
    hits = pv.PolyData(np.asarray([n["hit"] for n in hit_nodes], np.float64).reshape(-1, 3))
    if hit_nodes:
        hits.point_data["node"] = np.asarray([n["id"] for n in hit_nodes], np.int32)
        hits.point_data["level"] = np.asarray([n["level"] for n in hit_nodes], np.int32)
        hits.point_data["local"] = np.asarray([n["local"] for n in hit_nodes], np.float64)
        hits.point_data["contribution"] = np.asarray([n["contribution"] for n in hit_nodes], np.float64)

    lights = pv.PolyData(np.asarray(loaded.scene.lights.position[: int(loaded.scene.lights.count)],
                                    np.float64).reshape(-1, 3))
    blocks = pv.MultiBlock()
    blocks["scene"] = scene_mesh(loaded)
    blocks["rays"] = rays
    outlines = cone_outlines(loaded, doc)
    if outlines:
        blocks["cones"] = _lines(outlines)
    blocks["hits"] = hits
    blocks["lights"] = lights
    return blocks


def _dashes(a, b, n_dashes=12):
    """The segment a→b cut into n_dashes dashes (VTK has no line stipple in modern OpenGL)."""
    s = np.linspace(0.0, 1.0, 2 * n_dashes + 1)
    pts = a + s[:, None] * (b - a)
    return [(pts[2 * k], pts[2 * k + 1]) for k in range(n_dashes)]


def _lines(pairs):
    import pyvista as pv

    pts = np.asarray([p for pair in pairs for p in pair], np.float64).reshape(-1, 3)
    lines = np.hstack([[2, 2 * s, 2 * s + 1] for s in range(len(pairs))]).astype(np.int64)
    return pv.PolyData(pts, lines=lines)


def _display_colours(loaded):
    m = loaded.scene.materials
    colour = np.asarray(m.kd, np.float64) + np.asarray(m.kr, np.float64) * 0.6 + np.asarray(m.kt) * 0.5
    glow = np.asarray(m.emission, np.float64)
    colour = np.where(glow.max(1, keepdims=True) > 0, glow / glow.max(1, keepdims=True).clip(1e-12), colour)
    return np.clip(colour, 0.15, 1.0)


def plot_tree(loaded, doc, plotter, labels=True):
    """Draw the scene and the tree into a pyvista Plotter."""
    colours = _display_colours(loaded)
    scene = scene_mesh(loaded)
    if scene.n_cells:
        rgb = (colours[scene.cell_data["material"]] * 255).astype(np.uint8)
        scene.cell_data["rgb"] = rgb
        plotter.add_mesh(scene, scalars="rgb", rgb=True, opacity=0.3, show_edges=False,
                         smooth_shading=True)

    by_style = {}
    for n, a, b, _ in ray_segments(loaded, doc):
        style = BLOCKED if n["kind"] == "shadow" and n["blocked"] else n["kind"]
        if style == BLOCKED:
            by_style.setdefault(style, []).extend(_dashes(a, b))
        else:
            by_style.setdefault(style, []).append((a, b))
    widths = {"primary": 5, "reflected": 4, "transmitted": 4, "shadow": 2, BLOCKED: 3}
    for style in ("primary", "reflected", "transmitted", "shadow", BLOCKED):
        if style in by_style:
            plotter.add_mesh(_lines(by_style[style]), color=COLOURS[style], line_width=widths[style])
    outlines = cone_outlines(loaded, doc)
    if outlines:  # a cone tree: each cone's cross-sections and edges, thin, in white
        plotter.add_mesh(_lines(outlines), color="white", line_width=1, opacity=0.7)

    import pyvista as pv

    hit_nodes = [n for n in doc["nodes"] if n["kind"] != "shadow" and n["hit"] is not None]
    size = glyph_scale(loaded, doc)
    pixel = max(_luminance(doc["value"]), 1e-12)
    for n in hit_nodes:
        # glyph area ∝ the share of the pixel this node adds; its colour is the node's local colour
        share = min(max(_luminance(n["contribution"]), 0.0) / pixel, 1.0)
        local = np.asarray(n["local"], np.float64)
        shade = np.clip(local / local.max(), 0, 1) if local.max() > 0 else np.full(3, 0.2)
        plotter.add_mesh(pv.Sphere(radius=size * (0.3 + 0.7 * np.sqrt(share)), center=n["hit"]),
                         color=tuple(shade))
    if labels:
        # every ray's end: node id, kind and level (P1, R2, T3 ...), what it adds to the pixel
        ends = [(n, b) for n, _, b, _ in ray_segments(loaded, doc) if n["kind"] != "shadow"]
        text = [f"{n['id']} {n['kind'][0].upper()}{n['level']}: {_luminance(n['contribution']):.3g}"
                for n, _ in ends]
        plotter.add_point_labels(np.asarray([b for _, b in ends]), text, font_size=12,
                                 text_color="white", shape_color="#202020", shape_opacity=0.55,
                                 always_visible=True, show_points=False)
    blockers = [n["hit"] for n in doc["nodes"] if n["kind"] == "shadow" and n["hit"] is not None]
    for b in blockers:
        plotter.add_mesh(pv.Sphere(radius=0.25 * size, center=b), color=COLOURS[BLOCKED])
    n_lights = int(loaded.scene.lights.count)
    for p in np.asarray(loaded.scene.lights.position[:n_lights], np.float64):
        # a star, so that a light is not taken for a hit point
        r = 0.6 * size
        rays = [(p - r * a, p + r * a) for a in np.vstack([np.eye(3), np.array([[1, 1, 1], [1, -1, 1],
                                                                                  [-1, 1, 1], [1, 1, -1]]) / 3 ** 0.5])]
        plotter.add_mesh(_lines(rays), color=COLOURS["light"], line_width=3)
        plotter.add_mesh(pv.Sphere(radius=0.15 * size, center=p), color=COLOURS["light"])
    plotter.add_mesh(pv.Sphere(radius=0.2 * size, center=doc["nodes"][0]["origin"]), color="white")

    legend = [[style, COLOURS[style]] for style in ("primary", "reflected", "transmitted", "shadow")]
    legend += [["blocked shadow (dashed)", COLOURS[BLOCKED]], ["hit (area: share of the pixel)", "#dddddd"],
               ["point light", COLOURS["light"]], ["camera", "white"]]
    plotter.add_legend(legend, bcolor=(0.08, 0.08, 0.08), border=True, size=(0.26, 0.26),
                       loc="upper right", face="rectangle")
    plotter.add_text("labels: node  kind·level: luminance added to the pixel", position="lower_left",
                     font_size=9, color="#cccccc")
    v = doc["value"]
    plotter.add_text(f"{loaded.name}  pixel ({doc['pixel'][0]}, {doc['pixel'][1]})  "
                     f"value ({v[0]:.4g}, {v[1]:.4g}, {v[2]:.4g})  "
                     f"{sum(n['kind'] != 'shadow' for n in doc['nodes'])} "
                     f"{'cones' if doc.get('sampler') == 'cone' else 'rays'}, "
                     f"{sum(n['kind'] == 'shadow' for n in doc['nodes'])} shadow rays",
                     position="upper_left", font_size=10, color="white")
    _frame(loaded, doc, plotter)


def _frame(loaded, doc, plotter):
    """Look at the tree from beside the scene's camera (so the primary ray shows its length),
    close enough that the tree, not the whole scene, fills the view."""
    eye = np.asarray(loaded.scene.camera.position, np.float64)
    pts = _tree_points(doc)
    if len(pts) == 0:  # the primary ray missed: show it
        pts = np.asarray([b for _, _, b, _ in ray_segments(loaded, doc)], np.float64)
    lo, hi = pts.min(0), pts.max(0)
    centre = 0.5 * (lo + hi)
    plotter.camera.focal_point = centre
    plotter.camera.position = eye
    plotter.camera.up = np.asarray(loaded.scene.camera.up, np.float64)
    plotter.camera.Azimuth(38)
    plotter.camera.Elevation(22)
    plotter.camera.OrthogonalizeViewUp()
    # the tree's hits plus a margin of scene around them; long rays may leave the view
    margin = max(0.25 * float(np.linalg.norm(hi - lo)), 0.04 * scene_diagonal(loaded))
    plotter.reset_camera(bounds=np.ravel(np.column_stack([lo - margin, hi + margin])))


def render_png(loaded, doc, path, window_size=(1280, 960)):
    """Draw the tree off screen and save it as a PNG."""
    import os
    import sys

    if sys.platform == "linux" and not os.environ.get("DISPLAY"):
        # headless: VTK's EGL window needs no X server (without this VTK tries X first and warns)
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    plotter = pv.Plotter(off_screen=True, window_size=window_size)
    try:
        plotter.set_background("#3a3f47", top="#15181c")
        plot_tree(loaded, doc, plotter)
        plotter.screenshot(str(path))
    finally:
        plotter.close()


def show(loaded, doc):
    import pyvista as pv

    plotter = pv.Plotter(window_size=(1280, 960))
    plotter.set_background("#3a3f47", top="#15181c")
    plot_tree(loaded, doc, plotter)
    plotter.show()
