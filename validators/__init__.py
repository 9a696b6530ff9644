"""Validators a renderer's own test suite can import: statistical tests, their charts, property
checks of the geometry and optics functions, and the Hypothesis strategies behind them.

    from gi_oracle.validators import chi2_test, SphericalChart, compare_renders, check_implementation

- Samplers: `chi2_test` (a sampler against its pdf, over a chart: `SphericalChart`,
  `hemisphere_chart`, `PlanarChart`, `unit_square_chart`, `disk_chart`, `triangle_chart`),
  `t_test` (an estimator against a closed form), `directional_albedo`, `energy_conservation_test`,
  `reciprocity_test` (a BSDF), `sidak_alpha` (the multiple-test correction they all use).
- Images: `compare_renders` (two renders and their variances: per-pixel, block and pooled tests),
  and its parts `pixel_z_test`, `block_bias_test`, `pooled_bias_test`; `noise_ratio`.
- Power: `chi2_samples_needed` (samples to tell a pdf from a wrong one), `smallest_bias_caught`
  and `render_samples_needed` (the bias `compare_renders` catches, the spp a wanted bias needs).
- Geometry and optics: `check_implementation` (every law of the maths, on a module or a mapping
  of functions, e.g. `intersect_mesh`), `format_report` (its result in words) and `strategies`
  (the Hypothesis strategies it draws from).

The statistical tests need only NumPy and SciPy: importing them loads neither JAX nor the oracle;
`check_implementation` and the strategies are loaded on first use. The walk-through, with a
Mitsuba 3 example of each, is docs/renderer_authors.md.
"""

import importlib

from .image_tests import (BlockBiasTest, PixelZTest, PooledBiasTest, RenderComparison, VarianceWarning,
                          block_bias_test, compare_renders, noise_ratio, pixel_z_test, pooled_bias_test,
                          render_samples_needed, smallest_bias_caught)
from .statistics import (AlbedoEstimate, Chi2Result, EnergyResult, PlanarChart, ReciprocityResult,
                         SphericalChart, StatisticsInputError, TTestResult, chi2_samples_needed, chi2_test,
                         directional_albedo, disk_chart, energy_conservation_test, hemisphere_chart,
                         reciprocity_test, sidak_alpha, t_test, triangle_chart, uniform_numbers, unit_square_chart)

# loaded on first use: the property checks reach the oracle for their reports, the strategies need hypothesis
_FROM_CHECK = ("check_implementation", "CheckResult", "FunctionResult", "PropertyResult", "format_report")

__all__ = [
    # samplers and BSDFs
    "chi2_test", "Chi2Result", "chi2_samples_needed", "t_test", "TTestResult", "directional_albedo", "AlbedoEstimate",
    "energy_conservation_test", "EnergyResult", "reciprocity_test", "ReciprocityResult", "sidak_alpha",
    "uniform_numbers", "StatisticsInputError",
    # charts
    "SphericalChart", "hemisphere_chart", "PlanarChart", "unit_square_chart", "disk_chart", "triangle_chart",
    # images
    "compare_renders", "RenderComparison", "VarianceWarning", "pixel_z_test", "PixelZTest", "block_bias_test",
    "BlockBiasTest", "pooled_bias_test", "PooledBiasTest", "noise_ratio", "smallest_bias_caught",
    "render_samples_needed",
    # geometry and optics
    *_FROM_CHECK, "strategies",
]


def _strategies():
    return importlib.import_module(".strategies", __name__)


def public_strategies():
    """The names of the public strategies and meshes of `strategies` (what it lists in `__all__`,
    else every public name it defines itself)."""
    module = _strategies()
    names = getattr(module, "__all__", None)
    if names is None:
        names = [name for name, value in vars(module).items() if not name.startswith("_")
                 and getattr(value, "__module__", module.__name__) == module.__name__
                 and not isinstance(value, type(module))]
    return sorted(names)


def __getattr__(name):
    if name in _FROM_CHECK:
        return getattr(importlib.import_module(".check", __name__), name)
    if name == "strategies":
        return _strategies()
    if not name.startswith("_") and name in public_strategies():
        return getattr(_strategies(), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
