"""Monte Carlo sampling: warps from the unit square to directions, points and sub-pixel offsets.

Every sampler is a warp of u ∈ [0,1)² (last axis of size 2) and comes with its pdf, in the measure
named in its docstring (solid angle for directions, area for points). All functions are pure JAX,
work on the last axis and broadcast over any batch shape, so they can be jitted and vmapped as they
are; the floating-point type follows u's.

Random numbers come from `jax.random` keys derived from (seed, pixel, sample, dimension) alone
(`pixel_key`, `dimension_key`), never from a key threaded through the batch, so an image is the same
whatever the batching, the tiling or the number of devices.

Sources: Pharr, Jakob & Humphreys, *Physically Based Rendering* (pbrt), 4th ed., ch. A.5 and 13;
Shirley & Chiu, "A low distortion map between disk and square", JGT 1997; Duff et al.,
"Building an orthonormal basis, revisited", JCGT 2017; Lafortune & Willems, "Using the modified
Phong reflectance model for physically based rendering", 1994.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .optics import dot, normalize

PRNG_IMPL = "threefry2x32"  # pinned: the default impl is a config flag, and images must not depend on it


# --- frames -----------------------------------------------------------------------------------

def orthonormal_basis(n):
    """Two unit vectors (t, b) with (t, b, n) a right-handed orthonormal frame, for unit n.

    Duff et al. 2017, listing 3: s = sign(n_z), a = −1/(s + n_z), c = n_x n_y a,
    t = (1 + s n_x² a, s c, −s n_x), b = (c, s + n_y² a, −n_y). Branch-free and exact at n = ±z
    (Frisvad's 2012 version loses all precision near n = −z).
    """
    n = jnp.asarray(n)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    s = jnp.where(z >= 0, 1.0, -1.0).astype(n.dtype)
    a = -1.0 / (s + z)
    c = x * y * a
    t = jnp.stack([1.0 + s * x * x * a, s * c, -s * x], axis=-1)
    b = jnp.stack([c, s + y * y * a, -y], axis=-1)
    return t, b


def to_world(local, n):
    """A vector given in the frame (t, b, n) of `orthonormal_basis(n)`: x·t + y·b + z·n."""
    t, b = orthonormal_basis(n)
    return local[..., 0:1] * t + local[..., 1:2] * b + local[..., 2:3] * n


def _spherical_direction(cos_theta, phi):
    sin_theta = jnp.sqrt(jnp.clip(1.0 - cos_theta * cos_theta, 0.0, 1.0))
    return jnp.stack([sin_theta * jnp.cos(phi), sin_theta * jnp.sin(phi), cos_theta], axis=-1)


# --- directions -------------------------------------------------------------------------------

def square_to_uniform_sphere(u):
    """Uniform direction on the unit sphere: cos θ = 1 − 2u₀, φ = 2π u₁. pdf 1/(4π) per steradian."""
    return _spherical_direction(1.0 - 2.0 * u[..., 0], 2.0 * jnp.pi * u[..., 1])


def uniform_sphere_pdf(w):
    """pdf of `square_to_uniform_sphere`: 1/(4π) per steradian."""
    w = jnp.asarray(w)
    return jnp.full(w.shape[:-1], 1.0 / (4.0 * jnp.pi), w.dtype)


def square_to_uniform_hemisphere(u):
    """Uniform direction on the hemisphere around +z: cos θ = u₀, φ = 2π u₁. pdf 1/(2π) per sr."""
    return _spherical_direction(u[..., 0], 2.0 * jnp.pi * u[..., 1])


def uniform_hemisphere_pdf(w, n=None):
    """pdf of the uniform hemisphere around n (default +z): 1/(2π) where n·w ≥ 0, else 0."""
    w = jnp.asarray(w)
    cos_theta = w[..., 2] if n is None else dot(w, n)[..., 0]
    return jnp.where(cos_theta >= 0, 1.0 / (2.0 * jnp.pi), 0.0).astype(w.dtype)


def sample_uniform_hemisphere(u, n):
    """Uniform direction on the hemisphere around unit n, and its pdf 1/(2π) per steradian."""
    w = to_world(square_to_uniform_hemisphere(u), n)
    return w, jnp.full(w.shape[:-1], 1.0 / (2.0 * jnp.pi), w.dtype)


def square_to_cosine_hemisphere(u):
    """Cosine-weighted direction around +z by Malley's method: a uniform point on the unit disk
    (concentric map) lifted to the hemisphere, z = √(1 − x² − y²). pdf cos θ / π per steradian."""
    d = square_to_concentric_disk(u)
    z = jnp.sqrt(jnp.clip(1.0 - jnp.sum(d * d, axis=-1), 0.0, 1.0))
    return jnp.concatenate([d, z[..., None]], axis=-1)


def cosine_hemisphere_pdf(w, n=None):
    """pdf of the cosine-weighted hemisphere around n (default +z): max(0, n·w)/π per steradian."""
    cos_theta = w[..., 2] if n is None else dot(w, n)[..., 0]
    return jnp.maximum(cos_theta, 0.0) / jnp.pi


def sample_cosine_hemisphere(u, n):
    """Cosine-weighted direction around unit n (Malley's method), and its pdf (n·w)/π per sr."""
    local = square_to_cosine_hemisphere(u)
    return to_world(local, n), local[..., 2] / jnp.pi


def square_to_phong_lobe(u, exponent):
    """Direction around +z with density ∝ cos^n θ (Lafortune & Willems 1994):
    cos θ = u₀^(1/(n+1)), φ = 2π u₁. pdf (n+1)/(2π) cos^n θ per steradian."""
    u = jnp.asarray(u)
    cos_theta = jnp.power(u[..., 0], 1.0 / (jnp.asarray(exponent, u.dtype) + 1.0))
    return _spherical_direction(cos_theta, 2.0 * jnp.pi * u[..., 1])


def phong_lobe_pdf(w, axis, exponent):
    """pdf of the Phong lobe around unit `axis`: (n+1)/(2π) max(0, axis·w)^n per steradian."""
    w = jnp.asarray(w)
    cos_theta = jnp.maximum(dot(w, axis)[..., 0], 0.0)
    exponent = jnp.asarray(exponent, w.dtype)
    return (exponent + 1.0) / (2.0 * jnp.pi) * jnp.power(cos_theta, exponent)


def sample_phong_lobe(u, axis, exponent):
    """Direction in the cos^n lobe around unit `axis` (for glossy reflection around the mirror
    direction, translucency around the refracted one), and its pdf (n+1)/(2π) cos^n θ per sr.
    A direction below the surface is the caller's to reject."""
    u = jnp.asarray(u)
    local = square_to_phong_lobe(u, exponent)
    exponent = jnp.asarray(exponent, u.dtype)
    pdf = (exponent + 1.0) / (2.0 * jnp.pi) * jnp.power(local[..., 2], exponent)
    return to_world(local, axis), pdf


# --- points -----------------------------------------------------------------------------------

def square_to_concentric_disk(u):
    """Uniform point on the unit disk by Shirley & Chiu's concentric map (low distortion, keeps
    strata): a = 2u₀ − 1, b = 2u₁ − 1; |a| > |b|: r = a, φ = (π/4)(b/a); else r = b,
    φ = π/2 − (π/4)(a/b). pdf 1/π per unit area."""
    a = 2.0 * u[..., 0] - 1.0
    b = 2.0 * u[..., 1] - 1.0
    first = jnp.abs(a) > jnp.abs(b)
    r = jnp.where(first, a, b)
    safe_a = jnp.where(a == 0, 1.0, a)
    safe_b = jnp.where(b == 0, 1.0, b)
    phi = jnp.where(first, (jnp.pi / 4) * (b / safe_a), jnp.pi / 2 - (jnp.pi / 4) * (a / safe_b))
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi)], axis=-1)


def sample_disk(u, radius=1.0):
    """Uniform point on the disk of `radius` about the origin (thin lens), and its pdf 1/(π r²)."""
    u = jnp.asarray(u)
    radius = jnp.asarray(radius, u.dtype)
    p = square_to_concentric_disk(u) * radius[..., None]
    return p, jnp.broadcast_to(1.0 / (jnp.pi * radius * radius), p.shape[:-1])


def square_to_triangle(u):
    """Barycentrics (b₀, b₁, b₂) uniform in area by the square-root warp (pbrt 3rd ed. §13.6.5;
    Osada et al. 2002): b₀ = 1 − √u₀, b₁ = u₁ √u₀, b₂ = 1 − b₀ − b₁."""
    su = jnp.sqrt(u[..., 0])
    b0 = 1.0 - su
    b1 = u[..., 1] * su
    return jnp.stack([b0, b1, 1.0 - b0 - b1], axis=-1)


def triangle_area(v0, v1, v2):
    """Area ½ |(v1 − v0) × (v2 − v0)|."""
    c = jnp.cross(v1 - v0, v2 - v0)
    return 0.5 * jnp.sqrt(dot(c, c))[..., 0]


def sample_triangle(u, v0, v1, v2):
    """Uniform point on the triangle (v0, v1, v2), and its pdf 1/A per unit area."""
    b = square_to_triangle(u)
    p = b[..., 0:1] * v0 + b[..., 1:2] * v1 + b[..., 2:3] * v2
    return p, jnp.broadcast_to(1.0 / triangle_area(v0, v1, v2), p.shape[:-1])


def sample_parallelogram(u, corner, edge1, edge2):
    """Uniform point corner + u₀·edge1 + u₁·edge2 on a parallelogram, and its pdf 1/|edge1 × edge2|."""
    p = corner + u[..., 0:1] * edge1 + u[..., 1:2] * edge2
    c = jnp.cross(edge1, edge2)
    return p, jnp.broadcast_to(1.0 / jnp.sqrt(dot(c, c))[..., 0], p.shape[:-1])


def sample_quad(u, v0, v1, v2, v3):
    """Uniform point on the planar quad v0 v1 v2 v3, split as the scenes split it into the
    triangles (v0, v1, v2) and (v0, v2, v3); pdf 1/(A₁ + A₂) per unit area.

    The triangle is chosen with probability ∝ its area by u₀, which is then rescaled to [0,1)
    within the chosen range, so strata of u survive the choice.
    """
    a1 = triangle_area(v0, v1, v2)
    a2 = triangle_area(v0, v2, v3)
    p1 = a1 / (a1 + a2)
    first = u[..., 0] < p1
    u0 = jnp.where(first, u[..., 0] / p1, (u[..., 0] - p1) / (1.0 - p1))
    u0 = jnp.clip(u0, 0.0, 1.0)
    b = square_to_triangle(jnp.stack([u0, u[..., 1]], axis=-1))
    first = first[..., None]
    p = (b[..., 0:1] * v0 + b[..., 1:2] * jnp.where(first, v1, v2)
         + b[..., 2:3] * jnp.where(first, v2, v3))
    return p, jnp.broadcast_to(1.0 / (a1 + a2), p.shape[:-1])


# --- area lights ------------------------------------------------------------------------------

class LightSample(NamedTuple):
    """A point y on an area light seen from x, as the point light docs/methods.md makes of it."""
    position: jax.Array   # y, (..., 3)
    direction: jax.Array  # L = (y − x)/|y − x|, unit, from the surface to the light, (..., 3)
    distance: jax.Array   # d = |y − x|, (...)
    intensity: jax.Array  # I = Le·A·max(0, n_y·(−L)), (..., channels); divide by d² to shade


def area_light_as_point_light(x, y, n_y, emission, area):
    """A sample y (normal n_y, front side only) on a light of radiance Le and area A, seen from x,
    as a point light of intensity I = Le·A·max(0, n_y·(−L)) with inverse-square falloff
    (docs/methods.md, `distribution`).

    With y uniform in area (pdf 1/A) the estimate I·max(0, n_x·L)/d² of the irradiance at x is
    unbiased: its mean is ∫ Le cos θ_x cos θ_y / d² dA_y (the area form of the rendering equation).
    """
    to_light = y - x
    distance = jnp.sqrt(dot(to_light, to_light))
    direction = to_light / jnp.where(distance > 0, distance, 1.0)
    cos_light = jnp.maximum(-dot(n_y, direction), 0.0)
    intensity = jnp.asarray(emission) * (jnp.asarray(area)[..., None] * cos_light)
    return LightSample(y, direction, distance[..., 0], intensity)


def sample_triangle_light(u, x, v0, v1, v2, emission):
    """A uniform point on the emitting triangle (v0, v1, v2), front side (v1−v0)×(v2−v0), seen from
    x, as `area_light_as_point_light` makes it."""
    y, pdf = sample_triangle(u, v0, v1, v2)
    n_y = normalize(jnp.cross(v1 - v0, v2 - v0))
    return area_light_as_point_light(x, y, n_y, emission, 1.0 / pdf)


# --- pixel sub-samples ------------------------------------------------------------------------

def grid_offsets(n, dtype=jnp.float32):
    """Centres of the n×n sub-pixel grid, ((i + ½)/n, (j + ½)/n), as an (n², 2) array of offsets in
    [0,1)², row-major from the top-left; n = 1 is the pixel centre (docs/conventions.md)."""
    return grid_offset(jnp.arange(n * n), n, dtype)


def grid_offset(sample_index, n, dtype=jnp.float32):
    """The sub-pixel offset of sample `sample_index` on the n×n grid of centres."""
    s = jnp.asarray(sample_index)
    inverse = 1 / jnp.asarray(n, dtype)  # a product, not a quotient: see jittered_offset
    return jnp.stack([(s % n + 0.5) * inverse, (s // n + 0.5) * inverse], axis=-1).astype(dtype)


def jittered_offset(u, sample_index, n):
    """Jittered stratified sub-pixel offset: sample s in stratum (s mod n, ⌊s/n⌋ mod n) of the n×n
    grid, moved within it by u: ((s mod n + u₀)/n, (⌊s/n⌋ mod n + u₁)/n). Uniform over the pixel
    for each s (pdf 1 per pixel area), and n² consecutive samples cover every stratum once."""
    u = jnp.asarray(u)
    s = jnp.asarray(sample_index)[..., None]
    cell = jnp.concatenate([s % n, (s // n) % n], axis=-1).astype(u.dtype)
    # times 1/n, not over n: XLA turned the quotient by a traced n into this product in one compiled
    # program and not in another (one device's jit against the devices' pmap: the images differed)
    inverse = 1 / jnp.asarray(n, u.dtype)
    # stay inside [0, 1): (n−1 + u)/n can round up to 1 in float32
    return jnp.minimum((cell + u) * inverse, jnp.asarray(1.0, u.dtype) - jnp.finfo(u.dtype).epsneg)


# --- keys -------------------------------------------------------------------------------------

def pick_from_cdf(cdf, u):
    """The entry each u ∈ [0, 1) selects from a cumulative distribution (E,): the first k with
    cdf[k] > u (searchsorted, side right), clipped to the last entry. Short tables are compared
    whole (one dense kernel, E ≤ CDF_COMPARE_ALL); longer ones by JAX's binary search."""
    method = "compare_all" if cdf.shape[0] <= CDF_COMPARE_ALL else "scan"
    return jnp.clip(jnp.searchsorted(cdf, u, side="right", method=method), 0, cdf.shape[0] - 1)


CDF_COMPARE_ALL = 64


def threefry2x32(k0, k1, x0, x1):
    """Threefry-2x32 with 20 rounds (Salmon et al. 2011), the block function of `jax.random`'s
    threefry2x32 keys, on uint32 arrays that broadcast: (y0, y1).

    Written out round by round in plain integer operations: the same numbers as
    `jax.random` (tests/test_sampling.py checks keys, fold_in and uniform against it), but one fused
    kernel where JAX's CPU lowering rolls the rounds into a while loop of five iterations, several
    small kernels each, per call."""
    return _threefry_rounds(*(jnp.asarray(a, jnp.uint32) for a in (k0, k1, x0, x1)), jnp.uint32)


def _threefry_rounds(k0, k1, x0, x1, u32):
    ks = (k0, k1, k0 ^ k1 ^ u32(0x1BD11BDA))
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _THREEFRY_ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = ((x1 << u32(r)) | (x1 >> u32(32 - r))) ^ x0
        x0, x1 = x0 + ks[(i + 1) % 3], x1 + ks[(i + 2) % 3] + u32(i + 1)
    return x0, x1


_THREEFRY_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def _fold_in(words, data):
    """jax.random.fold_in on key data (..., 2): threefry of the key over the counter (0, data)."""
    y0, y1 = threefry2x32(words[..., 0], words[..., 1], jnp.zeros_like(data), data)
    return jnp.stack([y0, y1], axis=-1)


def host_fold_in(key, data):
    """jax.random.fold_in(key, d) for each d of `data`, in NumPy on the host: (len(data), 2) uint32
    key data. `key` is raw key data (2,) uint32 (jax.random.PRNGKey's). No compiled program: a
    count of keys would compile a program of its own."""
    words = np.asarray(key, np.uint32).reshape(2)
    data = np.asarray(data, np.uint32).reshape(-1)
    with np.errstate(over="ignore"):
        y0, y1 = _threefry_rounds(np.full_like(data, words[0]), np.full_like(data, words[1]), np.zeros_like(data),
                                  data, np.uint32)
    return np.stack([y0, y1], axis=-1)


def host_prng_key(seed):
    """jax.random.PRNGKey(seed)'s data for a seed in [0, 2⁶⁴), made on the host: its high and low words."""
    if not 0 <= int(seed) < 2 ** 64:
        raise ValueError(f"seed must be in [0, 2⁶⁴), not {seed}")
    return np.array([int(seed) >> 32, int(seed) & 0xFFFFFFFF], np.uint32)


def _key_words(key):
    return jax.random.key_data(key).astype(jnp.uint32)


def _wrap(words):
    # the barrier keeps the words computed once: XLA would otherwise copy the rounds into every
    # kernel that reads the key
    return jax.random.wrap_key_data(jax.lax.optimization_barrier(words), impl=PRNG_IMPL)


def pixel_key(seed, pixel_index, sample_index):
    """The `jax.random` key of one sample of one pixel: fold_in(fold_in(key(seed), pixel), sample).

    A pure function of its three integers (seed and indices in [0, 2³²)), so any batching, tiling or
    sharding of the image draws the same numbers. It broadcasts over arrays of indices.
    """
    seed, pixel_index, sample_index = jnp.broadcast_arrays(
        jnp.asarray(seed, jnp.uint32), jnp.asarray(pixel_index, jnp.uint32),
        jnp.asarray(sample_index, jnp.uint32))
    words = jnp.stack([jnp.zeros_like(seed), seed], axis=-1)  # key(seed): threefry's seed words (0, seed)
    return _wrap(_fold_in(_fold_in(words, pixel_index), sample_index))


def dimension_key(key, dimension):
    """The key of one decision along a sample's path (lens, time, light, bounce k, …):
    fold_in(key, dimension), so adding a decision never shifts the numbers of another."""
    words = _key_words(key)
    return _wrap(_fold_in(words, jnp.broadcast_to(jnp.asarray(dimension, jnp.uint32), words.shape[:-1])))


def uniform_2d(key, dtype=jnp.float32):
    """u ∈ [0,1)² from a key (or an array of keys), shape key.shape + (2,): jax.random.uniform(key,
    (2,), dtype) as JAX draws it by default (threefry_partitionable): number j from the block of
    counter (0, j), its two words xor-ed (32 bits) or joined (64), the mantissa filled from the top."""
    words = _key_words(key)
    zero = jnp.zeros(words.shape[:-1], jnp.uint32)
    blocks = [threefry2x32(words[..., 0], words[..., 1], zero, zero + jnp.uint32(j)) for j in range(2)]
    if jnp.dtype(dtype) == jnp.float64:
        bits = jnp.stack([(y0.astype(jnp.uint64) << 32) | y1.astype(jnp.uint64) for y0, y1 in blocks], -1)
        one = jax.lax.bitcast_convert_type((bits >> 12) | jnp.uint64(0x3FF0000000000000), jnp.float64)
    else:
        bits = jnp.stack([y0 ^ y1 for y0, y1 in blocks], -1)
        one = jax.lax.bitcast_convert_type((bits >> 9) | jnp.uint32(0x3F800000), jnp.float32)
    return (one - 1.0).astype(dtype)
