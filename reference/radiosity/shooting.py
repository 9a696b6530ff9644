"""Progressive refinement without the matrix: each shot computes the column it needs.

Southwell shooting (Cohen, Chen, Wallace & Greenberg 1988) needs only F_ji for the one patch i
that shoots: ΔB_j += ρ_j F_ji ΔB_i for every receiver j. Here that column is computed when i
shoots, at the receivers (as Wallace, Elmquist & Haines 1989 evaluate form factors at the
receiving points, by rays to the source): F_ji = Σ_q w_jq F(x_jq → i), Lambert's contour formula
from j's order × order Gauss points to patch i clipped to the front of j — the same numbers as row j
of the matrix (`kernels.py`) — times the visibility of `rays` shadow rays between j and i
(`source_rays` when i emits), a row divided by the patch's exposed share as in `system.py`.
Nothing of size N² is ever held: memory is O(N) (10⁵ patches need a few hundred MB where the
matrix would need 40 GB), time O(N) per shot. The whole loop is one compiled `while_loop`.

The returned residual is the unshot fraction Σ ΔB A / Σ B A (the matrix's residual needs F).
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..intersection import occluded
from .kernels import FRONT_TOLERANCE, PatchArrays, _clip_quad, _extent, _lambert, patch_arrays
from .shadows import _patch_fields, _shadow_rays, occluder_scene
from .solvers import DEFAULT_TOLERANCE, ShootingState, SolveResult, unshot_fraction

RECEIVERS_PER_STEP = 4096  # receivers of one shot computed at a time


def _column(recv: PatchArrays, fields, shooter, front_tol, shadow, has_occluders, eps, key, rays):
    """F_ji (R,) for receivers `recv` (R) and the shooter's corners, normal, centroid and fields."""
    corners, normal, centroid, s_fields = shooter
    r = recv.corners.shape[0]
    clipped = _clip_quad(jnp.broadcast_to(corners, (r, 4, 3)), recv.normal, recv.centroid)  # (R, 5, 3)
    lam = _lambert(recv.points, recv.normal[:, None, :], clipped[:, None, :, :])  # (R, Q)
    height = jnp.sum((recv.points - centroid) * normal, axis=-1)
    F = jnp.sum(jnp.where((height > front_tol) & (lam > 0), lam, 0.0) * recv.weights, axis=-1)
    if not has_occluders:
        return F
    b = tuple(jnp.broadcast_to(x, (r,) + x.shape) for x in s_fields)
    o, d, t_max = _shadow_rays(fields, b, eps, key, rays)
    blocked = occluded(shadow, o, d, t_max).reshape(r, rays)
    return F * (1.0 - jnp.mean(blocked.astype(F.dtype), axis=1))


@partial(jax.jit, static_argnames=("has_occluders", "rays", "source_rays", "max_shots"))
def _shoot_loop(recv: PatchArrays, fields, rho, emission, area, scale, sources, shadow, eps, front_tol, key, tol,
                has_occluders, rays, source_rays, max_shots):
    n = recv.corners.shape[0]
    steps = n // RECEIVERS_PER_STEP

    def column(i, shots, count):
        shooter = (recv.corners[i], recv.normal[i], recv.centroid[i], tuple(x[i] for x in fields))
        k = jax.random.fold_in(key, shots)

        def step(s, out):
            part = jax.tree_util.tree_map(
                lambda a: jax.lax.dynamic_slice_in_dim(a, s * RECEIVERS_PER_STEP, RECEIVERS_PER_STEP), recv)
            f = tuple(jax.lax.dynamic_slice_in_dim(a, s * RECEIVERS_PER_STEP, RECEIVERS_PER_STEP) for a in fields)
            col = _column(part, f, shooter, front_tol, shadow, has_occluders, eps, jax.random.fold_in(k, s), count)
            return jax.lax.dynamic_update_slice_in_dim(out, col, s * RECEIVERS_PER_STEP, 0)

        return jax.lax.fori_loop(0, steps, step, jnp.zeros(n, rho.dtype)) * scale

    def cond(state):
        return (state.shots < max_shots) & (unshot_fraction(state, area) > tol)

    def body(state):
        power = jnp.sum(state.unshot, axis=-1) * area
        i = jnp.argmax(power)
        shot = state.unshot[i]
        F = jax.lax.cond(sources[i], lambda: column(i, state.shots, source_rays),
                         lambda: column(i, state.shots, rays))  # F_ji for all j
        delta = rho * F[:, None] * shot[None, :]
        unshot = (state.unshot + delta).at[i].set(delta[i])
        return ShootingState(state.radiosity + delta, unshot, state.shots + 1)

    state = jax.lax.while_loop(cond, body, ShootingState(emission, emission, jnp.int32(0)))
    return SolveResult(state.radiosity, unshot_fraction(state, area), state.shots)


def shoot_without_matrix(system, scene, *, tol=DEFAULT_TOLERANCE, max_shots=None, order=2, rays=1, source_rays=16,
                         seed=0, dtype=jnp.float32) -> SolveResult:
    """Progressive refinement of a RadiositySystem built without its matrix (`build_system(...,
    matrix=False)`), until the unshot fraction is below tol or after max_shots shots (default
    200·P + 1000, as `solve`)."""
    mesh = system.mesh
    p = mesh.num_patches
    recv = patch_arrays(mesh, order, dtype, pad_to=RECEIVERS_PER_STEP)
    pad = recv.corners.shape[0] - p

    def padded(a, fill=0.0):
        a = np.asarray(a)
        return jnp.asarray(np.concatenate([a, np.full((pad,) + a.shape[1:], fill, a.dtype)]))

    exposed = system.exposed
    scale = np.where((exposed > 0) & (exposed < 1), 1.0 / np.where(exposed > 0, exposed, 1.0), 1.0)
    shadow, has_occluders = occluder_scene(scene, dtype)
    extent = _extent(mesh)
    # padding patches have no area and no emission: they never shoot, and they receive nothing
    result = _shoot_loop(recv, _patch_fields(recv), padded(system.reflectance).astype(dtype),
                         padded(system.emission).astype(dtype), padded(system.area).astype(dtype),
                         padded(scale).astype(dtype), padded(system.sources, False), shadow,
                         jnp.asarray(scene.epsilon, dtype), jnp.asarray(FRONT_TOLERANCE * extent, dtype),
                         jax.random.PRNGKey(seed), jnp.asarray(tol, dtype), has_occluders, rays, source_rays,
                         int(max_shots or 200 * p + 1000))
    return SolveResult(result.radiosity[:p], result.residual, result.iterations)
