"""The unbiased path tracer: the ground truth for diffuse interreflection (Kajiya 1986).

Estimates the rendering equation L(x→ω_o) = Le + ∫ f(ω_i, ω_o) L(x←ω_i) |cos θ_i| dω_i in radiance
units, RGB or spectral-converted alike, for the physical materials of docs/scene_format.md:

- Lambertian, f = albedo/π (two-sided: N faces the incoming ray, as in whitted);
- mirror, a delta lobe of reflectance `mirror` in R = O − 2(O·N)N;
- smooth dielectric (`dielectric`, index `ior`, untinted): reflect with probability F (Fresnel,
  unpolarised; F = 1 under total internal reflection), refract by Snell's law otherwise. Radiance
  crossing into the medium of index n2 from n1 is scaled by (n1/n2)² (L/n² is invariant; pbrt-v3
  §8.2, Veach 1997 §5.2); it cancels on a path that leaves again;
- emission Le from the front side only ((v1−v0)×(v2−v0), a sphere's outside); `background` for
  rays that leave the scene. `ka`, `ks` and the ambient light are the lecture's, not used here.

A material may mix the lobes (albedo + mirror + dielectric); one lobe is chosen per bounce with
probability ∝ its mean reflectance (1 for a dielectric) and its weight divided by that probability.

Direct light at every vertex with a Lambertian lobe (next-event estimation):
- one point y on an emitter triangle, triangle e chosen with the scene's pmf (area × luminance)
  and y uniform on it, pdf_A = pmf_e/A_e, i.e. pdf_ω = pdf_A·d²/cos θ_y in solid angle;
  combined with BSDF sampling by multiple importance sampling, power heuristic
  w = p_a²/(p_a² + p_b²) (Veach & Guibas 1995), the BSDF pdf being the lobe's one-sample mixture
  pdf p_lobe·cos θ/π. An emitter hit after a delta bounce (or by the camera ray) has weight 1,
  and so do emitting spheres, which the scene's emitter list does not hold (found by BSDF
  sampling only: unbiased, noisier);
- every point light, a delta light: I·cos θ_x/d² (or I·cos θ_x without falloff) times f, if the
  shadow ray reaches it. A point light reflected or refracted by a delta lobe cannot be found by
  a unidirectional tracer (no caustics from point lights), as in every such tracer.

Russian roulette (unbiased): from bounce RR_MIN_BOUNCES on, a path survives with probability
q = min(1, max_c(β_c·η²)/RR_THRESHOLD) and its throughput β is divided by q: a path goes on at full
weight while its throughput is above the threshold, and only the dim tail is played by chance
(fewer bounces than always going on, far less variance than pbrt's q = min(1, max β) in bright
enclosures). η² undoes the (n1/n2)² radiance scaling, so a path inside glass is not killed for it
(pbrt-v3 §14.5.5). From bounce RR_CAPPED_BOUNCES on, q ≤ RR_MAX_SURVIVAL = 0.95 as well, so every
path ends with probability 1 (even in a closed scene of albedo 1) and is still alive at bounce k
with probability ≤ 0.95^(k−64): MAX_BOUNCES = 1024, the while loop's safety cap, is reached with
probability < 1e-21. There is no depth limit: path reads no `max_depth` (the lecture's, for whitted
and distribution), so a scene's −1 (no limit, docs/scene_format.md) and any finite value render alike, and
memory is that of one vertex per lane whatever the depth.

ε offsets as in docs/methods.md: a ray leaves p + εN on the side it travels (p − εN when refracted);
shadow rays stop ε before the light.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import estimator
from .intersection import closest_hit, occluded, surface_at
from .optics import fresnel_dielectric, normalize, reflect, refract
from .film import RenderResult
from .sampling import pick_from_cdf, sample_cosine_hemisphere, sample_triangle

RR_MIN_BOUNCES = 3
RR_THRESHOLD = 0.05
RR_CAPPED_BOUNCES = 64
RR_MAX_SURVIVAL = 0.95
MAX_BOUNCES = 1024


class PathState(NamedTuple):
    """One path per lane, between two bounces."""

    origin: jax.Array  # (N, 3)
    direction: jax.Array  # (N, 3) unit
    time: jax.Array  # (N,) shutter time (motion blur)
    throughput: jax.Array  # (N, 3) β = Π f cos / pdf
    eta_scale: jax.Array  # (N,) Π (n2/n1)² over refractions: β·η² is what Russian roulette reads
    radiance: jax.Array  # (N, 3) what the path has gathered
    bounce: jax.Array  # (N,) int32: vertices so far
    alive: jax.Array  # (N,) bool
    specular: jax.Array  # (N,) bool: the last direction came from the camera or a delta lobe
    bsdf_pdf: jax.Array  # (N,) solid-angle pdf of the last direction (for MIS at an emitter hit)


class PathOptions(NamedTuple):
    next_event: bool = True  # False: BSDF sampling only (emitters found by hitting them)
    traits: estimator.SceneTraits = estimator.SceneTraits()  # what the code must handle
    # Variants for grading's diagnoses (the defaults trace the image above, bit for bit):
    stop_after_bounces: int = -1  # k ≥ 0: paths stop after k bounces (0: direct light only); −1: no cut
    reflection: bool = True  # False: the mirror lobe absorbs (a render without mirror reflection)
    refraction: bool = True  # False: a dielectric absorbs what it would transmit (no refraction)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def begin(scene, o, d, time, params):
    n, dtype = o.shape[0], o.dtype
    return PathState(o, d, time, jnp.ones((n, 3), dtype), jnp.ones((n,), dtype), jnp.zeros((n, 3), dtype),
                     jnp.zeros((n,), jnp.int32), jnp.ones((n,), bool), jnp.ones((n,), bool),
                     jnp.zeros((n,), dtype))


def _power_heuristic(a, b):
    """a²/(a² + b²): the MIS weight of the strategy with density a against the one with b (1 where b = 0)."""
    a2, b2 = a * a, b * b
    return jnp.where(b2 > 0, a2 / jnp.where(a2 + b2 > 0, a2 + b2, 1.0), 1.0)


def triangle_light_pdf(scene):
    """(T,) area density pmf_e/A_e with which next-event estimation picks a point of each triangle (0: not an emitter)."""
    em = scene.emitters
    real = jnp.arange(em.pmf.shape[0]) < em.count
    dens = jnp.where(real & (em.area > 0), em.pmf / jnp.where(em.area > 0, em.area, 1.0), 0.0)
    return jnp.zeros(scene.tri_v0.shape[0], dens.dtype).at[em.triangle].add(dens)


def _moved_triangle(scene, k, time):
    shift = scene.tri_velocity[k] * time[:, None]
    return scene.tri_v0[k] + shift, scene.tri_v1[k] + shift, scene.tri_v2[k] + shift


def direct_light(scene, u_pick, u_point, x, n, f, p_diffuse, time, mis: bool, traits: estimator.SceneTraits):
    """Next-event estimate of the light reflected by the Lambertian lobe f = albedo/π at x (n faces
    the incoming ray): one emitter-triangle sample (the triangle by u_pick[:, 0], the point by
    u_point, (N, 2) each) + every point light. Geometry (L, d, cos θ) is measured from x; the
    shadow rays leave x + εN aimed at the light and stop ε short of it. `time` None: nothing moves."""
    em, lights = scene.emitters, scene.lights
    dtype = x.dtype
    eps = scene.epsilon
    shadow_origin = x + eps * n
    if not (traits.area_lights or traits.point_lights):
        return jnp.zeros_like(x)
    if time is None:
        time = jnp.zeros(x.shape[:1], dtype)
    # emitter triangle by its cdf, then a uniform point on it
    e = pick_from_cdf(em.cdf, u_pick[:, 0])
    tri = em.triangle[e]
    v0, v1, v2 = _moved_triangle(scene, tri, time)
    y, _ = sample_triangle(u_point, v0, v1, v2)
    n_y = normalize(jnp.cross(v1 - v0, v2 - v0))
    to_y = y - x
    dist2 = _dot(to_y, to_y)
    dist = jnp.sqrt(dist2)
    w_y = to_y / jnp.maximum(dist, jnp.finfo(dtype).tiny)[:, None]
    cos_x = _dot(n, w_y)
    cos_y = -_dot(n_y, w_y)
    pmf, area = em.pmf[e], em.area[e]
    usable = (em.count > 0) & (pmf > 0) & (cos_x > 0) & (cos_y > 0)
    # Le·f·cos θx / pdf_ω with pdf_ω = (pmf/A)·d²/cos θy
    geometry = jnp.where(usable, cos_x * cos_y * area / jnp.where(usable, pmf * dist2, 1.0), 0.0)
    if mis:
        # BSDF-sampling density of w_y against the light's, both in solid angle, as a ratio
        bsdf_over_light = p_diffuse * jnp.maximum(cos_x, 0.0) / jnp.pi * cos_y * area / jnp.where(usable, pmf * dist2, 1.0)
        weight = 1.0 / (1.0 + bsdf_over_light * bsdf_over_light)
    else:
        weight = jnp.ones_like(geometry)
    le = scene.materials.emission[scene.tri_material[tri]]
    area_term = (weight * geometry)[:, None] * le

    # point lights (delta): I·cos θx·falloff
    to_l = lights.position[None, :, :] - x[:, None, :]
    d_l = jnp.sqrt(_dot(to_l, to_l))
    w_l = to_l / jnp.maximum(d_l, jnp.finfo(dtype).tiny)[..., None]
    cos_l = _dot(n[:, None, :], w_l)
    falloff = jnp.where(lights.inverse_square, 1.0 / jnp.maximum(d_l * d_l, jnp.finfo(dtype).tiny), 1.0)
    lit = (cos_l > 0) & (jnp.sum(lights.intensity, -1) > 0)
    point_terms = jnp.where(lit[..., None], lights.intensity * (cos_l * falloff)[..., None], 0.0)

    # all shadow rays at once: (N, k) for the area sample and the point lights the scene has
    targets, want, terms = [], [], []
    if traits.area_lights:
        targets, want, terms = [y[:, None, :]], [usable[:, None]], [area_term[:, None, :]]
    if traits.point_lights:
        targets = targets + [jnp.broadcast_to(lights.position, (x.shape[0],) + lights.position.shape)]
        want, terms = want + [lit], terms + [point_terms]
    targets, want, terms = (jnp.concatenate(a, axis=1) for a in (targets, want, terms))
    to_target = targets - shadow_origin[:, None, :]
    reach = jnp.sqrt(_dot(to_target, to_target))
    dirs = to_target / jnp.maximum(reach, jnp.finfo(dtype).tiny)[..., None]
    origins = jnp.broadcast_to(shadow_origin[:, None, :], dirs.shape)
    shadow_time = jnp.broadcast_to(time[:, None], want.shape) if traits.motion else None
    blocked = occluded(scene, origins, dirs, jnp.where(want, reach - eps, 0.0), time=shadow_time)
    visible = want & ~blocked
    return f * jnp.sum(jnp.where(visible[..., None], terms, 0.0), axis=1)


def russian_roulette(throughput, eta_scale, bounce, u, play):
    """(β/q where played, survives): a path with β·η² above RR_THRESHOLD goes on at full weight,
    the dim tail survives with q = max_c(β_c·η²)/RR_THRESHOLD, and from RR_CAPPED_BOUNCES on
    q ≤ RR_MAX_SURVIVAL (see the module docstring). `play` (N,) bool: where roulette applies."""
    q = jnp.minimum(jnp.where(bounce >= RR_CAPPED_BOUNCES, RR_MAX_SURVIVAL, 1.0),
                    jnp.max(throughput, -1) * eta_scale / RR_THRESHOLD)
    survive = jnp.where(play, u < q, True)
    throughput = jnp.where(play[:, None], throughput / jnp.where(q > 0, q, 1.0)[:, None], throughput)
    return throughput, survive


def advance(options: PathOptions, scene, st: PathState, key, params):
    """One vertex of every live path: what it sees, the direct light there, the next direction."""
    mats = scene.materials
    dtype = st.origin.dtype
    alive = st.alive
    time = st.time if options.traits.motion else None
    hit = closest_hit(scene, st.origin, st.direction, time=time)
    found = jnp.isfinite(hit.t) & alive
    surf = surface_at(scene, st.origin, st.direction, hit, time=time)
    cos_out = _dot(st.direction, surf.normal)
    front = cos_out < 0
    n = jnp.where(front[:, None], surf.normal, -surf.normal)  # facing the incoming ray
    m = surf.material
    p = surf.point

    # emission seen (front side), MIS-weighted against next-event estimation; or the background
    le = jnp.where(front[:, None], mats.emission[m], 0.0)
    if options.next_event:
        n_tri = scene.tri_v0.shape[0]
        is_tri = hit.prim < n_tri
        dens = jnp.where(is_tri, triangle_light_pdf(scene)[jnp.clip(hit.prim, 0, n_tri - 1)], 0.0)
        t = jnp.where(found, hit.t, 0.0)
        # w = p_bsdf²/(p_bsdf² + p_light²), p_light = dens·t²/|cos θy|; multiplied through by |cos θy|
        w = _power_heuristic(st.bsdf_pdf * jnp.abs(cos_out), dens * t * t)
        le = le * jnp.where(st.specular, 1.0, w)[:, None]
    seen = jnp.where(found[:, None], le, jnp.where(alive[:, None], scene.background, 0.0))
    radiance = st.radiance + st.throughput * seen

    # lobes and their one-sample selection probabilities
    albedo, mirror = mats.albedo[m], mats.mirror[m]
    ior = mats.ior[m]
    w_d = jnp.mean(albedo, -1)
    w_m = jnp.mean(mirror, -1)
    w_t = mats.dielectric[m].astype(dtype)
    total = w_d + w_m + w_t
    safe_total = jnp.where(total > 0, total, 1.0)
    p_d = w_d / safe_total
    eps = scene.epsilon
    above = p + eps * n
    below = p - eps * n

    # this vertex's numbers: light triangle, light point, lobe, direction, roulette
    u = estimator.vertex_samples(key, st.bounce, 5, dtype)
    if options.next_event:
        direct = direct_light(scene, u[:, 0], u[:, 1], p, n, albedo / jnp.pi, p_d, time, mis=True,
                              traits=options.traits)
        lit = found & (w_d > 0)
        if options.stop_after_bounces >= 0:  # the light a vertex past the cut would add is left out
            lit = lit & (st.bounce <= options.stop_after_bounces)
        radiance = radiance + jnp.where(lit[:, None], st.throughput * direct, 0.0)

    # next direction
    u_lobe, u_dir, u_rr = u[:, 2], u[:, 3], u[:, 4, 0]
    c = u_lobe[:, 0] * total
    # (rounding of u·total must never pick a lobe of zero weight)
    is_d = (c < w_d) | ((w_m == 0) & (w_t == 0))
    is_m = ~is_d & ((c < w_d + w_m) | (w_t == 0))
    is_t = ~is_d & ~is_m

    wi_d, pdf_cos = sample_cosine_hemisphere(u_dir, n)
    cos_d = _dot(wi_d, n)
    if not options.traits.specular:  # Lambertian lobes only: every bounce is diffuse (is_d above)
        throughput = st.throughput * (albedo / jnp.where(p_d > 0, p_d, 1.0)[:, None])
        return _cut(options, _next_state(st, alive, radiance, found & (total > 0) & (cos_d > 0) & (pdf_cos > 0),
                                         wi_d, above, throughput, st.eta_scale, is_d, cos_d, p_d, u_rr))
    wi_r = normalize(reflect(st.direction, n))
    n1 = jnp.where(front, 1.0, ior).astype(dtype)
    n2 = jnp.where(front, ior, 1.0).astype(dtype)
    fresnel = fresnel_dielectric(-_dot(st.direction, n), n1, n2)
    wi_t, t_ok = refract(st.direction, n, n1, n2)
    wi_t = normalize(wi_t)
    transmit = is_t & t_ok & (u_lobe[:, 1] >= fresnel)  # F = 1 under TIR: never transmitted

    direction = jnp.where(is_d[:, None], wi_d, jnp.where(transmit[:, None], wi_t, wi_r))
    origin = jnp.where(transmit[:, None], below, above)
    ratio2 = (n1 / n2) ** 2
    factor = jnp.where(is_d[:, None], albedo / jnp.where(p_d > 0, p_d, 1.0)[:, None],
                       jnp.where(is_m[:, None], mirror * (safe_total / jnp.where(w_m > 0, w_m, 1.0))[:, None],
                                 (safe_total * jnp.where(transmit, ratio2, 1.0))[:, None]))
    throughput = st.throughput * factor
    eta_scale = st.eta_scale * jnp.where(transmit, 1.0 / ratio2, 1.0)
    ok = found & (total > 0) & jnp.where(is_d, (cos_d > 0) & (pdf_cos > 0), True)
    if not options.reflection:
        ok = ok & ~is_m
    if not options.refraction:
        ok = ok & ~transmit
    return _cut(options, _next_state(st, alive, radiance, ok, direction, origin, throughput, eta_scale, is_d, cos_d,
                                     p_d, u_rr))


def _cut(options: PathOptions, st: PathState):
    """Paths stopped after options.stop_after_bounces bounces: a path goes on to the vertex after its
    last bounce only to see an emitter there (the BSDF-sampled half of that bounce's direct light)."""
    if options.stop_after_bounces < 0:
        return st
    return st._replace(alive=st.alive & (st.bounce <= options.stop_after_bounces + 1))


def _next_state(st: PathState, alive, radiance, ok, direction, origin, throughput, eta_scale, is_d, cos_d, p_d, u_rr):
    """The state after a vertex: Russian roulette, then every field kept where the path ended."""
    bounce = st.bounce + 1
    throughput, survive = russian_roulette(throughput, eta_scale, bounce, u_rr, bounce >= RR_MIN_BOUNCES)
    alive_next = ok & survive & (bounce < MAX_BOUNCES)

    keep = lambda new, old: jnp.where(alive_next.reshape(alive_next.shape + (1,) * (new.ndim - 1)), new, old)
    return PathState(
        origin=keep(origin, st.origin), direction=keep(direction, st.direction), time=st.time,
        throughput=keep(throughput, st.throughput), eta_scale=keep(eta_scale, st.eta_scale),
        radiance=jnp.where(alive[:, None], radiance, st.radiance),
        bounce=jnp.where(alive, bounce, st.bounce), alive=alive_next,
        specular=keep(~is_d, st.specular),
        bsdf_pdf=keep(jnp.where(is_d, p_d * jnp.maximum(cos_d, 0.0) / jnp.pi, 0.0), st.bsdf_pdf),
    )


@functools.lru_cache(maxsize=None)
def integrator(options: PathOptions = PathOptions()) -> estimator.Integrator:
    """The path tracer as a `estimator.Integrator` (one object per options, so it compiles once)."""
    return estimator.Integrator(begin, functools.partial(advance, options), options.traits)


def render_path(loaded, scene, *, spp=None, seed=0, width=None, height=None, sampler=None, progress=True,
                next_event=True, lanes=estimator.LANES, stop_after_bounces=-1, reflection=True, refraction=True,
                **unknown):
    """Path-traced radiance of a LoadedScene: RenderResult with the variance of each pixel's mean.

    `next_event=False` traces BSDF sampling only (an independent estimator of the same image).
    `stop_after_bounces` k ≥ 0, `reflection=False`, `refraction=False`: the variants grading compares
    with (paths cut after k bounces, mirror or transmission lobes absorbing; see PathOptions).
    `lanes`: pixels per device and call, the compiled shape (see reference.estimator: the image is
    bit-identical for any device count and tiling at one `lanes`).
    """
    if unknown:
        raise estimator.SamplingError(f"path: unknown option(s) {', '.join(sorted(unknown))}")
    width = int(width or loaded.width)
    height = int(height or loaded.height)
    options = PathOptions(bool(next_event), estimator.scene_traits(scene), int(stop_after_bounces), bool(reflection),
                          bool(refraction))
    rgb, variance, spp = estimator.render_image(
        integrator(options), scene, spp=spp, seed=seed, width=width, height=height,
        sampler=sampler, params=(), lanes=lanes, progress=progress, desc="path")
    return RenderResult(rgb, variance, "path", spp)


def material_ids(scene, width, height):
    """(H, W) int32: the material index of what each pixel centre's primary ray hits, −1 where it
    leaves the scene (grading's per-material ratios: `wrong_material`)."""
    from .camera import primary_rays

    index = jnp.arange(width * height)
    i, j = index % width, index // width
    o, d = primary_rays(scene.camera, i, j, width, height)
    hit = closest_hit(scene, o, d)
    surf = surface_at(scene, o, d, hit)
    ids = jnp.where(jnp.isfinite(hit.t), surf.material, -1)
    return ids.reshape(height, width).astype(jnp.int32)
