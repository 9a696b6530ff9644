"""The pytest plugin (validators/pytest_plugin.py): cheap to load, and its fixture judges any implementation."""

import os
import subprocess
import sys

import numpy as np
import pytest


def test_plugin_import_is_cheap():
    code = ("import sys, gi_oracle.validators.pytest_plugin; "
            "heavy = [m for m in ('jax', 'hypothesis') if m in sys.modules]; "
            "print(heavy); sys.exit(1 if heavy else 0)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr


def test_fixture_passes_a_correct_implementation(gi_oracle_check):
    def reflect(d, n):
        return d - 2.0 * np.dot(d, n) * n

    result = gi_oracle_check({"reflect": reflect}, max_examples=10)
    assert result.passed and result.functions["reflect"].passed


def test_fixture_fails_a_wrong_implementation(gi_oracle_check):
    def fresnel_dielectric(cos_i, n1, n2):
        return ((n1 - n2) / (n1 + n2)) ** 2  # Schlick's R0 at every angle

    with pytest.raises(pytest.fail.Exception) as failure:
        gi_oracle_check({"fresnel_dielectric": fresnel_dielectric}, max_examples=10)
    assert "45° from air into glass" in str(failure.value) and "counterexample" in str(failure.value)


def test_fixture_takes_a_module(gi_oracle_check):
    import importlib.util

    path = os.path.join(os.path.dirname(__file__), "students", "correct.py")
    spec = importlib.util.spec_from_file_location("plugin_correct", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = gi_oracle_check(module, functions=["intersect_sphere"], max_examples=10)
    assert list(result.functions) == ["intersect_sphere"]  # only what was asked for
    sphere = result.functions["intersect_sphere"]
    assert sphere.passed and sphere.present and sphere.score == sphere.max_score == 5
    assert all(p.passed and p.exercised >= 1 for p in sphere.properties)

    # the module's own function was called, not a stand-in: breaking it fails the fixture
    module.intersect_sphere = lambda o, d, c, r: None
    with pytest.raises(pytest.fail.Exception, match="intersect_sphere"):
        gi_oracle_check(module, functions=["intersect_sphere"], max_examples=10)


def test_fixture_judges_in_float32(gi_oracle_check):
    def reflect(d, n):  # a float32 renderer's reflection
        d32, n32 = d.astype(np.float32), n.astype(np.float32)
        return (d32 - np.float32(2) * np.dot(d32, n32) * n32).astype(np.float64)

    result = gi_oracle_check({"reflect": reflect}, max_examples=30, precision="float32")
    assert result.precision == "float32" and result.functions["reflect"].passed


def test_properties_fixture(gi_oracle_properties, gi_oracle_oracle):
    assert {p.function for p in gi_oracle_properties} == set(gi_oracle_oracle)
