"""A module whose reflect raises at (near) normal incidence: a special case left unhandled."""
import numpy as np


def reflect(d, n):
    if abs(np.dot(d, n)) > 0.999999:
        raise ValueError("normal incidence is not handled yet")
    return d - 2.0 * np.dot(d, n) * n
