"""What every rendering method shares: the result type, precision, the finite check.

A leaf of `reference/`: it imports no method, so `render` (the dispatcher) and the methods
(`whitted`, `distribution`, `path`, `radiosity`) can all import it at the top without a cycle.

Precision is per call, never a process-wide switch: `precision_scope("float64")` turns on JAX's
64-bit mode for the code inside it only (`jax.enable_x64`, thread-local), so a float64 render does
not leave later float32 work in the same process running in float64.
"""

import contextlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

PRECISIONS = ("float32", "float64")


class RenderResult(NamedTuple):
    rgb: np.ndarray  # (H, W, 3) float32 linear radiance
    variance: np.ndarray | None  # (H, W, 3) variance of the pixel estimate (Monte Carlo methods)
    method: str
    spp: int


def is_float64(precision) -> bool:
    return precision in ("float64", jnp.float64, np.float64) or np.dtype(precision) == np.float64


def dtype_of(precision):
    """The JAX dtype for a precision name; float64 needs `precision_scope` around its use."""
    return jnp.float64 if is_float64(precision) else jnp.float32


@contextlib.contextmanager
def precision_scope(precision):
    """JAX's 64-bit mode on for `float64` inside the block only (a no-op for float32)."""
    if is_float64(precision) and not jax.config.jax_enable_x64:
        with jax.enable_x64(True):
            yield
    else:
        yield


def finite_image(rgb, height=None, width=None):
    """rgb as float32 (H, W, 3); a NaN or inf here is a bug, made visible rather than hidden."""
    img = np.asarray(rgb, np.float32)
    if height is not None:
        img = img.reshape(height, width, 3)
    if not np.all(np.isfinite(img)):
        raise FloatingPointError(f"{np.count_nonzero(~np.isfinite(img))} non-finite pixel values")
    return img
