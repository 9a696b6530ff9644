"""pytest plugin: reuse gi-oracle's property suites in any renderer project's tests.

Loaded by pytest in every run (entry point `pytest11`), so importing it must stay cheap: it imports
pytest only; hypothesis, numpy and JAX are imported when a fixture is first used.

    def test_my_optics(gi_oracle_check):
        import my_renderer.optics as optics
        gi_oracle_check(optics, functions=["reflect", "refract"])

See docs/pytest_plugin.md.
"""

import pytest


def pytest_addoption(parser):
    group = parser.getgroup("gi-oracle", "gi-oracle property checks")
    group.addoption("--gi-oracle-max-examples", type=int, default=None,
                    help="examples per property for the gi_oracle_check fixture (default 100)")
    group.addoption("--gi-oracle-seed", type=int, default=None,
                    help="seed of the gi_oracle_check fixture's examples (default 0)")
    group.addoption("--gi-oracle-precision", choices=("float64", "float32"), default=None,
                    help="precision the gi_oracle_check fixture judges in (default float64)")
    group.addoption("--gi-oracle-strict", action="store_true", default=False,
                    help="the robustness laws (watertight edges and vertices) count as failures too")


@pytest.fixture
def gi_oracle_check(request):
    """check(impl, functions=None, max_examples=None, seed=None, precision=None, strict=None) -> CheckResult;
    fails the test when a function fails or is not tested.

    `impl` is a module, an object with attributes or a dict of callables with the signatures of
    docs/student_functions.md (reflect, refract, intersect_sphere, intersect_triangle, shade_phong,
    fresnel_dielectric, intersect_mesh); whatever it defines is checked in this process.
    precision "float32" rounds the inputs to float32 and judges with float32's tolerances; strict
    makes the robustness laws (watertightness through exact edges and vertices) count.
    """
    config_examples = request.config.getoption("--gi-oracle-max-examples")
    config_seed = request.config.getoption("--gi-oracle-seed")
    config_precision = request.config.getoption("--gi-oracle-precision")
    config_strict = request.config.getoption("--gi-oracle-strict")

    def check(impl, functions=None, max_examples=None, seed=None, precision=None, strict=None):
        from . import check as _check

        examples = max_examples if max_examples is not None else (config_examples or 100)
        chosen_seed = seed if seed is not None else (config_seed if config_seed is not None else 0)
        result = _check.check_implementation(impl, functions=functions, max_examples=examples,
                                             seed=chosen_seed, require=functions is not None,
                                             precision=precision or config_precision or "float64",
                                             strict=config_strict if strict is None else strict)
        if not result.passed:
            pytest.fail(_check.format_report(result, only_failures=True), pytrace=False)
        return result

    return check


@pytest.fixture
def gi_oracle_oracle():
    """The reference implementation (JAX, float64) as a dict of the student functions (docs/student_functions.md) callables."""
    from .oracle import oracle_implementation

    return oracle_implementation()


@pytest.fixture
def gi_oracle_properties():
    """The laws: a list of `Property` (function, name, statement, strategy, check, examples, tier)."""
    from .properties import PROPERTIES

    return PROPERTIES
