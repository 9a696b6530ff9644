"""Distribution ray tracing (Cook, Porter & Carpenter 1984) over the lecture's Whitted model.

Each sample of a pixel is a random ray tree of the whitted model (reference.whitted), with every
integral the model leaves implicit sampled at random:

- the pixel area: a sub-pixel position by the chosen sampler (anti-aliasing, reference.estimator);
- the lens: a point of the thin lens of radius `aperture_radius`, aimed at the point of the ray
  through the pixel on the plane at `focus_distance` (depth of field, reference.camera);
- the shutter: a time uniform in [open, close]; every primitive moves by velocity × time
  (motion blur; the same time along the whole tree);
- area lights (soft shadows, penumbrae): at every node one point y of an emitter triangle, the
  triangle chosen with the scene's pmf (area × luminance), y uniform on it, acts as a point light of
  intensity Le·A·max(0, n_y·(−L))/pmf with inverse-square falloff (docs/methods.md) in the local model
      local = Le (front side) + ka·Ia + Σ_lights visible · I_l/d²·(kd·max(0, N·L) + ks·max(0, N·H)^ns)
  beside the scene's point lights, shaded exactly as whitted shades them. Its mean over y is
  kd·Le·∫ cos θ_x cos θ_y / d² dA (no 1/π: the lecture's model, not radiance);
- glossy reflection and translucency: for a material of glossiness g > 0 the reflected
  (transmitted) child goes in a direction drawn from the normalised Phong lobe
  (n+1)/(2π)·cos^n α around the mirror (refracted) direction, with the exponent
      n = 2/g² − 2,
  the Phong exponent that matches a Beckmann lobe of roughness g (Walter et al. 2007, eq. 33):
  g → 0 is the perfect mirror/refraction, g = 1 a lobe as wide as a hemisphere (n = 0). g = 0 is
  exactly whitted's direction. A drawn direction on the wrong side of the surface is absent (the
  lobe's energy there is lost, as in Cook's renderer).

The tree follows whitted's recursion: children kr (reflected) and kt (transmitted), spawned only
while the node's level < max_depth, no transmitted child under total internal reflection, every
surface blocks shadow rays, ε offsets of docs/methods.md, `Features` switch shadows, reflection and
refraction off. Rather than tracing both children, a sample follows one of them, chosen with
probability P ∝ Σ_channels k of the spawnable ones, with weight k/P: an unbiased estimate of
kr ⊙ value(reflected) + kt ⊙ value(transmitted), so a sample costs at most max_depth nodes and
the mean over samples converges to the supersampled whitted image of the same scene (glossiness 0,
no area lights, pinhole, no motion). Emitting spheres are seen but do not shade (the scene's
emitter list holds triangles).

`max_depth` −1 (no limit, docs/scene_format.md): the branch goes on while a child is spawned, and from level
RR_MIN_BOUNCES on plays the path tracer's Russian roulette on its weight (reference.path: at full
weight above the threshold, the dim tail by chance, survival capped at 0.95 from level 64), so it
ends with probability 1, unbiased; MAX_BOUNCES levels is the safety cap, reached with probability
< 1e-21. A lane holds one node at a time, so memory never grows with the depth.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import estimator
from .illumination import light_term
from .intersection import closest_hit, occluded, surface_at
from .film import RenderResult
from .optics import normalize, reflect, refract
from .path import MAX_BOUNCES, RR_MIN_BOUNCES, russian_roulette
from .sampling import pick_from_cdf, sample_phong_lobe, sample_triangle_light
from .whitted import Features


def glossy_exponent(glossiness):
    """Phong lobe exponent n = 2/g² − 2 of a glossiness g ∈ (0, 1] (Walter et al. 2007, eq. 33)."""
    g = jnp.clip(glossiness, jnp.finfo(jnp.asarray(glossiness).dtype).tiny ** 0.25, 1.0)
    return jnp.maximum(2.0 / (g * g) - 2.0, 0.0)


class TreeState(NamedTuple):
    """The branch of one sample's ray tree that a lane follows."""

    origin: jax.Array  # (N, 3)
    direction: jax.Array  # (N, 3)
    time: jax.Array  # (N,)
    weight: jax.Array  # (N, 3) product of the weights (kr, kt over their choice probability) above
    radiance: jax.Array  # (N, 3) Σ weight ⊙ local over the nodes so far
    level: jax.Array  # (N,) int32, the primary ray is level 1
    alive: jax.Array  # (N,) bool


class DistributionParams(NamedTuple):
    max_depth: jax.Array  # () int32; −1: no limit (Russian roulette)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def begin(scene, o, d, time, params):
    n, dtype = o.shape[0], o.dtype
    return TreeState(o, d, time, jnp.ones((n, 3), dtype), jnp.zeros((n, 3), dtype),
                     jnp.ones((n,), jnp.int32), jnp.ones((n,), bool))


def area_light_sample(scene, u_pick, u_point, p, time):
    """One point y of an emitter triangle per lane (the triangle by u_pick[:, 0], the point by u_point),
    as a point light seen from p: (position (N, 3), intensity (N, 3)) with I = Le·A·max(0, n_y·(−L))/pmf
    (zero without emitters)."""
    em = scene.emitters
    e = pick_from_cdf(em.cdf, u_pick[:, 0])
    tri = em.triangle[e]
    shift = scene.tri_velocity[tri] * time[:, None]
    le = scene.materials.emission[scene.tri_material[tri]]
    s = sample_triangle_light(u_point, p, scene.tri_v0[tri] + shift, scene.tri_v1[tri] + shift,
                              scene.tri_v2[tri] + shift, le)
    pmf = em.pmf[e]
    usable = (em.count > 0) & (pmf > 0)
    intensity = jnp.where(usable[:, None], s.intensity / jnp.where(usable, pmf, 1.0)[:, None], 0.0)
    return s.position, intensity


def local_colour(options, scene, u_light, p, n, d, m, front, time):
    """The local model at p (n facing the ray): emission, ambient, point lights and one area-light
    sample (drawn by u_light (N, 2, 2): triangle, point). `time` None: nothing moves."""
    mats, lights = scene.materials, scene.lights
    features, traits = options.features, options.traits
    eps = scene.epsilon
    dtype = p.dtype
    emission = jnp.where(front[:, None], mats.emission[m], 0.0)
    local = emission + mats.ka[m] * scene.ambient
    if not (traits.point_lights or traits.area_lights):
        return local
    # the area sample is one more inverse-square point light, shaded as whitted shades its lights
    position, intensity, inverse_square = [], [], []
    if traits.point_lights:
        position.append(jnp.broadcast_to(lights.position, (p.shape[0],) + lights.position.shape))
        intensity.append(jnp.broadcast_to(lights.intensity, (p.shape[0],) + lights.intensity.shape))
        inverse_square.append(lights.inverse_square)
    if traits.area_lights:
        y, i_y = area_light_sample(scene, u_light[:, 0], u_light[:, 1], p,
                                   jnp.zeros(p.shape[:1], dtype) if time is None else time)
        position.append(y[:, None, :])
        intensity.append(i_y[:, None, :])
        inverse_square.append(jnp.ones((1,), bool))
    position, intensity = jnp.concatenate(position, axis=1), jnp.concatenate(intensity, axis=1)
    inverse_square = jnp.concatenate(inverse_square)
    on_surface = jnp.arange(position.shape[1]) == position.shape[1] - 1 if traits.area_lights else False
    to_light = position - p[:, None, :]
    dist = jnp.sqrt(_dot(to_light, to_light))
    l_dir = to_light / jnp.maximum(dist, jnp.finfo(dtype).tiny)[..., None]
    s_origin = jnp.broadcast_to((p + eps * n)[:, None, :], l_dir.shape)
    n_dot_l = _dot(n[:, None, :], l_dir)
    s_dist = jnp.sqrt(_dot(position - s_origin, position - s_origin))
    lit = (n_dot_l > 0) & (jnp.sum(intensity, -1) > 0)
    if features.shadows:
        # a point light's shadow ray keeps whitted's direction; one to a point y of a surface must
        # aim at y from the offset origin, or it meets y's own surface short of y − ε
        s_dir = jnp.where(on_surface[:, None], normalize(position - s_origin), l_dir) if traits.area_lights else l_dir
        blocked = occluded(scene, s_origin, s_dir, jnp.where(lit, s_dist - eps, 0.0),
                           time=None if time is None else jnp.broadcast_to(time[:, None], lit.shape))
    else:
        blocked = jnp.zeros(lit.shape, bool)
    visible = lit & ~blocked
    falloff = jnp.where(inverse_square, 1.0 / jnp.maximum(dist * dist, jnp.finfo(dtype).tiny), 1.0)
    radiance = intensity * falloff[..., None]
    term = light_term(n[:, None, :], l_dir, -d[:, None, :], mats.kd[m][:, None, :], mats.ks[m][:, None, :],
                      mats.ns[m][:, None], radiance)
    term = jnp.where(visible[..., None], term, 0.0)
    return local + jnp.sum(term, axis=1)


class DistributionOptions(NamedTuple):
    features: Features = Features()
    traits: estimator.SceneTraits = estimator.SceneTraits()  # what the code must handle


def advance(options: DistributionOptions, scene, st: TreeState, key, params: DistributionParams):
    """One node of every live branch: its local colour, then one of its children."""
    features = options.features
    mats = scene.materials
    dtype = st.origin.dtype
    eps = scene.epsilon
    alive = st.alive
    time = st.time if options.traits.motion else None
    hit = closest_hit(scene, st.origin, st.direction, time=time)
    found = jnp.isfinite(hit.t) & alive
    surf = surface_at(scene, st.origin, st.direction, hit, time=time)
    front = _dot(st.direction, surf.normal) < 0
    n = jnp.where(front[:, None], surf.normal, -surf.normal)
    m = surf.material
    p = surf.point
    d = st.direction
    level = st.level

    # this node's numbers: light triangle, light point, branch, lobe, roulette
    u = estimator.vertex_samples(key, level, 5, dtype)
    local = local_colour(options, scene, u[:, :2], p, n, d, m, front, time)
    local = jnp.where(found[:, None], local, scene.background)
    radiance = st.radiance + jnp.where(alive[:, None], st.weight * local, 0.0)

    # children, as whitted spawns them; one is followed
    unlimited = params.max_depth < 0
    deeper = found & jnp.where(unlimited, level < MAX_BOUNCES, level < params.max_depth)
    kr, kt = mats.kr[m], mats.kt[m]
    ior = mats.ior[m]
    n1 = jnp.where(front, 1.0, ior).astype(dtype)
    n2 = jnp.where(front, ior, 1.0).astype(dtype)
    r_dir = normalize(reflect(d, n))
    t_dir, t_ok = refract(d, n, n1, n2)
    t_dir = normalize(t_dir)
    spawn_r = deeper & jnp.any(kr > 0, axis=-1) & features.reflection
    spawn_t = deeper & jnp.any(kt > 0, axis=-1) & t_ok & features.refraction
    s_r = jnp.where(spawn_r, jnp.sum(jnp.maximum(kr, 0.0), -1), 0.0)
    s_t = jnp.where(spawn_t, jnp.sum(jnp.maximum(kt, 0.0), -1), 0.0)
    s = s_r + s_t
    u_branch, u_lobe = u[:, 2], u[:, 3]
    reflected = spawn_r & ((u_branch[:, 0] * s < s_r) | ~spawn_t)
    axis = jnp.where(reflected[:, None], r_dir, t_dir)
    g = mats.glossiness[m]
    glossy = g > 0
    lobe_dir, _ = sample_phong_lobe(u_lobe, axis, glossy_exponent(jnp.where(glossy, g, 1.0)).astype(dtype))
    direction = jnp.where(glossy[:, None], normalize(lobe_dir), axis)
    side = _dot(direction, n)
    right_side = jnp.where(reflected, side > 0, side < 0)
    k = jnp.where(reflected[:, None], kr, kt)
    chosen = jnp.where(reflected, s_r, s_t)
    weight = st.weight * k * (s / jnp.where(chosen > 0, chosen, 1.0))[:, None]
    origin = jnp.where(reflected[:, None], p + eps * n, p - eps * n)
    u_rr = u[:, 4, 0]
    weight, survive = russian_roulette(weight, jnp.ones_like(u_rr), level, u_rr,
                                       unlimited & (level >= RR_MIN_BOUNCES))
    alive_next = (spawn_r | spawn_t) & right_side & survive

    keep = lambda new, old: jnp.where(alive_next.reshape(alive_next.shape + (1,) * (new.ndim - 1)), new, old)
    return TreeState(origin=keep(origin, st.origin), direction=keep(direction, st.direction), time=st.time,
                     weight=keep(weight, st.weight), radiance=jnp.where(alive[:, None], radiance, st.radiance),
                     level=jnp.where(alive, level + 1, level), alive=alive_next)


@functools.lru_cache(maxsize=None)
def integrator(options: DistributionOptions = DistributionOptions()) -> estimator.Integrator:
    """Distribution ray tracing as a `estimator.Integrator` (one object per options: compiled once)."""
    return estimator.Integrator(begin, functools.partial(advance, options), options.traits)


def render_distribution(loaded, scene, *, spp=None, seed=0, width=None, height=None, features=Features(),
                        sampler=None, progress=True, lanes=estimator.LANES, **unknown):
    """Distribution-ray-traced image of a LoadedScene: RenderResult with the variance of each pixel's mean.

    `lanes`: pixels per device and call, the compiled shape (see reference.estimator: the image is
    bit-identical for any device count and tiling at one `lanes`)."""
    if unknown:
        raise estimator.SamplingError(f"distribution: unknown option(s) {', '.join(sorted(unknown))}")
    width = int(width or loaded.width)
    height = int(height or loaded.height)
    options = DistributionOptions(Features(*(bool(f) for f in features)), estimator.scene_traits(scene))
    params = DistributionParams(jnp.int32(loaded.max_depth))
    rgb, variance, spp = estimator.render_image(
        integrator(options), scene, spp=spp, seed=seed, width=width, height=height, sampler=sampler,
        params=params, lanes=lanes, progress=progress, desc="distribution")
    return RenderResult(rgb, variance, "distribution", spp)
