"""The oracle. Importing it sets up XLA for the oracle where that can still be done (runtime.py)."""

from . import runtime

runtime.configure()
