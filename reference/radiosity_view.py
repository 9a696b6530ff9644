"""Views of a radiosity solution: images for any camera, and the coloured mesh for pyvista.

The solution is view independent; an image is a view of it. Each pixel's primary ray
(docs/conventions.md §Camera, `camera.primary_rays`, through the pixel centre) finds its closest hit on the scene's own
geometry (`intersection.closest_hit`, the same surfaces every other method sees); the hit is
located on its surface's patch grid (reference/meshing.py: inverse bilinear map on a quad,
barycentrics on a triangle, latitude and longitude on a sphere) and shown as radiance L = B/π:
- "gouraud" (default): the vertex radiosities of the hit patch interpolated bilinearly (quads,
  sphere cells) or barycentrically (triangles), Gouraud 1971;
- "flat": the patch's own B/π.
A ray that hits nothing takes the scene's background; one that hits the back of a surface sees
black (patches are one-sided: their back neither emits nor reflects). A pixel is the mean over a
3 × 3 grid of positions inside it, 8 × 8 on silhouettes with contrast (`pixel_grid`; 1 is the
pixel centre).

`render_radiosity` (what `render --method radiosity` calls) solves a scene once per settings and
views it for any camera: the solutions are kept by reference.execution.kept.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import radiosity
from .execution import kept
from .meshing import SPHERE, TRIANGLE, triangle_surfaces

SHADINGS = ("gouraud", "flat")
DEFAULT_PIXEL_GRID = 3  # 3 × 3 positions per pixel ...
REFINE_GRID = 8  # ... and 8 × 8 jittered ones on silhouettes whose luminance varies by more than
REFINE_CONTRAST = 0.25  # this share of the mean of the pixel's 3 × 3 neighbourhood
PIXELS_PER_TILE = 65536


class Locator(NamedTuple):
    """Everything needed to turn a hit into a patch and Gouraud weights (JAX arrays)."""

    tri_surface: jax.Array  # (T,) surface of each scene triangle (−1: none)
    sphere_surface: jax.Array  # (S,)
    kind: jax.Array  # (K,)
    n_u: jax.Array
    n_v: jax.Array
    first: jax.Array
    geometry: jax.Array  # (K, 4, 3)
    grid_ids: jax.Array  # (P, 4)
    patch_surface: jax.Array  # (P,)


def make_locator(loaded, mesh, dtype=jnp.float32) -> Locator:
    """The locator of a mesh's patches on the scene's primitives."""
    tri_surface, sphere_surface = triangle_surfaces(loaded, mesh)
    s = mesh.surfaces
    return Locator(jnp.asarray(tri_surface), jnp.asarray(sphere_surface), jnp.asarray(s.kind),
                   jnp.asarray(s.n_u), jnp.asarray(s.n_v), jnp.asarray(s.first_patch),
                   jnp.asarray(s.geometry, dtype), jnp.asarray(mesh.grid_ids), jnp.asarray(mesh.surface))


def _cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inverse_bilinear(q, p):
    """(u, v) with p = bilinear(q0..q3)(u, v), for points p in the plane of planar quads q (N, 4, 3).

    Quilez's closed form: with e = q1−q0, f = q3−q0, g = q0−q1+q2−q3, h = p−q0 in the quad's plane,
    k2 v² + k1 v + k0 = 0, k2 = g×f, k1 = e×f + h×g, k0 = h×e; u = (h − f v)·(e + g v)/|e + g v|².
    """
    e1 = q[:, 1] - q[:, 0]
    e1 = e1 / jnp.maximum(jnp.linalg.norm(e1, axis=-1, keepdims=True), 1e-30)
    nrm = jnp.cross(q[:, 1] - q[:, 0], q[:, 3] - q[:, 0])
    nrm = nrm / jnp.maximum(jnp.linalg.norm(nrm, axis=-1, keepdims=True), 1e-30)
    e2 = jnp.cross(nrm, e1)

    def flat(v):
        return jnp.stack([jnp.sum(v * e1, -1), jnp.sum(v * e2, -1)], axis=-1)

    e = flat(q[:, 1] - q[:, 0])
    f = flat(q[:, 3] - q[:, 0])
    g = flat(q[:, 0] - q[:, 1] + q[:, 2] - q[:, 3])
    h = flat(p - q[:, 0])
    k2 = _cross2(g, f)
    k1 = _cross2(e, f) + _cross2(h, g)
    k0 = _cross2(h, e)
    linear = jnp.abs(k2) <= 1e-6 * jnp.abs(_cross2(e, f))
    v_lin = -k0 / jnp.where(k1 != 0, k1, 1.0)
    w = jnp.sqrt(jnp.maximum(k1 * k1 - 4.0 * k0 * k2, 0.0))
    k2s = jnp.where(linear, 1.0, k2)
    v_a = (-k1 - w) / (2.0 * k2s)
    v_b = (-k1 + w) / (2.0 * k2s)
    v_q = jnp.where((v_a >= -1e-3) & (v_a <= 1 + 1e-3), v_a, v_b)
    v = jnp.where(linear, v_lin, v_q)
    den = e + g * v[..., None]
    u = jnp.sum((h - f * v[..., None]) * den, -1) / jnp.maximum(jnp.sum(den * den, -1), 1e-30)
    return u, v


def _barycentric(t, p):
    """(b1, b2) of points p in triangles t (N, 3+, 3): p = t0 + b1 (t1−t0) + b2 (t2−t0)."""
    v1 = t[:, 1] - t[:, 0]
    v2 = t[:, 2] - t[:, 0]
    w = p - t[:, 0]
    d11, d12, d22 = jnp.sum(v1 * v1, -1), jnp.sum(v1 * v2, -1), jnp.sum(v2 * v2, -1)
    dw1, dw2 = jnp.sum(w * v1, -1), jnp.sum(w * v2, -1)
    den = d11 * d22 - d12 * d12
    den = jnp.where(den != 0, den, 1.0)
    return (d22 * dw1 - d12 * dw2) / den, (d11 * dw2 - d12 * dw1) / den


def locate(loc: Locator, prim, point, n_triangles):
    """Patch (N,), grid corner slots' weights (N, 4) and validity of hits on the scene's primitives."""
    is_tri = prim < n_triangles
    t_idx = jnp.clip(prim, 0, loc.tri_surface.shape[0] - 1)
    s_idx = jnp.clip(prim - n_triangles, 0, loc.sphere_surface.shape[0] - 1)
    surf = jnp.where(is_tri, loc.tri_surface[t_idx], loc.sphere_surface[s_idx])
    valid = surf >= 0
    surf = jnp.maximum(surf, 0)
    kind = loc.kind[surf]
    n_u = loc.n_u[surf]
    n_v = loc.n_v[surf]
    first = loc.first[surf]
    g = loc.geometry[surf]
    f32 = point.dtype

    # quad: cell (a, b) of an n_u × n_v grid in (u, v)
    uq, vq = _inverse_bilinear(g, point)
    # sphere: u = φ / 2π, v = θ / π
    radial = point - g[:, 0]
    radial = radial / jnp.maximum(jnp.linalg.norm(radial, axis=-1, keepdims=True), 1e-30)
    theta = jnp.arccos(jnp.clip(radial[:, 1], -1.0, 1.0))
    phi = jnp.mod(jnp.arctan2(-radial[:, 2], radial[:, 0]), 2 * jnp.pi)
    us, vs = phi / (2 * jnp.pi), theta / jnp.pi
    u = jnp.where(kind == SPHERE, us, uq) * n_u
    v = jnp.where(kind == SPHERE, vs, vq) * n_v
    a = jnp.clip(jnp.floor(u), 0, n_u - 1)
    b = jnp.clip(jnp.floor(v), 0, n_v - 1)
    fs = jnp.clip(u - a, 0.0, 1.0)
    ft = jnp.clip(v - b, 0.0, 1.0)
    grid_patch = first + (b * n_u + a).astype(jnp.int32)
    grid_w = jnp.stack([(1 - fs) * (1 - ft), fs * (1 - ft), fs * ft, (1 - fs) * ft], axis=-1)

    # triangle: barycentric lattice of n = n_u
    b1, b2 = _barycentric(g, point)
    n = n_u.astype(f32)
    tu, tv = b1 * n, b2 * n
    j = jnp.clip(jnp.floor(tv), 0, n - 1)
    i = jnp.clip(jnp.floor(tu), 0, n - 1 - j)
    fu = jnp.clip(tu - i, 0.0, 1.0)
    fv = jnp.clip(tv - j, 0.0, 1.0)
    down = (fu + fv > 1.0) & (i < n - 1 - j)
    tri_patch = first + (2 * n * j - j * j + 2 * i).astype(jnp.int32) + down.astype(jnp.int32)
    w_up = jnp.stack([1 - fu - fv, fu, fv, jnp.zeros_like(fu)], axis=-1)
    w_down = jnp.stack([1 - fv, fu + fv - 1, 1 - fu, jnp.zeros_like(fu)], axis=-1)
    tri_w = jnp.clip(jnp.where(down[:, None], w_down, w_up), 0.0, 1.0)

    patch = jnp.where(kind == TRIANGLE, tri_patch, grid_patch)
    w = jnp.where((kind == TRIANGLE)[:, None], tri_w, grid_w)
    w = w / jnp.maximum(jnp.sum(w, -1, keepdims=True), 1e-30)
    return patch, w, valid


def _view_tile(scene, loc, patch_radiance, vertex_radiance, camera, pixels, width, height, shading, grid,
               jitter):
    """Mean radiance (N, C) over grid × grid stratified positions in each pixel, and the lowest and
    highest surface seen there (−1: nothing, or a back face); `jitter` (N·grid², 2) moves each
    position within its stratum (None: stratum centres)."""
    from .camera import pixel_coordinates, primary_rays
    from .intersection import closest_hit, surface_at

    i, j = pixel_coordinates(pixels, width)
    k = jnp.arange(grid * grid)
    cell = jnp.stack([k % grid, k // grid], axis=-1).astype(camera.position.dtype)
    cell = jnp.tile(cell, (pixels.shape[0], 1))
    sub = (cell + (0.5 if jitter is None else jitter)) / grid
    i = jnp.repeat(i, grid * grid)
    j = jnp.repeat(j, grid * grid)
    o, d = primary_rays(camera, i, j, width, height, sub)
    hit = closest_hit(scene, o, d)
    sp = surface_at(scene, o, d, hit)
    patch, w, valid = locate(loc, hit.prim, sp.point, scene.tri_v0.shape[0])
    if shading == "flat":
        value = patch_radiance[patch]
    else:
        ids = loc.grid_ids[patch]  # (N, 4)
        value = jnp.sum(vertex_radiance[ids] * w[..., None], axis=1)
    front = jnp.sum(d * sp.normal, axis=-1) < 0
    value = jnp.where((valid & front)[:, None], value, 0.0)
    value = jnp.where(jnp.isfinite(hit.t)[:, None], value, scene.background[None, :])
    value = value.reshape(pixels.shape[0], grid * grid, -1)
    surface = jnp.where(jnp.isfinite(hit.t) & valid & front, loc.patch_surface[patch], -1)
    surface = surface.reshape(pixels.shape[0], grid * grid)
    return jnp.mean(value, axis=1), jnp.min(surface, axis=1), jnp.max(surface, axis=1)


_view_tile_jit = jax.jit(_view_tile, static_argnames=("width", "height", "shading", "grid"))


def camera_for(camera, width, height):
    """The camera with tan(fov_x/2) = (W/H)·tan(fov_y/2) for an image of width × height (docs/conventions.md §Camera)."""
    tan_y = np.asarray(camera.tan_half_fov)[1]
    return camera._replace(tan_half_fov=np.array([width / height * tan_y, tan_y]))


def view_solution(solution, camera=None, width=None, height=None, shading="gouraud", dtype=jnp.float32,
                  progress=False, pixel_grid=DEFAULT_PIXEL_GRID):
    """Image (H, W, 3) float32 of a RadiositySolution seen by `camera` (default: the scene's).

    Each pixel is the mean of the view at pixel_grid × pixel_grid stratified positions inside it
    (a box filter, as a path tracer's pixel integrates its footprint), and on silhouettes (the
    positions, or the pixel's neighbours, see different surfaces) of contrast above REFINE_CONTRAST
    at REFINE_GRID² jittered stratified positions: the
    edges of a bright emitter seen edge-on decide much of an image's mean. pixel_grid = 1 gives the
    pixel centre (docs/conventions.md §Camera) and no refinement.
    """
    pixel_grid = int(pixel_grid)
    if pixel_grid < 1:
        raise ValueError(f"pixel_grid must be at least 1, got {pixel_grid}")
    from .scene import astype

    if shading not in SHADINGS:
        raise ValueError(f"unknown shading {shading!r}; choose one of {', '.join(SHADINGS)}")
    loaded = solution.loaded
    width = int(width or loaded.width)
    height = int(height or loaded.height)
    camera = camera_for(loaded.scene.camera if camera is None else camera, width, height)
    scene = astype(loaded.scene, dtype)
    camera = astype(camera, dtype)
    loc = kept.locator(loaded, solution.mesh, jnp.dtype(dtype).name, lambda: make_locator(loaded, solution.mesh, dtype))
    lp = jnp.asarray(solution.radiance, dtype)
    lv = jnp.asarray(solution.vertex_radiance, dtype)
    args = (scene, loc, lp, lv, camera)
    n = width * height
    mean, lowest, highest = _view_pixels(args, np.arange(n), width, height, shading, pixel_grid, None, progress)
    if pixel_grid > 1:
        # silhouettes with contrast (a bright emitter's above all) get REFINE_GRID² jittered
        # positions: pixels whose positions see different surfaces, or whose 8 neighbours see
        # another surface (an edge may pass between the first positions), where the 3 × 3
        # neighbourhood's luminance varies by more than REFINE_CONTRAST of its mean
        def around(a):
            padded = np.pad(a.reshape(height, width), 1, mode="edge")
            return np.stack([padded[1 + dy:1 + dy + height, 1 + dx:1 + dx + width]
                             for dy in (-1, 0, 1) for dx in (-1, 0, 1)]).reshape(9, -1)

        lum = around(np.mean(mean, axis=1))
        near = around(lowest)
        silhouette = (lowest != highest) | np.any(near != lowest[None], axis=0)
        contrast = lum.max(axis=0) - lum.min(axis=0) > REFINE_CONTRAST * np.maximum(lum.mean(axis=0), 1e-30)
        edge = np.nonzero(silhouette & contrast)[0]
        if len(edge):
            refined, _, _ = _view_pixels(args, edge, width, height, shading, max(REFINE_GRID, pixel_grid),
                                         jax.random.PRNGKey(0), progress)
            mean[edge] = refined
    return mean.reshape(height, width, -1)[..., :3].astype(np.float32)


def _view_pixels(args, pixels, width, height, shading, grid, key, progress):
    """(mean, lowest surface, highest surface) of the given pixels, in tiles of about
    PIXELS_PER_TILE positions."""
    n = len(pixels)
    tile = min(max(1, PIXELS_PER_TILE // (grid * grid)), n)
    means, lows, highs = [], [], []
    starts = range(0, n, tile)
    bar = None
    if progress and len(starts) > 1:
        from gi_oracle.progress import progress as progress_bar

        bar = progress_bar(total=n, desc="radiosity view", unit="px", unit_scale=True)
    dtype = args[0].tri_v0.dtype
    for c, s in enumerate(starts):
        px = pixels[np.minimum(np.arange(s, s + tile), n - 1)]
        jitter = None if key is None else jax.random.uniform(jax.random.fold_in(key, c), (tile * grid * grid, 2), dtype)
        m, lo, hi = _view_tile_jit(*args, jnp.asarray(px, jnp.int32), width, height, shading, grid, jitter)
        means.append(np.asarray(m)[: min(tile, n - s)])
        lows.append(np.asarray(lo)[: min(tile, n - s)])
        highs.append(np.asarray(hi)[: min(tile, n - s)])
        if bar:
            bar.update(min(tile, n - s))
    if bar:
        bar.close()
    return np.concatenate(means).astype(np.float64), np.concatenate(lows), np.concatenate(highs)


# --- what `render --method radiosity` calls -------------------------------------------------------

def solution_for(loaded, patch_size=None, solver="gauss-seidel", dtype=jnp.float32, progress=False, **options):
    """The scene's RadiositySolution, solved once per scene and settings (reference.execution.kept)."""
    return kept.solution(loaded, (patch_size, solver, jnp.dtype(dtype).name, options),
                         lambda: radiosity.solve_scene(loaded, patch_size, solver, dtype=dtype, progress=progress,
                                                       **options))


def render_radiosity(loaded, *, width=None, height=None, patch_size=None, solver="gauss-seidel",
                     dtype=jnp.float32, shading="gouraud", progress=True, pixel_grid=DEFAULT_PIXEL_GRID,
                     **options):
    """Linear radiance image (H, W, 3) float32 of a LoadedScene by radiosity (`--method radiosity`).

    The solution is computed once per scene and settings and kept; `options` go to
    `radiosity.solve_scene` (order, rays, source_rays, vertex_mode, tol, seed). The image is kept
    too, by the solution's settings, the camera, the background, the size and the shading.
    """
    width = int(width or loaded.width)
    height = int(height or loaded.height)
    settings = (patch_size, solver, jnp.dtype(dtype).name, options)

    def view():
        solution = solution_for(loaded, patch_size, solver, dtype, progress, **options)
        return view_solution(solution, None, width, height, shading, dtype, progress, pixel_grid)

    return kept.view(loaded, settings, (width, height, shading, int(pixel_grid)), view)


# --- the coloured mesh (pyvista / ParaView) --------------------------------------------------------

def solution_polydata(solution):
    """pyvista.PolyData of the patches: cell data 'radiosity' (B, RGB) and 'radiance' (B/π) per patch,
    point data of the same names per vertex (what Gouraud shading interpolates)."""
    import pyvista as pv

    mesh = solution.mesh
    faces = []
    for ids, tri in zip(mesh.vertex_ids, mesh.is_triangle):
        faces.append([3, ids[0], ids[1], ids[2]] if tri else [4, *ids])
    flat = np.concatenate(faces).astype(np.int64)
    poly = pv.PolyData(np.asarray(mesh.vertices, np.float64), flat)
    poly.cell_data["radiosity"] = np.asarray(solution.radiosity, np.float32)[:, :3]
    poly.cell_data["radiance"] = np.asarray(solution.radiance, np.float32)[:, :3]
    poly.cell_data["material"] = mesh.material
    poly.point_data["radiosity"] = np.asarray(solution.vertex_radiosity, np.float32)[:, :3]
    poly.point_data["radiance"] = np.asarray(solution.vertex_radiance, np.float32)[:, :3]
    return poly
