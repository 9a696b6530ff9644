"""Monte Carlo images: every pixel an independent estimate from its own samples, pixels sharded
over the local devices.

A pixel's estimate is the mean of its samples; sample s of pixel p draws every random number from
`pixel_key(seed, p, s)` (reference.sampling, threefry): the camera's (pixel position, lens, time)
by threefry from fold_in(key, dimension), vertex v's from a counter-based stream of that key
(`vertex_samples`), decision k its k-th pair. Nothing depends on
which lane, tile or device traced it, so the image is the same, bit for bit, for every tiling and
every number of devices.

How a sample is traced is an `Integrator`: `begin(scene, o, d, time, params)` makes the state of a
camera ray, `advance(scene, state, key, params)` takes it one vertex further (the state carries
`radiance` and `alive`). `pixel_estimates` is a wavefront over a queue: the samples of a call
(count of each of N pixels) are N·count items, every lane takes one, and one `lax.while_loop` steps
all lanes one vertex at a time, dense (N lanes per intersection and shading call); a lane whose
path ended writes its sample to the pixel's slot of a sample buffer and takes the next item of the
queue at once, so lanes stay busy until the queue is empty and the wait at the end is that for one
path, not for the pixel whose `count` paths happened to be longest (a loop per path would wait every
step for the longest path of the batch; a lane per pixel, for the unluckiest pixel). Per-pixel mean
and sum of squared deviations then follow by Welford's update over the buffer, in sample order; a
pass of more than SAMPLES_PER_CALL samples is several calls pooled on the host (`combine`).

Pixel samplers (anti-aliasing), over the unit square of the pixel (docs/conventions.md §Camera):
- `grid`: the centres of an n×n sub-grid, n² = spp (regular supersampling; 1 spp is the centre);
- `jitter` (default): stratified, sample s uniform in stratum (s mod n, ⌊s/n⌋ mod n), n = ⌊√spp⌋;
- `adaptive`: a jittered first pass of spp samples, then ADAPTIVE_EXTRA·spp more jittered samples
  in each pixel whose mean differs from a 4-neighbour's by more than ADAPTIVE_CONTRAST of their
  level and by more than ADAPTIVE_Z standard errors (object boundaries, small objects; noise alone
  does not qualify). Both passes are fixed-shape compiled calls; the second runs on the list of
  flagged pixels only. Like every adaptive sampler it is consistent, not unbiased: which pixels get
  more samples depends on the first pass.

Devices and processes: every device estimates `lanes` pixels per call through the one
single-device program, and the processes of a distributed run share the pixels in blocks
(reference.execution.estimates).

Bit for bit: XLA's CPU code generator contracts a multiply and an add into one fused multiply-add
wherever the two end up in the same kernel, so the rounding of a value depends on how the program
was fused, which depends on the array shapes and, for a program partitioned by JAX (`shard_map`
or NamedSharding of the traced function), on the partitioner's passes: such a 4-way program rounds
differently from the 1-device one. Hence one program of one shape everywhere: every device always
estimates LANES pixels per call (the last tile padded) through the same single-device program,
lowered once (`jax.export`) and mapped as it is, and within one program a lane's value does not
depend on its position. The image is then the same, bit for bit, for every image size, tiling and
number of devices (tests/test_estimator.py, 1 against 4 devices). A different `lanes` gives the
same image up to float rounding, not bit for bit.
"""

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .execution import describe, estimates
from .film import finite_image
from .pixel_statistics import Estimate, combine

from .camera import primary_rays
from .sampling import dimension_key, grid_offset, jittered_offset, pixel_key, square_to_concentric_disk, uniform_2d

SAMPLERS = ("grid", "jitter", "adaptive")
DEFAULT_SAMPLER = "jitter"
DEFAULT_SPP = 64
LANES = 1024  # pixels a device estimates per call (see "Bit for bit" above)
SAMPLES_PER_CALL = 256  # samples of each pixel one call estimates at most (its sample buffer); more: several calls
ADAPTIVE_EXTRA = 3  # a flagged pixel gets 3·spp more samples (4·spp in all)
ADAPTIVE_CONTRAST = 0.1  # relative difference of neighbouring means that marks a boundary
ADAPTIVE_Z = 3.0  # ... and it must exceed the noise: |Δ| > 3 standard errors

# random-number dimensions of one sample (threefry's fold_in for the camera's, dimension_samples for a vertex's)
DIM_PIXEL, DIM_LENS, DIM_TIME = 0, 1, 2
DIM_VERTEX = 8  # vertex v draws its numbers from the stream of dimension DIM_VERTEX + v
DIMS_PER_VERTEX = 8  # decisions (pairs of numbers) a vertex may draw


class SamplingError(ValueError):
    """Unusable sampling options (spp, sampler, seed)."""


class SceneTraits(NamedTuple):
    """What a scene has, read on the host, so that the compiled code leaves out what it lacks."""

    motion: bool = True  # some primitive moves during an open shutter
    point_lights: bool = True
    area_lights: bool = True  # emitter triangles to sample
    lens: bool = True  # a thin lens (aperture > 0): camera rays from points of the lens
    specular: bool = True  # some material has a mirror or dielectric lobe (path's delta lobes)


def scene_traits(scene) -> SceneTraits:
    shutter = np.asarray(scene.camera.shutter)
    moving = bool(np.any(np.asarray(scene.tri_velocity) != 0) or np.any(np.asarray(scene.sphere_velocity) != 0))
    mats = scene.materials
    specular = bool(np.any(np.asarray(mats.mirror) != 0) or np.any(np.asarray(mats.dielectric)))
    return SceneTraits(moving and bool(shutter[1] > shutter[0]), int(scene.lights.count) > 0,
                       int(scene.emitters.count) > 0, bool(np.asarray(scene.camera.aperture_radius) > 0), specular)


class Integrator(NamedTuple):
    """How one sample is traced: begin(scene, o, d, time, params) -> state;
    advance(scene, state, key, params) -> state. The state has `radiance` (N, 3) and `alive` (N,).
    `traits`: what the camera must sample (a lens, a shutter time)."""

    begin: Callable
    advance: Callable
    traits: SceneTraits = SceneTraits()


def _mix32(x):
    """triple32 (C. Wellons, "Hash function prospector", 2018): a bijection of uint32 in which every
    input bit flips every output bit with probability ½ ± 0.02 (the lowest bias of its search)."""
    x = x ^ (x >> 17)
    x = x * jnp.uint32(0xED5AD4BB)
    x = x ^ (x >> 11)
    x = x * jnp.uint32(0xAC4C1B51)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x31848BAB)
    return x ^ (x >> 14)


def dimension_samples(key, dimension, decisions, dtype=jnp.float32):
    """u ∈ [0,1)² for `decisions` (≤ DIMS_PER_VERTEX) decisions of one dimension of a sample (the
    pixel position, the lens, the time, vertex v at DIM_VERTEX + v), shape key.shape + (decisions, 2).

    The sample's key is threefry's (`pixel_key`: independent across pixels and samples); within the
    sample, a dimension's numbers are a counter-based stream of it, word i = mix(mix(s_d + i·φ)) with
    s_d = mix(k₀ ⊕ mix(k₁ ⊕ mix(d))) over the key's two words and φ = 2³²/golden ratio, mix the
    triple32 bijection: a few integer operations per number where threefry takes twenty rounds
    (threefry for every number was a third of a path vertex's time). float32 numbers take 24 bits
    of one word, float64 53 bits of two; nothing depends on the lane, so images stay bit-identical
    on any tiling and device count."""
    if decisions > DIMS_PER_VERTEX:
        raise ValueError(f"a dimension draws at most {DIMS_PER_VERTEX} decisions, not {decisions}")
    words = jax.random.key_data(key).astype(jnp.uint32)  # (..., 2)
    d = jnp.broadcast_to(jnp.asarray(dimension).astype(jnp.uint32), words.shape[:-1])
    stream = _mix32(words[..., 0] ^ _mix32(words[..., 1] ^ _mix32(d)))
    wide = jnp.dtype(dtype) == jnp.float64
    count = 2 * decisions * (2 if wide else 1)
    w = _mix32(_mix32(stream[..., None] + jnp.arange(count, dtype=jnp.uint32) * jnp.uint32(0x9E3779B9)))
    if wide:
        hi, lo = (w[..., 0::2] >> 5).astype(dtype), (w[..., 1::2] >> 6).astype(dtype)
        u = (hi * 67108864.0 + lo) * (1.0 / 9007199254740992.0)  # (a·2²⁶ + b)/2⁵³
    else:
        u = (w >> 8).astype(dtype) * (1.0 / 16777216.0)  # /2²⁴
    return u.reshape(u.shape[:-1] + (decisions, 2))


def vertex_samples(key, vertex, decisions, dtype=jnp.float32):
    """The numbers of the first `decisions` decisions of vertex `vertex` (0: the camera ray's hit),
    (N, decisions, 2): dimension DIM_VERTEX + vertex of the sample (`dimension_samples`)."""
    return dimension_samples(key, DIM_VERTEX + jnp.asarray(vertex).astype(jnp.uint32), decisions, dtype)


def check_sampler(sampler, spp):
    """The sampler's name, validated against spp (grid needs a square number of samples)."""
    sampler = sampler or DEFAULT_SAMPLER
    if sampler not in SAMPLERS:
        raise SamplingError(f"unknown sampler {sampler!r}; choose one of {', '.join(SAMPLERS)}")
    if spp < 1:
        raise SamplingError(f"spp must be a positive integer, not {spp}")
    if sampler == "grid" and math.isqrt(spp) ** 2 != spp:
        n = math.isqrt(spp)
        raise SamplingError(f"the grid sampler needs a square number of samples per pixel (n×n sub-pixel grid); "
                         f"{spp} is not one: use {n * n} or {(n + 1) ** 2}, or --sampler jitter")
    return sampler


def camera_sample(scene, key, pixels, stratum, n_strata, grid, width, height, traits=SceneTraits()):
    """The camera ray of one sample per lane: sub-pixel position, lens point, shutter time.

    `stratum` is the sample's index within its pass, `n_strata` the side of the pass's sub-grid,
    `grid` (a traced bool) picks the grid's centres over jittered strata. The lens point is uniform
    on the unit disk (concentric map), scaled by the aperture in camera.primary_rays; a camera of
    aperture 0 takes the pinhole ray, exactly as whitted does. The time is uniform over the shutter.
    """
    cam = scene.camera
    dtype = cam.position.dtype
    i = (pixels % width).astype(dtype)
    j = (pixels // width).astype(dtype)
    jitter = jittered_offset(uniform_2d(dimension_key(key, DIM_PIXEL), dtype), stratum, n_strata)
    sub = jnp.where(grid, grid_offset(stratum, n_strata, dtype), jitter)
    w, h = width.astype(dtype), height.astype(dtype)
    if traits.motion:
        u_time = uniform_2d(dimension_key(key, DIM_TIME), dtype)[..., 0]
        time = cam.shutter[0] + u_time * (cam.shutter[1] - cam.shutter[0])
    else:  # nothing moves: the time is never read
        time = jnp.broadcast_to(cam.shutter[0], i.shape)
    o_pin, d_pin = primary_rays(cam, i, j, w, h, sub)
    if not traits.lens:
        return o_pin, d_pin, time
    lens = square_to_concentric_disk(uniform_2d(dimension_key(key, DIM_LENS), dtype))
    o_lens, d_lens = primary_rays(cam, i, j, w, h, sub, lens)
    thin_lens = cam.aperture_radius > 0
    return jnp.where(thin_lens, o_lens, o_pin), jnp.where(thin_lens, d_lens, d_pin), time


def pixel_estimates(integrator: Integrator, scene, pixels, seed, first, count, stratum, n_strata, grid, width,
                    height, params):
    """Mean and Σ(x − mean)² of samples first … first + count − 1 (count ≤ SAMPLES_PER_CALL) of each
    pixel (pixels: (N,) int32); sample first + k takes sub-pixel stratum `stratum` + k of the
    n_strata × n_strata grid (its centre where `grid`, else jittered in it).

    One while loop over a queue of the N·count samples (see the module docstring): each step takes
    every lane's path one vertex further; a lane whose path ended writes the sample's radiance to
    its pixel's slot of the sample buffer and takes the next sample of the queue. Welford's update
    then runs over each pixel's samples in sample order, so no value depends on the lane that traced it.
    """
    dtype = scene.camera.position.dtype
    n = pixels.shape[0]
    total = n * count  # the queue: item w is sample first + w // n of the pixel in slot w % n

    def cond(carry):
        return jnp.any(carry[0] < total)

    def body(carry):
        # all arithmetic happens in here, the camera rays included: the loop is one program whatever
        # surrounds it (a partitioned program fuses its prologue differently, see the module doc)
        item, pending, state, buffer, queued = carry
        working = item < total
        slot = jnp.where(working, item % n, 0)
        k = jnp.where(working, item // n, 0)
        pixel = pixels[slot]
        key = pixel_key(seed, pixel, first + k)
        o, d, time = camera_sample(scene, key, pixel, stratum + k, n_strata, grid, width, height, integrator.traits)
        fresh = integrator.begin(scene, o, d, time, params)
        state = jax.tree_util.tree_map(
            lambda a, b: jnp.where(pending.reshape(pending.shape + (1,) * (a.ndim - 1)), a, b), fresh, state)
        state = integrator.advance(scene, state, key, params)
        done = working & ~state.alive
        buffer = buffer.at[jnp.where(done, k, SAMPLES_PER_CALL), slot].set(state.radiance, mode="drop")
        # the i-th lane to finish takes queue item queued + i
        rank = jnp.cumsum(done, dtype=jnp.int32) - 1  # int32 in float64 mode too (sums promote)
        item = jnp.where(done, queued + rank, item)
        queued = queued + jnp.sum(done, dtype=jnp.int32)
        return item, done & (item < total), state, buffer, queued

    lanes = jnp.arange(n, dtype=jnp.int32)
    zeros = jnp.zeros((n, 3), dtype)
    idle = integrator.begin(scene, zeros, zeros, jnp.zeros((n,), dtype), params)
    buffer = jnp.zeros((SAMPLES_PER_CALL, n, 3), dtype)
    carry = (lanes, lanes < total, idle, buffer, jnp.int32(n))
    buffer = jax.lax.while_loop(cond, body, carry)[3]

    def welford(j, acc):
        # the j-th sample x updates mean += (x − mean)/j, m2 += (x − mean_old)(x − mean_new)
        mean, m2 = acc
        x = buffer[j]
        delta = x - mean
        new_mean = mean + delta / (j + 1).astype(dtype)
        return new_mean, m2 + delta * (x - new_mean)

    return jax.lax.fori_loop(0, count, welford, (zeros, zeros))


def pad_scene(scene, *, triangles=None, spheres=None, lights=None, emitters=None, materials=None):
    """The same scene with its arrays padded to the given counts by elements that change nothing
    (a degenerate triangle, a sphere of radius −1, a light of intensity 0, an emitter of pmf 0 past
    the cdf's end, an unused material): scenes padded to one shape share one compiled renderer.
    Brute-force scenes only (a BVH's triangle order is its own)."""
    from .intersection import BRUTE_FORCE_MAX_TRIANGLES

    def grow(x, n, fill=0):
        x = jnp.asarray(x)
        extra = n - x.shape[0]
        if extra < 0:
            raise ValueError(f"cannot pad {x.shape[0]} entries down to {n}")
        pad = jnp.full((extra,) + x.shape[1:], fill, x.dtype)
        return jnp.concatenate([x, pad]) if extra else x

    s = scene
    if triangles is not None:
        if triangles > BRUTE_FORCE_MAX_TRIANGLES or s.tri_v0.shape[0] > BRUTE_FORCE_MAX_TRIANGLES:
            raise ValueError("only brute-force scenes can be padded")
        s = s._replace(tri_v0=grow(s.tri_v0, triangles), tri_v1=grow(s.tri_v1, triangles),
                       tri_v2=grow(s.tri_v2, triangles), tri_material=grow(s.tri_material, triangles),
                       tri_velocity=grow(s.tri_velocity, triangles))
    if spheres is not None:
        s = s._replace(sphere_center=grow(s.sphere_center, spheres), sphere_radius=grow(s.sphere_radius, spheres, -1),
                       sphere_material=grow(s.sphere_material, spheres),
                       sphere_velocity=grow(s.sphere_velocity, spheres))
    if lights is not None:
        lt = s.lights
        s = s._replace(lights=lt._replace(position=grow(lt.position, lights), intensity=grow(lt.intensity, lights),
                                          inverse_square=grow(lt.inverse_square, lights)))
    if emitters is not None:
        em = s.emitters
        s = s._replace(emitters=em._replace(triangle=grow(em.triangle, emitters), area=grow(em.area, emitters),
                                            cdf=grow(em.cdf, emitters, 1), pmf=grow(em.pmf, emitters)))
    if materials is not None:
        s = s._replace(materials=jax.tree_util.tree_map(lambda x: grow(x, materials), s.materials))
    return s


def estimate(integrator, scene, pixels, *, seed, first, count, width, height, params, grid=False,
             lanes=LANES, progress=True, desc="render", local=False) -> Estimate:
    """Estimates of the given pixels from samples first … first + count − 1 (one pass of the
    sampler: strata 0 … count − 1): `pixel_estimates` of at most SAMPLES_PER_CALL samples per call,
    the calls pooled by `combine` in order; run over the local devices, `lanes` pixels per device and
    call (the last tile padded), and shared by the processes of a distributed run unless `local`
    (reference.execution.estimates)."""
    calls = [(first + k, min(SAMPLES_PER_CALL, count - k), k) for k in range(0, count, SAMPLES_PER_CALL)]
    common = (jnp.int32(max(1, math.isqrt(count))), jnp.bool_(grid), jnp.int32(width), jnp.int32(height), params)
    static = (describe(integrator.begin), describe(integrator.advance), integrator.traits)
    return estimates.estimate(pixel_estimates, integrator, static, scene, pixels, jnp.uint32(seed), calls, common,
                              lanes=int(lanes), progress=progress, desc=desc, local=local)


def boundary_pixels(est: Estimate, width, height):
    """Pixels (flat indices) whose mean differs from a 4-neighbour's, relatively by more than
    ADAPTIVE_CONTRAST and by more than ADAPTIVE_Z standard errors, in some channel."""
    mean = est.mean.reshape(height, width, 3)
    var = est.variance_of_mean().reshape(height, width, 3)
    floor = 1e-3 * max(float(np.mean(np.abs(mean))), 1e-30)  # near-black neighbours are not edges
    flag = np.zeros((height, width), bool)
    for axis in (0, 1):
        a = np.take(mean, range(0, mean.shape[axis] - 1), axis=axis)
        b = np.take(mean, range(1, mean.shape[axis]), axis=axis)
        va = np.take(var, range(0, var.shape[axis] - 1), axis=axis)
        vb = np.take(var, range(1, var.shape[axis]), axis=axis)
        diff = np.abs(a - b)
        level = 0.5 * (np.abs(a) + np.abs(b)) + floor
        edge = np.any((diff > ADAPTIVE_CONTRAST * level) & (diff > ADAPTIVE_Z * np.sqrt(va + vb)), axis=-1)
        if axis == 0:
            flag[:-1] |= edge
            flag[1:] |= edge
        else:
            flag[:, :-1] |= edge
            flag[:, 1:] |= edge
    return np.flatnonzero(flag)


def render_image(integrator, scene, *, spp, seed, width, height, sampler, params, lanes=LANES,
                 progress=True, desc="render"):
    """(rgb (H, W, 3) float32, variance of each pixel's mean (H, W, 3) float32 or None at 1 spp,
    samples per pixel of the first pass) by the named pixel sampler."""
    spp = int(DEFAULT_SPP if spp is None else spp)
    sampler = check_sampler(sampler, spp)
    if seed < 0 or seed >= 2 ** 32:
        raise SamplingError(f"seed must be in [0, 2³²), not {seed}")
    pixels = np.arange(width * height, dtype=np.int32)
    common = dict(seed=seed, width=width, height=height, params=params, lanes=lanes, progress=progress)
    est = estimate(integrator, scene, pixels, first=0, count=spp, grid=sampler == "grid", desc=desc, **common)
    if sampler == "adaptive":
        extra = boundary_pixels(est, width, height)
        more = estimate(integrator, scene, extra, first=spp, count=ADAPTIVE_EXTRA * spp,
                        desc=f"{desc} (adaptive)", **common)
        pooled = combine(Estimate(est.mean[extra], est.m2[extra], est.count[extra]), more)
        mean, m2, count = est.mean.copy(), est.m2.copy(), est.count.copy()
        mean[extra], m2[extra], count[extra] = pooled
        est = Estimate(mean, m2, count)
    rgb = finite_image(est.mean, height, width)
    variance = None
    if np.all(est.count > 1):
        variance = est.variance_of_mean().reshape(height, width, 3).astype(np.float32)
    return rgb, variance, spp
