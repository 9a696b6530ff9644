"""Planted bug: reflect with +2(d·n)n (the sign of the normal term flipped)."""
import numpy as np


def reflect(d, n):
    return d + 2.0 * np.dot(d, n) * n
