"""Whitted's recursive ray tree as explicit arrays (Whitted 1980; the lecture's ray tracing).

The tree of one pixel is a complete binary heap of 2^max_depth − 1 nodes: node k (level
⌊log2(k+1)⌋ + 1, the primary ray is node 0 at level 1) has its reflected child at 2k + 1 and its
transmitted child at 2k + 2. A level is traced for all pixels of a tile at once; a node that was
not spawned (zero weight, total internal reflection, a parent that missed, or level = max_depth)
is inactive and contributes nothing. At each hit

    local = ka·Ia + Σ_lights visible · I_l·(kd·max(0, N·L) + ks·max(0, N·H)^ns),

H = normalize(L − O), L and d measured from the hit point p, I_l/d² for inverse-square lights, N
facing the incoming ray; `visible` needs N·L > 0 and a shadow ray from p + εN, aimed at the light,
that meets no surface closer than the light minus ε. A ray that hits an emitter's front takes its
emission and spawns nothing (an emitter is seen, not shaded: contract §4); its back is shaded like
any surface. The
pixel is the post-order accumulation value(k) = local(k) + kr ⊙ value(2k+1) + kt ⊙ value(2k+2).
"""

from typing import NamedTuple

import functools

import jax
import jax.numpy as jnp

from .camera import pixel_coordinates, primary_rays
from .film import RenderResult, finite_image, run_tiles
from .illumination import light_term
from .intersection import closest_hit, occluded, surface_at
from .optics import dot, normalize, reflect, refract
from .scene import Scene


class Features(NamedTuple):
    """Parts of the model that can be switched off (the grader renders without each to diagnose)."""

    shadows: bool = True
    reflection: bool = True
    refraction: bool = True


class RayTree(NamedTuple):
    """A tile's ray trees: (P, K) arrays for P pixels and K = 2^max_depth − 1 nodes.

    shadow_* are (P, K, L) for the L point lights.
    """

    active: jax.Array
    origin: jax.Array
    direction: jax.Array
    hit: jax.Array  # bool
    point: jax.Array
    normal: jax.Array  # facing the incoming ray
    local: jax.Array
    weight: jax.Array  # the factor the parent applies to this node's value (1 for the primary)
    value: jax.Array  # post-order accumulation; value[:, 0] is the pixel
    shadow_origin: jax.Array
    shadow_direction: jax.Array
    shadow_distance: jax.Array  # to the light (minus nothing: the light's position)
    shadow_blocked: jax.Array  # bool: blocked, or the light is behind the surface (N·L ≤ 0)
    shadow_contribution: jax.Array  # what the light adds to the node's local colour


def num_nodes(max_depth):
    return 2 ** max_depth - 1


def _shade(scene: Scene, o, d, active, features: Features):
    """Intersect one level's rays and compute local colour, spawn data and shadow rays."""
    mats = scene.materials
    eps = scene.epsilon
    hit = closest_hit(scene, o, d)
    did_hit = jnp.isfinite(hit.t) & active
    surf = surface_at(scene, o, d, hit)
    m = surf.material
    cos_out = dot(d, surf.normal)  # outward normal
    front = cos_out[..., 0] < 0
    n = jnp.where(front[..., None], surf.normal, -surf.normal)  # N faces the incoming ray
    p = surf.point

    # shadow rays, one per point light: (..., L, 3)
    lights = scene.lights
    to_light = lights.position - p[..., None, :]
    dist = jnp.sqrt(jnp.sum(to_light * to_light, axis=-1))
    l_dir = to_light / jnp.maximum(dist, jnp.finfo(dist.dtype).tiny)[..., None]
    s_origin = jnp.broadcast_to((p + eps * n)[..., None, :], l_dir.shape)
    n_dot_l = jnp.sum(n[..., None, :] * l_dir, axis=-1)
    # the shadow ray is aimed at the light from its own (offset) origin, so it reaches the light
    s_to = lights.position - s_origin
    s_dist = jnp.sqrt(jnp.sum(s_to * s_to, axis=-1))
    s_dir = s_to / jnp.maximum(s_dist, jnp.finfo(dist.dtype).tiny)[..., None]
    if features.shadows:
        blocked = occluded(scene, s_origin, s_dir, s_dist - eps)
    else:
        blocked = jnp.zeros(dist.shape, bool)
    # an emitter is seen, not shaded: a ray that hits its front takes its emission and ends; its
    # back, which emits nothing, is shaded like any surface
    emitter = jnp.any(mats.emission[m] > 0, axis=-1) & front
    visible = (n_dot_l > 0) & ~blocked & (lights.intensity.sum(-1) > 0) & ~emitter[..., None]
    falloff = jnp.where(lights.inverse_square, 1.0 / jnp.maximum(dist * dist, jnp.finfo(dist.dtype).tiny), 1.0)
    radiance = lights.intensity * falloff[..., None]
    term = light_term(n[..., None, :], l_dir, -d[..., None, :], mats.kd[m][..., None, :],
                      mats.ks[m][..., None, :], mats.ns[m][..., None], radiance)
    term = jnp.where(visible[..., None], term, 0.0)
    emission = jnp.where(front[..., None], mats.emission[m], 0.0)
    local = jnp.where(emitter[..., None], emission, mats.ka[m] * scene.ambient + term.sum(axis=-2))
    local = jnp.where(did_hit[..., None], local, scene.background)
    local = jnp.where(active[..., None], local, 0.0)

    # children: reflection from p + εN, transmission from p − εN (contract §4)
    shaded = did_hit & ~emitter
    kr = jnp.where(shaded[..., None], mats.kr[m], 0.0)
    kt = jnp.where(shaded[..., None], mats.kt[m], 0.0)
    r_dir = normalize(reflect(d, n))
    ior = mats.ior[m]
    n1 = jnp.where(front, 1.0, ior)
    n2 = jnp.where(front, ior, 1.0)
    t_dir, t_ok = refract(d, n, n1, n2)
    t_dir = normalize(t_dir)
    spawn_r = shaded & jnp.any(kr > 0, axis=-1) & features.reflection
    spawn_t = shaded & jnp.any(kt > 0, axis=-1) & t_ok & features.refraction
    children = ((p + eps * n, r_dir, spawn_r, kr), (p - eps * n, t_dir, spawn_t, kt))
    record = dict(hit=did_hit, point=p, normal=n, local=local, shadow_origin=s_origin,
                  shadow_direction=s_dir, shadow_distance=s_dist,
                  shadow_blocked=~visible, shadow_contribution=term)
    return record, children


SHADE_CHUNK = 4096  # rays shaded per step of a level: work follows the rays actually spawned


def _shade_active(scene: Scene, o, d, active, features: Features):
    """_shade over only the active rays of a level, in chunks of SHADE_CHUNK (o, d: (n, 3)).

    A level of the heap holds P·2^(level−1) slots but usually few spawned rays; compacting them
    keeps the cost proportional to the tree that exists, not to the complete binary tree.
    """
    n = o.shape[0]
    chunk = min(SHADE_CHUNK, n)
    order = jnp.nonzero(active, size=n, fill_value=0)[0]
    count = jnp.sum(active)
    probe_rec, probe_children = jax.eval_shape(
        lambda a, b, c: _shade(scene, a, b, c, features), o[:chunk], d[:chunk], active[:chunk])
    zeros = lambda s: jnp.zeros((n,) + s.shape[1:], s.dtype)
    out = jax.tree_util.tree_map(zeros, (probe_rec, probe_children))

    def body(c, out):
        start = c * chunk
        idx = jax.lax.dynamic_slice(order, (jnp.minimum(start, n - chunk),), (chunk,))
        shift = start - jnp.minimum(start, n - chunk)  # the last chunk may overlap the previous one
        lane = jnp.arange(chunk)
        valid = (lane >= shift) & (lane + jnp.minimum(start, n - chunk) < count)
        res = _shade(scene, o[idx], d[idx], valid, features)
        target = jnp.where(valid, idx, n)  # out of bounds: dropped
        return jax.tree_util.tree_map(lambda full, part: full.at[target].set(part, mode="drop"), out, res)

    n_chunks = (count + chunk - 1) // chunk
    rec, children = jax.lax.fori_loop(0, n_chunks, body, out)
    # inactive slots: background is not added, nothing spawns
    return rec, children


def trace_tree(scene: Scene, origin, direction, max_depth: int, features: Features = Features()) -> RayTree:
    """The full ray trees of P primary rays (origin, direction: (P, 3)), as (P, K) arrays."""
    P = origin.shape[0]
    dtype = origin.dtype
    o = origin[:, None, :]
    d = direction[:, None, :]
    active = jnp.ones((P, 1), bool)
    weight = jnp.ones((P, 1, 3), dtype)
    levels = []
    for level in range(1, max_depth + 1):
        width = o.shape[1]
        flat = lambda x: x.reshape((P * width,) + x.shape[2:])
        rec, ch = _shade_active(scene, flat(o), flat(d), flat(active), features)
        unflat = lambda x: x.reshape((P, width) + x.shape[1:])
        record = jax.tree_util.tree_map(unflat, rec)
        children = jax.tree_util.tree_map(unflat, ch)
        levels.append(dict(record, active=active, origin=o, direction=d, weight=weight))
        if level == max_depth:
            break
        (ro, rd, ra, rw), (to, td, ta, tw) = children
        # interleave so that the children of node k land at 2k+1 (reflected) and 2k+2 (transmitted)
        o = jnp.stack([ro, to], axis=2).reshape(P, -1, 3)
        d = jnp.stack([rd, td], axis=2).reshape(P, -1, 3)
        active = jnp.stack([ra, ta], axis=2).reshape(P, -1)
        weight = jnp.stack([rw, tw], axis=2).reshape(P, -1, 3)
    # post-order accumulation, deepest level first
    levels[-1]["value"] = levels[-1]["local"]
    for k in range(len(levels) - 2, -1, -1):
        below = levels[k + 1]
        child = below["value"].reshape(P, -1, 2, 3)
        w = below["weight"].reshape(P, -1, 2, 3)
        a = below["active"].reshape(P, -1, 2, 1)
        levels[k]["value"] = levels[k]["local"] + jnp.sum(jnp.where(a, w * child, 0.0), axis=2)
    return RayTree(**{k: jnp.concatenate([lv[k] for lv in levels], axis=1) for k in RayTree._fields})


def whitted_radiance(scene: Scene, origin, direction, max_depth: int, features: Features = Features()):
    """Pixel values (P, 3) of P primary rays: the root of each ray tree."""
    return trace_tree(scene, origin, direction, max_depth, features).value[:, 0]


NODE_RAYS_PER_TILE = 1 << 19  # pixels per tile × tree nodes, bounds a tile's memory
MAX_TILE_PIXELS = 1 << 14


@functools.partial(jax.jit, static_argnames=("width", "height", "max_depth", "features"))
def _whitted_tile(scene, pixels, width, height, max_depth, features):
    i, j = pixel_coordinates(pixels, width)
    o, d = primary_rays(scene.camera, i, j, width, height)
    return whitted_radiance(scene, o, d, max_depth, features)


def tile_size(max_depth, n_pixels):
    """Pixels per tile: fixed per scene shape, so an image of any size compiles once."""
    return max(1, min(n_pixels, MAX_TILE_PIXELS, NODE_RAYS_PER_TILE // num_nodes(max_depth)))


def render_whitted(scene: Scene, *, width, height, max_depth, features: Features = Features(), progress=True):
    """The Whitted image (one ray tree per pixel centre) as a RenderResult."""
    n = width * height
    fn = lambda px: _whitted_tile(scene, px, width, height, max_depth, features)
    rgb = run_tiles(fn, n, tile_size(max_depth, n), progress, desc="whitted")
    return RenderResult(finite_image(rgb, height, width), None, "whitted", 1)
