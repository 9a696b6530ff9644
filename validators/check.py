"""Property-check an implementation of the student functions (docs/student_functions.md) and report what is wrong (`gi-oracle check`).

For each function the implementation defines, every law of validators/properties.py runs first
over its cover (validators/cover.py: fixed examples, one or more for each clause of the contract,
the same on every seed), then over hypothesis examples (`find`, seeded from --seed: the same seed
gives the same examples). The first
violation is shrunk to a small counterexample; the report gives it with the implementation's answer,
the oracle's answer to the same call (validators/oracle.py) and the law in words, and how many of a
fixed-seed batch of examples violate the law ("k of N examples violate").

Score by function: a function earns its points (one per required law) only when every required
law holds and each was exercised by enough examples, the cover's counted (a sphere law that saw no
hit is "not tested", never "passed"). Robustness laws (watertightness through exact shared edges and vertices) are
advice unless `strict=True`. With `precision="float32"` the inputs are rounded to float32 and the
tolerances are float32's, widened by each case's conditioning; cases that float32 cannot decide are
counted apart ("undecidable in float32"), never as failures.

A crash or a hang costs a time limit each, so shrinking stops after `MAX_PROCESS_FAILURES` of them
(the smallest example found so far is reported) and the function's remaining laws are not run; any
shrink stops after `SHRINK_SECONDS`, any failure-rate batch after `RATE_SECONDS`.

JSON report (`--json`):
    {"format": "gi-oracle-check", "version": 1, "source": ..., "seed": S, "max_examples": N,
     "precision": "float64" | "float32", "strict": bool, "sandbox": ..., "passed": bool, "errors": [...],
     "summary": {"functions_checked", "functions_passed", "properties_checked", "properties_passed",
                 "score", "max_score"},
     "functions": {"reflect": {"present": bool, "passed": bool | null, "status", "score", "max_score",
                               "messages": [...],
                               "properties": [{"name", "statement", "tier", "required", "status",
                                               "passed", "examples", "exercised", "undecidable",
                                               "violations", "rate_examples", "rate_note", "message", "skipped",
                                               "cover_examples", "cover_exercised", "cover_violations",
                                               "clauses": {clause: {"examples", "exercised", "undecidable",
                                                                    "violations"}},
                                               "counterexample": {arg: value},
                                               "calls": [{"call", "args", "got", "error", "expected"}]}]}}}
"passed": null for a function that is not defined and was not asked for. A law's "status" is
"passed", "failed", "not tested" or "skipped"; a function's is "passed", "failed", "not tested" or
"absent".

Gradescope (`--gradescope`): one test per checked function, its points all or nothing.
"""

import json
import math
import random
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from . import properties as P
from .harness import NOT_EXERCISED, REQUIRED, UNDECIDABLE, escape, rounded
from .oracle import oracle_answer

ALL_FUNCTIONS = P.FUNCTIONS
# the course's six; intersect_mesh is for renderer authors and is checked where it is defined or asked for
FUNCTIONS = tuple(f for f in ALL_FUNCTIONS if f != "intersect_mesh")
MAX_PROCESS_FAILURES = 3
SHRINK_SECONDS = 20.0
RATE_SECONDS = 300.0  # a failed law's rate batch; a batch cut short says so (PropertyResult.rate_note)


@dataclass
class CallReport:
    call: str
    args: dict
    got: object
    error: str
    expected: object


@dataclass
class PropertyResult:
    function: str
    name: str
    statement: str
    passed: bool
    examples: int = 0
    message: str = None
    counterexample: dict = None
    calls: list = field(default_factory=list)
    skipped: str = None
    example_text: str = None  # the counterexample, exact, for the text report
    tier: str = REQUIRED
    required: bool = True  # counts towards the function's verdict (required tier, or strict)
    exercised: int = 0  # examples that said something about the law
    undecidable: int = 0  # examples the precision cannot decide
    needed: int = 1  # exercised examples needed for the law to count as tested
    violations: int = None  # k of `rate_examples` examples violate (the search's, then the fixed-seed batch's)
    rate_examples: int = None  # max_examples, unless `rate_note` says why fewer ran
    precision: str = "float64"
    rate_note: str = None  # why rate_examples < max_examples (a time limit, crashes), None when all ran
    cover: dict = field(default_factory=dict)  # clause → {"examples", "exercised", "undecidable", "violations"}

    @property
    def cover_examples(self):
        return sum(c["examples"] for c in self.cover.values())

    @property
    def cover_exercised(self):
        return sum(c["exercised"] for c in self.cover.values())

    @property
    def cover_violations(self):
        return sum(c["violations"] for c in self.cover.values())

    def cover_text(self):
        """'3 of 140 cover examples violate (in just outside u = 0 (edge V0–V2), front: 2; ...)'."""
        if not self.cover_violations:
            return None
        where = "; ".join(f"{escape(k)}: {c['violations']}" for k, c in self.cover.items() if c["violations"])
        return f"{self.cover_violations} of {self.cover_examples} cover examples violate (in {where})"

    @property
    def status(self):
        if self.skipped:
            return "skipped"
        if self.message is not None:
            return "failed"
        return "passed" if self.passed else "not tested"

    def rate_text(self):
        if self.violations is None:
            return None
        text = f"{self.violations} of {self.rate_examples} examples violate"
        text += f" ({self.rate_note})" if self.rate_note else ""
        return text + "; the examples lean to hard cases (edges, tangents, limits), so this is no failure rate"

    def to_json(self):
        return {"name": self.name, "statement": self.statement, "tier": self.tier, "required": self.required,
                "status": self.status, "passed": self.passed, "examples": self.examples,
                "exercised": self.exercised, "undecidable": self.undecidable, "violations": self.violations,
                "rate_examples": self.rate_examples, "rate_note": self.rate_note, "message": self.message,
                "skipped": self.skipped, "cover_examples": self.cover_examples,
                "cover_exercised": self.cover_exercised, "cover_violations": self.cover_violations,
                "clauses": self.cover,
                "counterexample": self.counterexample,
                "calls": [{"call": c.call, "args": c.args, "got": c.got, "error": c.error, "expected": c.expected}
                          for c in self.calls]}


@dataclass
class FunctionResult:
    name: str
    present: bool
    passed: bool  # None: not defined and not asked for
    properties: list = field(default_factory=list)
    messages: list = field(default_factory=list)
    laws: int = 0  # the laws it would have been judged by: the points a required function that is absent loses

    @property
    def counted(self):
        return [p for p in self.properties if p.required]

    @property
    def status(self):
        if self.passed is None or not self.present:
            return "absent"
        if self.passed:
            return "passed"
        if self.properties and not any(p.status in ("failed", "skipped") for p in self.counted):
            return "not tested"
        return "failed"

    @property
    def max_score(self):
        return max(1, len(self.counted) or self.laws)

    @property
    def score(self):
        return self.max_score if self.passed else 0

    def to_json(self):
        return {"present": self.present, "passed": self.passed, "status": self.status,
                "score": self.score if self.passed is not None else 0, "max_score": self.max_score,
                "messages": self.messages, "properties": [p.to_json() for p in self.properties]}


@dataclass
class CheckResult:
    source: str
    seed: int
    max_examples: int
    functions: dict  # name → FunctionResult, in the contract's order
    errors: list = field(default_factory=list)
    precision: str = "float64"
    strict: bool = False
    sandbox: object = None  # what the implementation ran in (set by validators/student.py), None in-process

    @property
    def checked(self):
        return [f for f in self.functions.values() if f.passed is not None]

    @property
    def passed(self):
        return not self.errors and bool(self.checked) and all(f.passed for f in self.checked)

    def summary(self):
        props = [p for f in self.checked for p in f.properties]
        return {"functions_checked": len(self.checked),
                "functions_passed": sum(1 for f in self.checked if f.passed),
                "properties_checked": len(props),
                "properties_passed": sum(1 for p in props if p.passed),
                "score": sum(f.score for f in self.checked),
                "max_score": sum(f.max_score for f in self.checked)}

    def to_json(self):
        return {"format": "gi-oracle-check", "version": 1, "source": self.source, "seed": self.seed,
                "max_examples": self.max_examples, "precision": self.precision, "strict": self.strict,
                "sandbox": self.sandbox, "passed": self.passed, "errors": self.errors,
                "summary": self.summary(),
                "functions": {name: f.to_json() for name, f in self.functions.items()}}


class _Stop(BaseException):
    """Ends a hypothesis search early (BaseException: hypothesis lets it through, unshrunk)."""


def _json_value(x):
    """numbers, vectors, meshes → JSON (non-finite floats as the strings "NaN", "Infinity"); anything
    else a student returned as its escaped, length-capped repr."""
    if x is None or isinstance(x, bool):
        return x
    if isinstance(x, str):
        return escape(x)
    if isinstance(x, P.S.Mesh):
        return x.to_json()
    if isinstance(x, (int, float, np.floating, np.integer)):
        x = float(x)
        return x if math.isfinite(x) else str(x).replace("inf", "Infinity").replace("nan", "NaN")
    if isinstance(x, np.ndarray) and x.dtype.kind in "fiub":
        if x.size > 4096:
            return f"<array of shape {x.shape}>"
        return [_json_value(v) for v in x.tolist()] if x.ndim else _json_value(x.item())
    if isinstance(x, (list, tuple)) and len(x) <= 4096:
        return [_json_value(v) for v in x]
    return P.fmt(x)


def _show(x):
    """An exact value for a counterexample (repr of each float: it can be pasted back)."""
    if isinstance(x, P.S.Mesh):
        lo, hi = x.vertices.min(axis=0), x.vertices.max(axis=0)
        return f"{x.name} with {len(x.faces)} triangles in the box {_show(lo)}–{_show(hi)}"
    if isinstance(x, np.ndarray):
        if x.ndim > 1:
            return f"<{x.shape[0]}×{x.shape[1]} array>"
        return "[" + ", ".join(repr(float(v)) for v in x.ravel()) + "]"
    if isinstance(x, (float, np.floating)):
        return repr(float(x))
    if isinstance(x, (tuple, list)):
        return "(" + ", ".join(_show(v) for v in x) + ")"
    return escape(repr(x))


def format_example(example):
    return ", ".join(f"{k} = {_show(v)}" for k, v in example.items() if k not in ("vertices", "faces"))


def _evaluate(prop, subject, example):
    """(outcome, failure): outcome None (held), NOT_EXERCISED, UNDECIDABLE or "violated";
    failure (message, calls) for a violation."""
    subject.calls = []
    try:
        outcome = prop.check(subject, **example)
    except P.Violation as violation:
        return "violated", (escape(violation.message, 1000), list(subject.calls))
    except Exception as exc:  # an answer odd enough to break the arithmetic is still the answer's fault
        return "violated", (escape(f"the answer could not be judged: {type(exc).__name__}: {exc}", 1000),
                            list(subject.calls))
    return (outcome if outcome in (NOT_EXERCISED, UNDECIDABLE) else None), None


def _call_report(call):
    names = [name for name, _ in P.SIGNATURES[call.function]]
    return CallReport(call=call.signature(), args={n: _json_value(a) for n, a in zip(names, call.args)},
                      got=_json_value(call.got), error=call.error and escape(call.error),
                      expected=_json_value(oracle_answer(call.function, call.args)))


def _settings(examples, phases):
    from hypothesis import HealthCheck, Verbosity, settings

    return settings(max_examples=examples, database=None, deadline=None, derandomize=False,
                    suppress_health_check=list(HealthCheck), verbosity=Verbosity.quiet, phases=phases,
                    print_blob=False)


def failure_rate(prop, subject, examples, seed, seconds=RATE_SECONDS):
    """(k, n, why): k of n examples of a fixed-seed batch of `examples` violate `prop`; where n <
    examples, `why` says why (the batch ran out of `seconds`, the function crashed or hung, or
    hypothesis found no more distinct examples). seconds None: no time limit."""
    from hypothesis import Phase, find
    from hypothesis.errors import HypothesisException, NoSuchExample

    seen = [0, 0]
    until = math.inf if seconds is None else time.monotonic() + seconds
    why = [None]

    def judge(example):
        if time.monotonic() > until:
            why[0] = f"the rate batch stopped after its {seconds:.0f} s"
            raise _Stop
        if subject.process_failures:
            why[0] = "the rate batch stopped: the function crashed or hung"
            raise _Stop
        example = {k: rounded(v, subject.precision) for k, v in example.items()}
        outcome, _ = _evaluate(prop, subject, example)
        seen[1] += 1
        seen[0] += outcome == "violated"
        return seen[1] >= examples and _stop()

    rng = random.Random(f"gi-oracle/rate/{seed}/{prop.function}/{prop.name}")
    try:
        find(prop.strategy, judge, settings=_settings(prop.examples or examples, [Phase.generate]), random=rng)
    except (NoSuchExample, _Stop, HypothesisException):
        pass
    if seen[1] < examples and why[0] is None:
        why[0] = "hypothesis found no more distinct examples"
    return seen[0], seen[1], why[0]


def _stop():
    raise _Stop


def run_cover(prop, subject, max_process_failures=MAX_PROCESS_FAILURES, stop=False):
    """Run the law's cover (validators/cover.py), the same on every seed: (clauses, first), clauses
    mapping each clause to its counts, first the first violation (example, (message, calls)) or None.
    stop: return at the first violation."""
    clauses, first = {}, None
    for clause, example in prop.cover_examples():
        if subject.process_failures >= max_process_failures:
            break
        example = {k: rounded(v, subject.precision) for k, v in example.items()}
        outcome, failure = _evaluate(prop, subject, example)
        counts = clauses.setdefault(clause, {"examples": 0, "exercised": 0, "undecidable": 0, "violations": 0})
        counts["examples"] += 1
        if outcome == "violated":
            counts["violations"] += 1
            first = first or (example, failure)
            if stop:
                break
        elif outcome is None:
            counts["exercised"] += 1
        elif outcome is UNDECIDABLE:
            counts["undecidable"] += 1
    return clauses, first


def run_property(prop, subject, *, max_examples=100, seed=0, max_process_failures=MAX_PROCESS_FAILURES,
                 shrink_seconds=SHRINK_SECONDS, strict=False, rate=True, rate_seconds=RATE_SECONDS):
    """Search `prop`'s random examples for a violation; shrink the first one found; count how many
    examples exercised the law, how many the precision could not decide, and (where it failed) how
    many of a fixed-seed batch violate it (rate False: no batch). Returns a PropertyResult.
    run_law runs the law's cover first."""
    from hypothesis import Phase, find
    from hypothesis.errors import HypothesisException, NoSuchExample

    found = []
    count = 0
    tally = {"exercised": 0, "undecidable": 0, "before": 0}
    shrink_until = [None]

    def violated(example):
        nonlocal count
        count += 1
        if found and (subject.process_failures >= max_process_failures or time.monotonic() > shrink_until[0]):
            raise _Stop
        example = {k: rounded(v, subject.precision) for k, v in example.items()}
        outcome, failure = _evaluate(prop, subject, example)
        if outcome != "violated":
            if not found:
                if outcome is None:
                    tally["exercised"] += 1
                elif outcome is UNDECIDABLE:
                    tally["undecidable"] += 1
            return False
        if not found:
            tally["before"] = count - 1  # examples drawn before the first violation: none violated
        found.append((example, failure))
        if shrink_until[0] is None:
            shrink_until[0] = time.monotonic() + shrink_seconds
        if subject.process_failures >= max_process_failures:
            raise _Stop
        return True

    examples = prop.examples or max_examples
    warnings.filterwarnings("ignore", message="Generating overly large repr")  # a mesh's arrays
    rng = random.Random(f"gi-oracle/{seed}/{prop.function}/{prop.name}")
    result = _new_result(prop, subject, max_examples, strict)
    try:
        find(prop.strategy, violated, settings=_settings(examples, [Phase.generate, Phase.shrink]), random=rng)
    except NoSuchExample:
        pass
    except _Stop:
        pass
    except HypothesisException as exc:  # e.g. Flaky: an answer that changed on replay; keep what was seen
        if not found:
            result.passed = False
            result.message = f"internal error: hypothesis could not run this law ({type(exc).__name__}: {exc})"
    result.examples = count if not found else min(count, examples)
    result.exercised, result.undecidable = tally["exercised"], tally["undecidable"]
    if not found:
        if result.message is None:
            result.violations, result.rate_examples = 0, count
            if count < examples:
                result.rate_note = "hypothesis found no more distinct examples"
            result.passed = result.exercised >= result.needed
        return result

    _failed(result, *found[-1])  # the last violation found is the smallest
    # the rate over `examples` examples: those the search drew up to its first violation, then a
    # fixed-seed batch for the rest
    before = min(tally["before"], examples - 1)
    result.violations, result.rate_examples = 1, before + 1
    if before + 1 < examples:
        if not rate:
            result.rate_note = "no rate batch was asked for"
        elif subject.process_failures:
            result.rate_note = "no rate batch: the function crashed or hung"
        else:
            k, n, why = failure_rate(prop, subject, examples - before - 1, seed, seconds=rate_seconds)
            result.violations, result.rate_examples, result.rate_note = 1 + k, before + 1 + n, why
    return result


def run_law(prop, subject, *, max_examples=100, seed=0, max_process_failures=MAX_PROCESS_FAILURES,
            shrink_seconds=SHRINK_SECONDS, strict=False, rate=True, rate_seconds=RATE_SECONDS):
    """`prop` on its cover (validators/cover.py: the same examples on every seed), then on its random
    examples (run_property, seeded by `seed`). A violation in the cover fails the law whatever the
    random examples do; the result counts the cover's examples per clause. rate False: stop at the
    first violation (a cover violation ends the law before its random examples)."""
    clauses, in_cover = run_cover(prop, subject, max_process_failures, stop=not rate)
    if in_cover is not None and (not rate or subject.process_failures >= max_process_failures):
        result = _failed(_new_result(prop, subject, max_examples, strict), *in_cover)
    else:
        result = run_property(prop, subject, max_examples=max_examples, seed=seed, strict=strict, rate=rate,
                              max_process_failures=max_process_failures, shrink_seconds=shrink_seconds,
                              rate_seconds=rate_seconds)
        if in_cover is not None and result.message is None:
            _failed(result, *in_cover)  # the random examples all held: the cover's violation is the counterexample
    result.cover = clauses
    if result.message is None and result.skipped is None:
        # tested is decided by what exercised the law, the cover's examples included: not by luck either
        result.passed = result.exercised + result.cover_exercised >= result.needed
    return result


def _new_result(prop, subject, max_examples, strict):
    return PropertyResult(prop.function, prop.name, prop.statement, passed=True, tier=prop.tier,
                          required=strict or prop.tier == REQUIRED, needed=prop.min_exercised(max_examples),
                          precision=subject.precision)


def _failed(result, example, failure):
    """result failed by `example`, with the law's message and the calls the law made."""
    message, calls = failure
    result.passed = False
    result.message = message
    result.counterexample = {k: _json_value(v) for k, v in example.items() if k not in ("vertices", "faces")}
    result.example_text = format_example(example)
    result.calls = [_call_report(c) for c in calls]
    return result


def check_implementation(impl, functions=None, *, max_examples=100, seed=0, require=None, source=None,
                         on_function=None, max_process_failures=MAX_PROCESS_FAILURES, strict=False,
                         precision="float64", shrink_seconds=SHRINK_SECONDS, rate_seconds=RATE_SECONDS, rate=True):
    """Check every law of every function `impl` defines (or of `functions`).

    impl: a module, an object or a mapping of the callables listed in docs/student_functions.md §Signatures
    (a StudentImplementation too).
    require: functions asked for but not defined fail (default: when `functions` is given).
    strict: the robustness laws count too (by default they are advice).
    precision: "float64", or "float32" (inputs rounded to float32, float32's tolerances).
    shrink_seconds: how long each counterexample may be shrunk.
    rate_seconds: how long a failed law's rate batch may run (None: until max_examples have run).
    rate: False stops each law at its first violation (no rate batch, no search after the cover).
    A dict is checked on the functions it gives (or those asked for); a module, an object or a
    submission (StudentImplementation) on the course's six (those it lacks reported as not
    defined) and intersect_mesh where it has it.
    on_function(FunctionResult) is called as each function finishes (progress)."""
    P.tolerances(precision)  # a ValueError for an unknown precision, before anything runs
    defined = P.implementation_functions(impl)
    if functions is not None:
        unknown = [f for f in functions if f not in ALL_FUNCTIONS]
        if unknown:
            raise ValueError(f"unknown function(s) {', '.join(unknown)}; "
                             f"the functions checked are {', '.join(ALL_FUNCTIONS)}")
    require = functions is not None if require is None else require
    given = isinstance(impl, dict)  # a renderer's own functions: those it gives, not the course's six
    wanted = [f for f in ALL_FUNCTIONS if (f in functions if functions is not None
                                            else f in defined or (f in FUNCTIONS and not given))]
    probe_failures = getattr(impl, "probe_failures", {}) or {}
    absent_reasons = getattr(impl, "absent_reasons", {}) or {}
    result = CheckResult(source=source or getattr(impl, "label", None) or getattr(impl, "__name__", "implementation"),
                         seed=seed, max_examples=max_examples, functions={}, precision=precision, strict=strict,
                         sandbox=getattr(impl, "sandbox", None))
    for name in wanted:
        if name not in defined:
            why = escape(absent_reasons.get(name, "not defined"))
            fr = FunctionResult(name, present=False, passed=False if require else None,
                                messages=[why + ("" if require else ": not checked")], laws=_laws(name, strict))
        elif name in probe_failures:
            fr = FunctionResult(name, present=True, passed=False, laws=_laws(name, strict),
                                messages=[f"the first call {name}{_probe_text(name)} "
                                          f"{escape(probe_failures[name].message)}"])
        else:
            fr = FunctionResult(name, present=True, passed=True)
            subject = P.Subject({name: defined[name]}, precision=precision)
            for prop in P.properties_of(name):
                counts = strict or prop.tier == REQUIRED
                if subject.process_failures >= max_process_failures:
                    fr.properties.append(PropertyResult(name, prop.name, prop.statement, passed=False,
                                                        tier=prop.tier, required=counts, precision=precision,
                                                        skipped="not run: the function crashed or hung "
                                                                f"{subject.process_failures} times"))
                    continue
                fr.properties.append(run_law(prop, subject, max_examples=max_examples, seed=seed,
                                                  max_process_failures=max_process_failures, strict=strict,
                                                  shrink_seconds=shrink_seconds, rate_seconds=rate_seconds,
                                                  rate=rate))
            fr.passed = all(p.passed for p in fr.counted)
        result.functions[name] = fr
        if on_function is not None:
            on_function(fr)
    if not any(f.present for f in result.functions.values()) and not result.errors:
        result.errors.append("defines none of the functions " + ", ".join(wanted))
    return result


def _laws(name, strict):
    return sum(1 for prop in P.properties_of(name) if strict or prop.tier == REQUIRED)


def _probe_text(name):
    from .student import PROBE_ARGS

    if name not in PROBE_ARGS:
        return ""
    return "(" + ", ".join(_show(np.asarray(a)) if isinstance(a, list) else _show(a) for a in PROBE_ARGS[name]) + ")"


def failed_to_start(source, message, functions=None, *, seed=0, max_examples=100, precision="float64",
                    strict=False, sandbox=None):
    """The result for a submission that could not even start (a module that does not import)."""
    wanted = [f for f in ALL_FUNCTIONS if f in (functions or ())]  # only those asked for: the rest is unknown
    message = escape(message, 1000)
    result = CheckResult(source=source, seed=seed, max_examples=max_examples, functions={}, errors=[message],
                         precision=precision, strict=strict, sandbox=sandbox)
    for name in wanted:
        result.functions[name] = FunctionResult(name, present=False, passed=False, messages=[message],
                                                laws=_laws(name, strict))
    return result


# -- reports ----------------------------------------------------------------------------------------------

def _counts(p):
    """'exercised by 37 of 100 examples, 4 undecidable in float32; cover: 140 examples, 12 clauses' for a law's line."""
    text = f"exercised by {p.exercised} of {p.examples} examples"
    if p.undecidable:
        text += f", {p.undecidable} undecidable in {p.precision}"
    if p.cover:
        text += f"; cover: {p.cover_examples} examples in {len(p.cover)} clauses"
    return text


def format_clauses(p):
    """'clauses: interior, front 4 (4 exercised), …': the cover's examples per clause of the contract."""
    parts = []
    for clause, c in p.cover.items():
        judged = [f"{c['exercised']} exercised"] + ([f"{c['undecidable']} undecidable"] if c["undecidable"] else []) \
            + ([f"{c['violations']} violate"] if c["violations"] else [])
        parts.append(f"{escape(clause)} {c['examples']} ({', '.join(judged)})")
    return "clauses: " + "; ".join(parts)


def format_function(fr, only_failures=False):
    """The lines of one function's report."""
    if fr.passed is None:
        why = fr.messages[0].replace(": not checked", "") if fr.messages else "not defined"
        return [f"{fr.name:<22} {why} (not checked)"]
    if not fr.present or not fr.properties:
        return [f"{fr.name:<22} FAIL  {'; '.join(fr.messages)}"]
    counted = fr.counted
    held = sum(1 for p in counted if p.passed)
    examples = max((p.examples for p in fr.properties), default=0)
    advice = [p for p in fr.properties if not p.required and not p.passed]
    if fr.passed:
        lines = [f"{fr.name:<22} PASS  {len(counted)} laws, up to {examples} examples each, {fr.score} points"]
        if only_failures and not advice:
            return lines
    elif fr.status == "not tested":
        lines = [f"{fr.name:<22} NOT TESTED  no law failed, but {len(counted) - held} of {len(counted)} laws saw "
                 "too few examples that exercise them: 0 points"]
    else:
        lines = [f"{fr.name:<22} FAIL  {held} of {len(counted)} laws hold: 0 of {fr.max_score} points "
                 "(a function earns its points when all its laws hold)"]
    for p in fr.properties:
        tag = "FAIL" if p.required else "advice"
        if p.passed:
            if not only_failures:
                lines.append(f"    pass  {p.name}: {p.statement} ({_counts(p)})")
                if p.cover:
                    lines.append(f"          {format_clauses(p)}")
            continue
        if p.status == "not tested":
            lines.append(f"    {'NOT TESTED' if p.required else 'advice: not tested'}  {p.name}: {p.statement}")
            lines.append(f"          only {p.exercised} of {p.examples} examples exercised this law "
                         f"(at least {p.needed} needed)"
                         + (f"; {p.undecidable} were undecidable in {p.precision}" if p.undecidable else ""))
            continue
        lines.append(f"    {tag}  {p.name}: {p.statement}"
                     + ("" if p.required else " (robustness: required with --strict)"))
        if p.skipped:
            lines.append(f"          {p.skipped}")
            continue
        if p.rate_text():
            lines.append(f"          {p.rate_text()}")
        if p.cover_text():
            lines.append(f"          {p.cover_text()}")
        if p.example_text:
            lines.append(f"          counterexample: {p.example_text}")
        calls = sorted(p.calls, key=lambda c: not _wrong(c))  # a wrong answer first: never hidden by right ones
        shown = calls if len(calls) <= 4 else calls[:3]  # never "(… 1 more call)"
        for c in shown:
            got = f"raised/failed: {c.error}" if c.error else f"returned {_plain(c.got)}"
            lines.append(f"          {c.call} {got}; the oracle gives {_plain(c.expected)}")
        if len(calls) > len(shown):
            lines.append(f"          (… {len(calls) - len(shown)} more calls)")
        lines.append(f"          why: {p.message}")
    return lines


def _wrong(call):
    """Whether a recorded call's answer differs from the oracle's (an error, or another value)."""
    if call.error:
        return True
    try:
        return not np.allclose(np.asarray(call.got, np.float64), np.asarray(call.expected, np.float64),
                               rtol=1e-6, atol=1e-9, equal_nan=True)
    except (TypeError, ValueError):  # None against a value, or shapes that differ
        return call.got != call.expected


def _plain(x):
    if x is None:
        return "None"
    if isinstance(x, list):
        return escape("[" + ", ".join(_plain(v) for v in x) + "]")
    if isinstance(x, float):
        return f"{x:.10g}"
    return escape(x)


def sandbox_text(sandbox):
    """What the code ran in, in words: "bubblewrap", "unconfined: why", or None in this process."""
    if sandbox is None:
        return None
    if isinstance(sandbox, dict):
        if sandbox.get("confined"):
            return escape(sandbox.get("tool") or "confined")
        return escape(f"unconfined: {sandbox.get('why_unconfined') or 'no sandbox'}")
    return escape(sandbox)


def format_header(result):
    extra = [f"seed {result.seed}", f"up to {result.max_examples} examples per law", result.precision]
    if result.strict:
        extra.append("strict")
    sandbox = sandbox_text(result.sandbox)
    if sandbox:
        extra.append(f"sandbox: {sandbox}")
    return f"gi-oracle check: {escape(result.source)} ({', '.join(extra)})"


def format_summary(result):
    """The closing lines: problems with the submission as a whole, then the verdict."""
    s = result.summary()
    lines = [f"error: {message}" for message in result.errors]
    lines.append(f"{'PASS' if result.passed else 'FAIL'}: {s['functions_passed']} of {s['functions_checked']} "
                 f"functions pass ({s['properties_passed']} of {s['properties_checked']} properties hold); "
                 f"score {s['score']} of {s['max_score']}")
    if float32_answers(result):
        lines.append("hint: every number the failed calls returned is a float32 value: if your code computes in "
                     "float32, check it with --precision float32 (float32's tolerances)")
    return "\n".join(lines)


def float32_answers(result):
    """Whether a float64 check failed on calls whose every returned number is exactly a float32 value
    (a float32 implementation judged by float64's tolerances), at least one of them not an integer."""
    if result.precision != "float64":
        return False
    numbers = []
    for fr in result.functions.values():
        for p in fr.properties:
            if p.required and not p.passed:
                for c in p.calls:
                    if c.error is None and c.got is not None:
                        numbers += [float(v) for v in np.ravel(np.asarray(c.got, dtype=object)) if
                                    isinstance(v, (int, float, np.floating))]
    if not numbers:
        return False
    values = np.asarray(numbers, np.float64)
    finite = values[np.isfinite(values)]
    return bool(finite.size) and bool(np.all(finite.astype(np.float32).astype(np.float64) == finite)) and \
        bool(np.any(finite != np.round(finite)))


def format_report(result, only_failures=False):
    """The whole report: header, each function (its failed laws with counterexamples), verdict."""
    lines = [format_header(result), ""]
    for fr in result.functions.values():
        lines += format_function(fr, only_failures)
    return "\n".join(lines + ["", format_summary(result)])


def write_json(result, path):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(result.to_json(), f, indent=2, ensure_ascii=False)
        f.write("\n")


def gradescope(result):
    """Gradescope's results.json: one test per checked function, its points (one per counted law)
    earned only when every counted law holds; "not tested" earns 0."""
    tests = []
    for fr in result.checked:
        tests.append({"name": fr.name, "score": fr.score if fr.present else 0, "max_score": fr.max_score,
                      "status": "passed" if fr.passed else "failed",
                      "output": "\n".join(format_function(fr)), "visibility": "visible"})
    if result.errors and not tests:
        tests.append({"name": "submission", "score": 0, "max_score": 1, "status": "failed",
                      "output": "\n".join(result.errors), "visibility": "visible"})
    sandbox = sandbox_text(result.sandbox)
    output = format_summary(result) if sandbox is None else f"sandbox: {sandbox}\n" + format_summary(result)
    return {"score": sum(t["score"] for t in tests), "max_score": sum(t["max_score"] for t in tests),
            "output": output, "visibility": "visible", "stdout_visibility": "visible",
            "extra_data": {"sandbox": sandbox, "precision": result.precision, "strict": result.strict},
            "tests": tests}


def write_gradescope(result, path):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(gradescope(result), f, indent=2, ensure_ascii=False)
        f.write("\n")
