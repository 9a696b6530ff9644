"""gi-oracle: a verified reference implementation and benchmark suite for global illumination."""

__version__ = "0.1.0"
