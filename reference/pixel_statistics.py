"""A pixel's sample statistics: the mean and the sum of squared deviations, pooled across passes."""

from typing import NamedTuple

import numpy as np


class Estimate(NamedTuple):
    """Per-pixel sample statistics (flattened pixels, float64 on the host)."""

    mean: np.ndarray  # (P, 3)
    m2: np.ndarray  # (P, 3) Σ (x − mean)²
    count: np.ndarray  # (P,) samples per pixel

    def variance_of_mean(self):
        """Sample variance / n: the variance of the pixel estimate (0 where n = 1)."""
        n = self.count[:, None].astype(np.float64)
        return np.where(n > 1, self.m2 / np.maximum(n * (n - 1), 1), 0.0)


def combine(a: Estimate, b: Estimate) -> Estimate:
    """Pooled statistics of two sets of samples of the same pixels (Chan, Golub & LeVeque 1979)."""
    n_a, n_b = a.count[:, None].astype(np.float64), b.count[:, None].astype(np.float64)
    n = n_a + n_b
    delta = b.mean - a.mean
    mean = a.mean + delta * n_b / n
    m2 = a.m2 + b.m2 + delta * delta * n_a * n_b / n
    return Estimate(mean, m2, a.count + b.count)
