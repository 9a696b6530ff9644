"""A submission that does not even import."""
import numpy as np

def reflect(d, n)
    return d - 2 * np.dot(d, n) * n
