"""`check` fails every wrong function on every seed (issue 31): each single-operator mutant of a correct
module (tests/mutation.py: comparisons, signs, dropped terms and clauses, changed constants) that
computes another function fails the check at seeds 0–9, killed by the cover (validators/cover.py) and
not by luck; the equivalent ones are listed below with the reason, and still pass (the list is not
stale). The mutants run in this process, through the harness (no sandbox), on EXAMPLES random examples
per law after the cover. And the laws stay right for correct code: the correct modules, the oracle and
the correct programs pass at every seed, in float64 and float32."""

import contextlib
import importlib.util
import os
import sys
import time

import numpy as np
import pytest

from gi_oracle.validators import check, student
from gi_oracle.validators import properties as P

import mutation  # tests/mutation.py

STUDENTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students")
EXAMPLES = 20
SEEDS = range(10)

_ROUNDING = "differs only within EDGE_EPS of a bound, inside the rounding that triangle_case leaves undecidable"
_MEASURE_ZERO = "differs only where the compared value equals the bound exactly, a case no law judges"

# mutant name → why it computes the same function, as far as the contract can tell
EQUIVALENT = {
    "correct.py": {
        "refract (line 16): k < 0.0 → k <= 0.0":
            "k = 0 exactly is the critical angle, which refract's laws leave undecidable (T grazes the surface)",
        "intersect_sphere (line 25): disc < 0.0 → disc <= 0.0":
            "disc = 0 exactly is a tangent ray, which the sphere's laws leave undecidable (a graze may hit or miss)",
        "intersect_triangle (line 37): 1e-12 → 2e-12": _ROUNDING + " (a margin of 2e-12 against 1e-12)",
        "intersect_triangle (line 39): 0.0 → -1.0":
            "|N|² is never −1, so the zero-area test is skipped; a zero-area triangle then has e1 ∥ e2, "
            "det = e1·(d × e2) = 0 up to rounding, and `abs(det) < 1e-14` returns None for it instead",
        "intersect_triangle (line 43): abs(det) < 1e-14 → abs(det) <= 1e-14": _MEASURE_ZERO + " (|det| = 1e-14)",
        "intersect_triangle (line 43): 1e-14 → 2e-14":
            "|det| in [1e-14, 2e-14) is a ray within 1e-14 of the triangle's plane, which the laws treat as "
            "parallel (|cos| < 1e-6: a miss or undecidable)",
        "intersect_triangle (line 47): u < -EDGE_EPS or u > 1.0 + EDGE_EPS → u < -EDGE_EPS":
            "u > 1 + ε is an early exit: with v ≥ −ε the test u + v > 1 + ε rejects the same points, but for "
            "a sliver of width 2ε = 2e-12 beside V1, inside the rounding triangle_case leaves undecidable",
        "intersect_triangle (line 47): 1.0 → 2.0":
            "u > 2 + ε is the early exit moved further; as dropping it, it differs on a 2e-12 sliver beside V1",
        "intersect_triangle (line 47): u < -EDGE_EPS → u <= -EDGE_EPS": _MEASURE_ZERO + " (u = −1e-12)",
        "intersect_triangle (line 47): u > 1.0 + EDGE_EPS → u >= 1.0 + EDGE_EPS": _MEASURE_ZERO + " (u = 1 + 1e-12)",
        "intersect_triangle (line 51): v < -EDGE_EPS → v <= -EDGE_EPS": _MEASURE_ZERO + " (v = −1e-12)",
        "intersect_triangle (line 51): u + v > 1.0 + EDGE_EPS → u + v >= 1.0 + EDGE_EPS":
            _MEASURE_ZERO + " (u + v = 1 + 1e-12)",
        "shade_phong (line 62): n_dot_l <= 0.0 → n_dot_l < 0.0":
            "N·L = 0 exactly is the light in the tangent plane, the step where the specular term switches on, "
            "which the local model's law leaves undecidable",
    },
    "mesh_correct.py": {
        "module (line 7): 1e-09 → 2e-09": _ROUNDING + " (a margin of 2e-9 against 1e-9)",
        "intersect_mesh (line 22): t > 0 → t >= 0":
            _MEASURE_ZERO + " (t = 0: the ray's origin on a face, where rounding decides t's sign; a renderer's "
            "spawned rays are offset by ε, and engines differ there: Embree's and Warp's [tnear, tfar] hold t = 0)",
        "intersect_mesh (line 15): np.abs(det) > 1e-300 → np.abs(det) >= 1e-300": _MEASURE_ZERO + " (|det| = 1e-300)",
        "intersect_mesh (line 15): 1e-300 → 0.0":
            "a nonzero |det| ≤ 1e-300 needs coordinates below 1e-100; det = 0 is refused by `ok` either way",
        "intersect_mesh (line 15): 1e-300 → 2e-300": "no nonzero |det| lies in (1e-300, 2e-300] on a mesh of "
                                                     "coordinates above 1e-100",
        "intersect_mesh (line 16): 0.0 → 1.0":
            "inv where det = 0 is never used: `hit = ok & …` refuses those faces whatever u, v, t are",
        "intersect_mesh (line 16): 0.0 → -1.0":
            "inv where det = 0 is never used: `hit = ok & …` refuses those faces whatever u, v, t are",
        "intersect_mesh (line 16): 1.0 → 0.0 (#2)":
            "the inner np.where's fill (the divisor where det = 0) is replaced by the outer np.where's 0",
        "intersect_mesh (line 16): 1.0 → 2.0 (#2)":
            "the inner np.where's fill (the divisor where det = 0) is replaced by the outer np.where's 0",
        "intersect_mesh (line 22): ok & (u >= -EDGE_EPS) → u >= -EDGE_EPS":
            "`ok` is implied: where det = 0, inv = 0 makes t = 0, and `t > 0` refuses the face",
        "intersect_mesh (line 22): u >= -EDGE_EPS → u > -EDGE_EPS": _MEASURE_ZERO + " (u = −1e-9)",
        "intersect_mesh (line 22): v >= -EDGE_EPS → v > -EDGE_EPS": _MEASURE_ZERO + " (v = −1e-9)",
        "intersect_mesh (line 22): u + v <= 1 + EDGE_EPS → u + v < 1 + EDGE_EPS":
            _MEASURE_ZERO + " (u + v = 1 + 1e-9)",
    },
}


def _mutants(module):
    with open(os.path.join(STUDENTS, module), encoding="utf-8") as f:
        return mutation.mutants(f.read())


def _functions(mutant):
    """The contract's functions of the mutated module that the mutant can change."""
    scope = mutant.namespace()
    names = [mutant.function] if mutant.function else [f for f in P.FUNCTIONS if callable(scope.get(f))]
    return {name: scope[name] for name in names}


def _fails(functions, seed, first=None):
    """The law (function, name) that fails at `seed` (every law of each function runs, `first` first,
    each stopping at its first violation), or None where the check passes them all."""
    for name, fn in functions.items():
        subject = P.Subject({name: fn})
        laws = sorted(P.properties_of(name, strict=True), key=lambda p: (name, p.name) != first)
        for prop in laws:
            result = check.run_law(prop, subject, max_examples=EXAMPLES, seed=seed, strict=True, rate=False,
                                   shrink_seconds=0.0)
            if not result.passed:
                return name, prop.name
    return None


@pytest.mark.slow
@pytest.mark.parametrize("module", sorted(EQUIVALENT))
def test_every_non_equivalent_mutant_fails_at_every_seed(module):
    start = time.monotonic()
    mutants = _mutants(module)
    survived, killed = {}, 0
    for mutant in mutants:
        if mutant.name in EQUIVALENT[module]:
            continue
        try:
            functions = _functions(mutant)
        except Exception:  # a module that does not import fails the check on every seed
            killed += 1
            continue
        law = None
        for seed in SEEDS:
            law = _fails(functions, seed, first=law)
            if law is None:
                survived.setdefault(mutant.name, []).append(seed)
        killed += mutant.name not in survived
    print(f"\n{module}: {len(mutants)} mutants, {len(EQUIVALENT[module])} equivalent, {killed} killed at seeds "
          f"0–9, {len(survived)} survived ({time.monotonic() - start:.1f} s)")
    assert not survived, f"mutants of {module} that pass the check (seeds where they pass): {survived}"
    assert killed + len(EQUIVALENT[module]) == len(mutants)


@pytest.mark.parametrize("module", sorted(EQUIVALENT))
def test_equivalent_mutants_are_real_and_pass(module):
    """Each listed equivalent is a mutant the generator makes, and the check passes it (seed 0)."""
    mutants = {m.name: m for m in _mutants(module)}
    assert set(EQUIVALENT[module]) <= set(mutants), set(EQUIVALENT[module]) - set(mutants)
    failing = {name: _fails(_functions(mutants[name]), 0) for name in EQUIVALENT[module]}
    assert not any(failing.values()), {k: v for k, v in failing.items() if v}


def test_the_mutants_are_single_operator_changes():
    names = [m.name for m in _mutants("correct.py")]
    assert len(names) == len(set(names)) == 201
    for expected in ("intersect_triangle (line 47): u < -EDGE_EPS or u > 1.0 + EDGE_EPS → u > 1.0 + EDGE_EPS",
                     "intersect_triangle (line 51): v < -EDGE_EPS or u + v > 1.0 + EDGE_EPS → v < -EDGE_EPS",
                     "intersect_sphere (line 28): -b - sq → -b + sq", "reflect (line 9): 2.0 → 0.0",
                     "refract (line 16): k < 0.0 → k > 0.0",
                     "shade_phong (line 62): n_dot_l <= 0.0 → n_dot_l < 0.0"):
        assert expected in names, expected


# -- correct code passes at every seed ----------------------------------------------------------------------

def _load(name):
    spec = importlib.util.spec_from_file_location(f"mutants_{name[:-3]}", os.path.join(STUDENTS, name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _computing_in_float32(functions):
    """The functions computing in float32, as a float32 renderer does."""
    def wrap(fn):
        def call(*args):
            args = [a.astype(np.float32) if isinstance(a, np.ndarray) and a.dtype.kind == "f" else
                    a if isinstance(a, np.ndarray) else np.float32(a) for a in args]
            with np.errstate(all="ignore"):
                return fn(*args)
        return call
    return {name: wrap(fn) for name, fn in functions.items()}


def _correct(kind):
    if kind == "correct.py":
        return contextlib.nullcontext(_load("correct.py"))
    if kind == "mesh_correct.py":
        return contextlib.nullcontext(_load("mesh_correct.py"))
    if kind == "correct.py in float32":
        module = _load("correct.py")
        return contextlib.nullcontext(_computing_in_float32(
            {name: getattr(module, name) for name in ("refract", "intersect_sphere", "intersect_triangle")}))
    if kind == "mesh_correct.py in float32":
        module = _load("mesh_correct.py")
        module.EDGE_EPS = 1e-6  # float32's rounding needs a wider margin than float64's 1e-9
        return contextlib.nullcontext(_computing_in_float32({"intersect_mesh": module.intersect_mesh}))
    if kind == "the oracle":
        return contextlib.nullcontext(P.oracle_implementation())
    return student.open_program(f"{sys.executable} {os.path.join(STUDENTS, 'exec_program.py')} correct", cwd=STUDENTS)


CORRECT = [("correct.py", "float64", True), ("correct.py", "float32", True), ("mesh_correct.py", "float64", True),
           ("mesh_correct.py", "float32", True), ("correct.py in float32", "float32", False),
           ("mesh_correct.py in float32", "float32", False), ("the oracle", "float64", True),
           ("exec_program.py correct", "float64", True)]


@pytest.mark.slow
@pytest.mark.parametrize("kind, precision, strict", CORRECT, ids=[f"{k}, {p}" for k, p, _ in CORRECT])
def test_correct_code_passes_at_every_seed(kind, precision, strict):
    """The check at seed 0 (each law on its cover, then EXAMPLES random examples), then EXAMPLES/2 random
    examples of each law at seeds 1–9, judged as run_law judges them: no violation, and exercised by enough
    examples, the cover's counted (the cover is the same on every seed: it ran at seed 0)."""
    with _correct(kind) as impl:
        result = check.check_implementation(impl, max_examples=EXAMPLES, seed=0, precision=precision, strict=strict)
        assert result.passed, check.format_report(result, only_failures=True)
        failed = []
        for name, fn in P.implementation_functions(impl).items():
            subject = P.Subject({name: fn}, precision=precision)
            laws = {p.name: p for p in P.properties_of(name, strict=strict)}
            for at_0 in result.functions[name].properties:
                if at_0.name not in laws:
                    continue  # robustness advice, unless strict
                assert at_0.cover_violations == 0
                for seed in SEEDS[1:]:
                    law = check.run_property(laws[at_0.name], subject, max_examples=EXAMPLES // 2, seed=seed,
                                             strict=strict)
                    if law.message is not None or law.exercised + at_0.cover_exercised < law.needed:
                        failed.append((name, prop.name, seed, law.message, law.example_text))
    assert not failed, failed
