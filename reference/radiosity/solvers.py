"""Solvers of B = E + ρ F B (all jit-compiled; each reports the relative residual
max |E + ρ F B − B| / max |B| of what it returns):

- `jacobi`: B ← E + ρ ⊙ (F B);
- `gauss_seidel`: the same, row by row, each row using the rows already updated in this sweep;
- `progressive_refinement`: Southwell iteration, shooting (Cohen, Chen, Wallace & Greenberg
  1988): the patch with the most unshot power ΔB_i A_i shoots it, ΔB_j += ρ_j F_ji ΔB_i for all j;
  for display the unshot radiosity is spread as the ambient term
  ambient = (Σ ΔB_j A_j / Σ A_j) / (1 − ρ̄), ρ̄ = Σ ρ_j A_j / Σ A_j, shown as B_i + ρ_i·ambient.

Colours are channels of B (RGB, or any number of spectral bands: every array is (P, C)).
"""

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

SOLVERS = ("jacobi", "gauss-seidel", "progressive")
DEFAULT_TOLERANCE = 1e-6


class SolveResult(NamedTuple):
    radiosity: jax.Array  # (P, C)
    residual: jax.Array  # () max |E + ρ F B − B| / max |B|
    iterations: jax.Array  # () sweeps (Jacobi, Gauss–Seidel) or shots (progressive)


@jax.jit
def residual(F, rho, E, B):
    """Relative residual of the radiosity equation: max |E + ρ ⊙ F B − B| / max |B|."""
    r = E + rho * (F @ B) - B
    return jnp.max(jnp.abs(r)) / jnp.maximum(jnp.max(jnp.abs(B)), jnp.finfo(B.dtype).tiny)


@partial(jax.jit, static_argnames=("max_iterations",))
def jacobi(F, rho, E, tol=DEFAULT_TOLERANCE, max_iterations=10000) -> SolveResult:
    """Jacobi iteration B ← E + ρ ⊙ (F B) from B = E, until the change is below tol × max |B|.

    Converges for ρ < 1 (ρ F is a contraction when rows sum to at most 1), error × max ρ per sweep.
    """

    def cond(state):
        _, k, change = state
        return (k < max_iterations) & (change > tol)

    def body(state):
        B, k, _ = state
        new = E + rho * (F @ B)
        change = jnp.max(jnp.abs(new - B)) / jnp.maximum(jnp.max(jnp.abs(new)), jnp.finfo(B.dtype).tiny)
        return new, k + 1, change

    B, k, _ = jax.lax.while_loop(cond, body, (E, jnp.int32(0), jnp.asarray(jnp.inf, E.dtype)))
    return SolveResult(B, residual(F, rho, E, B), k)


GAUSS_SEIDEL_BLOCK = 256  # rows of F read at once by a Gauss–Seidel sweep


@partial(jax.jit, static_argnames=("max_iterations",))
def gauss_seidel(F, rho, E, tol=DEFAULT_TOLERANCE, max_iterations=10000) -> SolveResult:
    """Gauss–Seidel: each sweep sets B_i = (E_i + ρ_i Σ_{j≠i} F_ij B_j) / (1 − ρ_i F_ii) in turn,
    using the B_j already updated in the sweep; stops when a sweep changes B by under tol × max |B|.

    A sweep takes GAUSS_SEIDEL_BLOCK rows at a time: one matrix product gives their sums over B as
    the block begins, and row i adds what the block's earlier rows changed, Σ_{j<i in the block}
    F_ij (B_j^new − B_j^old): the same sweep, in another order of summation (10× fewer passes over
    F than row by row)."""
    p = F.shape[0]
    t = GAUSS_SEIDEL_BLOCK
    size = -(-p // t) * t
    Fp = jnp.pad(F, ((0, size - p), (0, size - p)))  # padding rows: no emission, no reflection: B = 0
    rho_p = jnp.pad(rho, ((0, size - p), (0, 0)))
    E_p = jnp.pad(E, ((0, size - p), (0, 0)))
    diag = jnp.diagonal(Fp)

    def block(b, B):
        r0 = b * t
        rows = jax.lax.dynamic_slice_in_dim(Fp, r0, t)  # (t, size)
        inner = jax.lax.dynamic_slice_in_dim(rows, r0, t, axis=1)  # (t, t)
        start = rows @ B  # Σ_j F_ij B_j as the block begins
        old = jax.lax.dynamic_slice_in_dim(B, r0, t)
        e, r, d = (jax.lax.dynamic_slice_in_dim(a, r0, t) for a in (E_p, rho_p, diag))

        def row(i, new):
            gathered = start[i] + inner[i] @ (new - old) - d[i] * old[i]
            return new.at[i].set((e[i] + r[i] * gathered) / (1.0 - r[i] * d[i]))

        return jax.lax.dynamic_update_slice_in_dim(B, jax.lax.fori_loop(0, t, row, old), r0, 0)

    def cond(state):
        _, k, change = state
        return (k < max_iterations) & (change > tol)

    def body(state):
        B, k, _ = state
        new = jax.lax.fori_loop(0, size // t, block, B)
        change = jnp.max(jnp.abs(new - B)) / jnp.maximum(jnp.max(jnp.abs(new)), jnp.finfo(B.dtype).tiny)
        return new, k + 1, change

    B, k, _ = jax.lax.while_loop(cond, body, (E_p, jnp.int32(0), jnp.asarray(jnp.inf, E.dtype)))
    B = B[:p]
    return SolveResult(B, residual(F, rho, E, B), k)


class ShootingState(NamedTuple):
    radiosity: jax.Array  # (P, C) B
    unshot: jax.Array  # (P, C) ΔB
    shots: jax.Array  # ()


def _shoot(FT, rho, area, state: ShootingState) -> ShootingState:
    """One Southwell step: the patch with the most unshot power ΔB_i A_i shoots it to every j."""
    power = jnp.sum(state.unshot, axis=-1) * area
    i = jnp.argmax(power)
    shot = state.unshot[i]
    delta = rho * jax.lax.dynamic_index_in_dim(FT, i, keepdims=False)[:, None] * shot[None, :]  # ρ_j F_ji ΔB_i
    unshot = (state.unshot + delta).at[i].set(delta[i])
    return ShootingState(state.radiosity + delta, unshot, state.shots + 1)


def unshot_fraction(state: ShootingState, area):
    """Σ ΔB_j A_j / Σ B_j A_j: how much of the radiosity is still to be shot."""
    total = jnp.sum(state.radiosity * area[:, None])
    return jnp.sum(state.unshot * area[:, None]) / jnp.maximum(total, jnp.finfo(total.dtype).tiny)


def ambient_term(state: ShootingState, rho, area):
    """Cohen et al. 1988: ambient = (Σ ΔB_j A_j / Σ A_j) / (1 − ρ̄), ρ̄ the area-weighted mean ρ."""
    a = area[:, None]
    rho_mean = jnp.sum(rho * a, axis=0) / jnp.sum(area)
    unshot_mean = jnp.sum(state.unshot * a, axis=0) / jnp.sum(area)
    return unshot_mean / jnp.maximum(1.0 - rho_mean, 1e-6)


def displayed(state: ShootingState, rho, area):
    """B_i + ρ_i · ambient: the progressive solution as shown after each pass."""
    return state.radiosity + rho * ambient_term(state, rho, area)[None, :]


@partial(jax.jit, static_argnames=("max_shots",))
def progressive_refinement(F, rho, E, area, tol=DEFAULT_TOLERANCE, max_shots=1000000) -> SolveResult:
    """Southwell progressive refinement (shooting) from B = ΔB = E until the unshot fraction
    Σ ΔB A / Σ B A is below tol (module docstring); `iterations` counts the shots."""
    FT = F.T

    def cond(state):
        return (state.shots < max_shots) & (unshot_fraction(state, area) > tol)

    state = jax.lax.while_loop(cond, lambda s: _shoot(FT, rho, area, s), ShootingState(E, E, jnp.int32(0)))
    return SolveResult(state.radiosity, residual(F, rho, E, state.radiosity), state.shots)


@jax.jit
def shoot_pass(F, rho, area, state: ShootingState, shots):
    """`shots` Southwell steps from `state` (one pass of the lecture's "slow pictures")."""
    FT = F.T
    return jax.lax.fori_loop(0, shots, lambda _, s: _shoot(FT, rho, area, s), state)


def progressive_passes(F, rho, E, area, shots_per_pass):
    """Displayed radiosity (B + ρ·ambient) before any shot and after each pass, pass k making
    shots_per_pass[k] shots: a list of (P, C) NumPy arrays, and the final ShootingState."""
    F, rho, E, area = (jnp.asarray(a, jnp.float32) for a in (F, rho, E, area))
    state = ShootingState(E, E, jnp.int32(0))
    out = [np.asarray(displayed(state, rho, area))]
    for shots in shots_per_pass:
        state = shoot_pass(F, rho, area, state, jnp.int32(shots))
        out.append(np.asarray(displayed(state, rho, area)))
    return out, state


def solve(F, rho, E, area=None, solver="gauss-seidel", tol=DEFAULT_TOLERANCE, max_iterations=None) -> SolveResult:
    """Solve B = E + ρ F B by `solver` (one of SOLVERS); arrays (P, P), (P, C), (P, C), (P,)."""
    F = jnp.asarray(F)
    rho = jnp.asarray(rho, F.dtype)
    E = jnp.asarray(E, F.dtype)
    if solver == "jacobi":
        return jacobi(F, rho, E, tol, max_iterations or 10000)
    if solver == "gauss-seidel":
        return gauss_seidel(F, rho, E, tol, max_iterations or 10000)
    if solver == "progressive":
        area = jnp.asarray(np.ones(F.shape[0]) if area is None else area, F.dtype)
        return progressive_refinement(F, rho, E, area, tol, max_iterations or 200 * F.shape[0] + 1000)
    raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
