"""What check_implementation and the statistical tests hand back: "k of N" over the examples asked
for (or why fewer ran), a dict reports only the functions it gives, numbers rounded for people
(full precision in the JSON), and the power helpers' closed forms against a Monte Carlo check."""

import importlib.util
import os

import numpy as np
import pytest

from gi_oracle.validators import (compare_renders, format_report, pooled_bias_test, render_samples_needed,
                                  smallest_bias_caught)
from gi_oracle.validators import check

STUDENTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students")


def load(name):
    spec = importlib.util.spec_from_file_location(f"results_{name[:-3]}", os.path.join(STUDENTS, name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_dict_reports_only_the_functions_it_gives():
    correct = load("correct.py")
    result = check.check_implementation({"reflect": correct.reflect}, max_examples=10, seed=0)
    assert list(result.functions) == ["reflect"] and result.passed
    assert "not defined" not in format_report(result)
    # a module still lists the course's functions it lacks
    module = check.check_implementation(load("mesh_correct.py"), max_examples=5, seed=0)
    assert "reflect" in module.functions and module.functions["reflect"].passed is None


def test_a_rate_batch_cut_short_says_why():
    leaky = load("mesh_leaky.py")
    result = check.check_implementation({"intersect_mesh": leaky.intersect_mesh}, max_examples=100, seed=0,
                                        rate_seconds=0.0)
    leak = next(p for p in result.functions["intersect_mesh"].properties if p.name == "no leaks through a closed mesh")
    assert leak.status == "failed" and leak.rate_examples < 100
    assert leak.rate_note == "the rate batch stopped after its 0 s"
    assert f"1 of {leak.rate_examples} examples violate ({leak.rate_note})" in format_report(result)
    laws = result.to_json()["functions"]["intersect_mesh"]["properties"]
    assert next(law for law in laws if law["name"] == leak.name)["rate_note"] == leak.rate_note


def test_significance_levels_print_rounded():
    rng = np.random.default_rng(0)
    reference = np.ones((16, 16, 3))
    image = reference + 0.01 * rng.standard_normal(reference.shape)
    result = compare_renders(image, reference, np.full(reference.shape, 1e-4), warn=False)
    for text in (result.message, result.pixel.message, result.block.message, result.pooled.message):
        assert "0.00334450658" not in text, text  # α₃ = 0.0033445065874036367 in full
    assert "0.003345 per test" in result.message
    assert result.pooled.alpha == pytest.approx(1 - 0.99 ** (1 / 3), rel=1e-12)  # full precision kept


def test_smallest_bias_caught_is_caught_nine_times_in_ten():
    # Monte Carlo over images with Gaussian noise: at the predicted bias the pooled test rejects ~90 %
    rng = np.random.default_rng(1)
    reference, var = np.full((32, 32, 3), 2.0), np.full((32, 32, 3), 0.05 ** 2)
    b = smallest_bias_caught(reference, var, local_variance=False)
    assert np.allclose(b, b[0])
    rejected = 0
    trials = 400
    for _ in range(trials):
        image = reference * (1 + b[0]) + 0.05 * rng.standard_normal(reference.shape)
        pooled = pooled_bias_test(image, reference, var, alpha=1 - 0.99 ** (1 / 3))
        rejected += pooled.p_value[0] <= pooled.alpha_channel  # per channel, as the helper says
    assert 0.85 <= rejected / trials <= 0.95, rejected / trials  # ± 2.5σ of a binomial at 0.9


def test_render_samples_needed_inverts_smallest_bias_caught():
    reference, var16 = np.ones((32, 32, 3)), np.full((32, 32, 3), 0.02 ** 2)
    b16 = smallest_bias_caught(reference, var16)[0]
    assert np.all(render_samples_needed(b16, reference, var16, spp=16) == 16)
    assert np.all(render_samples_needed(b16 / 4, reference, var16, spp=16) == 256)
    # the reference's own noise alone hides a bias smaller than it can show: no spp suffices
    assert np.all(np.isinf(render_samples_needed(b16 / 4, reference, var16, spp=16, var_reference=var16)))
