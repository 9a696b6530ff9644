"""Property-check an implementation of contract §6 and report what is wrong (`gi-oracle check`).

For each function the implementation defines, every property of validators/properties.py runs over
hypothesis examples (`find`, seeded from --seed: the same seed gives the same examples). The first
violation is shrunk to a small counterexample; the report gives it with the implementation's answer,
the oracle's answer to the same call and the law in words.

A crash or a hang costs a time limit each, so shrinking stops after `MAX_PROCESS_FAILURES` of them
(the smallest example found so far is reported) and the function's remaining properties are not
run; any shrink stops after `SHRINK_SECONDS`.

JSON report (`--json`):
    {"format": "gi-oracle-check", "version": 1, "source": ..., "seed": S, "max_examples": N,
     "passed": bool, "errors": [...],
     "summary": {"functions_checked", "functions_passed", "properties_checked", "properties_passed"},
     "functions": {"reflect": {"present": bool, "passed": bool | null, "messages": [...],
                               "properties": [{"name", "statement", "passed", "examples", "message",
                                               "skipped", "counterexample": {arg: value},
                                               "calls": [{"call", "args", "got", "error", "expected"}]}]}}}
"passed": null for a function that is not defined and was not asked for.

Gradescope (`--gradescope`): one test per checked function, one point per property that holds.
"""

import json
import math
import random
import time
from dataclasses import dataclass, field

import numpy as np

from . import properties as P
from .student_worker import FUNCTIONS

MAX_PROCESS_FAILURES = 3
SHRINK_SECONDS = 20.0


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

    def to_json(self):
        return {"name": self.name, "statement": self.statement, "passed": self.passed,
                "examples": self.examples, "message": self.message, "skipped": self.skipped,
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

    def to_json(self):
        return {"present": self.present, "passed": self.passed, "messages": self.messages,
                "properties": [p.to_json() for p in self.properties]}


@dataclass
class CheckResult:
    source: str
    seed: int
    max_examples: int
    functions: dict  # name → FunctionResult, in the contract's order
    errors: list = field(default_factory=list)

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
                "properties_passed": sum(1 for p in props if p.passed)}

    def to_json(self):
        return {"format": "gi-oracle-check", "version": 1, "source": self.source, "seed": self.seed,
                "max_examples": self.max_examples, "passed": self.passed, "errors": self.errors,
                "summary": self.summary(),
                "functions": {name: f.to_json() for name, f in self.functions.items()}}


class _Stop(BaseException):
    """Ends a hypothesis search early (BaseException: hypothesis lets it through, unshrunk)."""


def _json_value(x):
    """numbers, vectors, meshes → JSON (non-finite floats as the strings "NaN", "Infinity")."""
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, P.S.Mesh):
        return x.to_json()
    if isinstance(x, (int, float, np.floating, np.integer)):
        x = float(x)
        return x if math.isfinite(x) else str(x).replace("inf", "Infinity").replace("nan", "NaN")
    if isinstance(x, np.ndarray):
        return [_json_value(v) for v in x.tolist()] if x.ndim else _json_value(x.item())
    if isinstance(x, (list, tuple)):
        return [_json_value(v) for v in x]
    return repr(x)


def _show(x):
    """An exact value for a counterexample (repr of each float: it can be pasted back)."""
    if isinstance(x, P.S.Mesh):
        lo, hi = x.vertices.min(axis=0), x.vertices.max(axis=0)
        return f"{x.name} with {len(x.faces)} triangles in the box {_show(lo)}–{_show(hi)}"
    if isinstance(x, np.ndarray):
        return "[" + ", ".join(repr(float(v)) for v in x.ravel()) + "]"
    if isinstance(x, (float, np.floating)):
        return repr(float(x))
    if isinstance(x, (tuple, list)):
        return "(" + ", ".join(_show(v) for v in x) + ")"
    return repr(x)


def format_example(example):
    return ", ".join(f"{k} = {_show(v)}" for k, v in example.items())


def _evaluate(prop, subject, example):
    """None when the property holds on the example, else (message, calls)."""
    subject.calls = []
    try:
        prop.check(subject, **example)
    except P.Violation as violation:
        return violation.message, list(subject.calls)
    except Exception as exc:  # an answer odd enough to break the arithmetic is still the answer's fault
        return f"the answer could not be judged: {type(exc).__name__}: {exc}", list(subject.calls)
    return None


def _oracle_answer(call):
    try:
        return P.oracle_implementation()[call.function](*call.args)
    except Exception:
        return None


def _call_report(call):
    from .student_worker import SIGNATURES

    names = [name for name, _ in SIGNATURES[call.function]]
    return CallReport(call=call.signature(), args={n: _json_value(a) for n, a in zip(names, call.args)},
                      got=_json_value(call.got), error=call.error, expected=_json_value(_oracle_answer(call)))


def run_property(prop, subject, *, max_examples=100, seed=0, max_process_failures=MAX_PROCESS_FAILURES,
                 shrink_seconds=SHRINK_SECONDS):
    """Search `prop`'s examples for a violation; shrink the first one found. Returns a PropertyResult."""
    from hypothesis import HealthCheck, Phase, Verbosity, find, settings
    from hypothesis.errors import HypothesisException, NoSuchExample

    found = []
    count = 0
    shrink_until = [None]

    def violated(example):
        nonlocal count
        count += 1
        if found and (subject.process_failures >= max_process_failures or time.monotonic() > shrink_until[0]):
            raise _Stop
        failure = _evaluate(prop, subject, example)
        if failure is None:
            return False
        found.append((example, failure))
        if shrink_until[0] is None:
            shrink_until[0] = time.monotonic() + shrink_seconds
        if subject.process_failures >= max_process_failures:
            raise _Stop
        return True

    search = settings(max_examples=prop.examples or max_examples, database=None, deadline=None,
                      derandomize=False, suppress_health_check=list(HealthCheck), verbosity=Verbosity.quiet,
                      phases=[Phase.generate, Phase.shrink], print_blob=False)
    rng = random.Random(f"gi-oracle/{seed}/{prop.function}/{prop.name}")
    result = PropertyResult(prop.function, prop.name, prop.statement, passed=True)
    try:
        find(prop.strategy, violated, settings=search, random=rng)
    except NoSuchExample:
        result.examples = count
        return result
    except _Stop:
        pass
    except HypothesisException as exc:  # e.g. Flaky: an answer that changed on replay; keep what was seen
        if not found:
            result.passed = False
            result.examples = count
            result.message = f"internal error: hypothesis could not run this property ({type(exc).__name__}: {exc})"
            return result
    result.examples = count

    example, (message, calls) = found[-1]  # the last violation found is the smallest
    result.passed = False
    result.message = message
    result.counterexample = {k: _json_value(v) for k, v in example.items()}
    result.example_text = format_example(example)
    result.calls = [_call_report(c) for c in calls]
    return result


def check_implementation(impl, functions=None, *, max_examples=100, seed=0, require=None, source=None,
                         on_function=None, max_process_failures=MAX_PROCESS_FAILURES):
    """Check every property of every function `impl` defines (or of `functions`).

    impl: a module, an object or a mapping of contract §6 callables (a StudentImplementation too).
    require: functions asked for but not defined fail (default: when `functions` is given).
    on_function(FunctionResult) is called as each function finishes (progress)."""
    defined = P.implementation_functions(impl)
    if functions is not None:
        unknown = [f for f in functions if f not in FUNCTIONS]
        if unknown:
            raise ValueError(f"unknown function(s) {', '.join(unknown)}; the contract's are {', '.join(FUNCTIONS)}")
    require = functions is not None if require is None else require
    wanted = [f for f in FUNCTIONS if functions is None or f in functions]
    probe_failures = getattr(impl, "probe_failures", {}) or {}
    absent_reasons = getattr(impl, "absent_reasons", {}) or {}
    result = CheckResult(source=source or getattr(impl, "label", None) or getattr(impl, "__name__", "implementation"),
                         seed=seed, max_examples=max_examples, functions={})
    for name in wanted:
        if name not in defined:
            why = absent_reasons.get(name, "not defined")
            fr = FunctionResult(name, present=False, passed=False if require else None,
                                messages=[why + ("" if require else ": not checked")])
        elif name in probe_failures:
            fr = FunctionResult(name, present=True, passed=False,
                                messages=[f"the first call {name}{_probe_text(name)} {probe_failures[name].message}"])
        else:
            fr = FunctionResult(name, present=True, passed=True)
            subject = P.Subject({name: defined[name]})
            for prop in P.properties_of(name):
                if subject.process_failures >= max_process_failures:
                    fr.properties.append(PropertyResult(name, prop.name, prop.statement, passed=False,
                                                        skipped="not run: the function crashed or hung "
                                                                f"{subject.process_failures} times"))
                    continue
                fr.properties.append(run_property(prop, subject, max_examples=max_examples, seed=seed,
                                                  max_process_failures=max_process_failures))
            fr.passed = all(p.passed for p in fr.properties)
        result.functions[name] = fr
        if on_function is not None:
            on_function(fr)
    if not any(f.present for f in result.functions.values()) and not result.errors:
        result.errors.append("defines none of the functions " + ", ".join(wanted))
    return result


def _probe_text(name):
    from .student import PROBE_ARGS

    return "(" + ", ".join(_show(np.asarray(a)) if isinstance(a, list) else _show(a) for a in PROBE_ARGS[name]) + ")"


def failed_to_start(source, message, functions=None, *, seed=0, max_examples=100):
    """The result for a submission that could not even start (a module that does not import)."""
    wanted = [f for f in FUNCTIONS if f in (functions or ())]  # only those asked for: the rest is unknown
    result = CheckResult(source=source, seed=seed, max_examples=max_examples, functions={}, errors=[message])
    for name in wanted:
        result.functions[name] = FunctionResult(name, present=False, passed=False, messages=[message])
    return result


# -- reports ----------------------------------------------------------------------------------------------

def format_function(fr, only_failures=False):
    """The lines of one function's report."""
    if fr.passed is None:
        why = fr.messages[0].replace(": not checked", "") if fr.messages else "not defined"
        return [f"{fr.name:<22} {why} (not checked)"]
    if not fr.present:
        return [f"{fr.name:<22} FAIL  {'; '.join(fr.messages)}"]
    if not fr.properties:
        return [f"{fr.name:<22} FAIL  {'; '.join(fr.messages)}"]
    held = sum(1 for p in fr.properties if p.passed)
    examples = max((p.examples for p in fr.properties), default=0)
    if fr.passed:
        lines = [f"{fr.name:<22} PASS  {len(fr.properties)} properties, up to {examples} examples each"]
        if only_failures:
            return lines
    else:
        lines = [f"{fr.name:<22} FAIL  {held} of {len(fr.properties)} properties hold"]
    for p in fr.properties:
        if p.passed:
            if not only_failures:
                lines.append(f"    pass  {p.name}: {p.statement}")
            continue
        lines.append(f"    FAIL  {p.name}: {p.statement}")
        if p.skipped:
            lines.append(f"          {p.skipped}")
            continue
        if p.example_text:
            lines.append(f"          counterexample: {p.example_text}")
        for c in p.calls[:3]:
            got = f"raised/failed: {c.error}" if c.error else f"returned {_plain(c.got)}"
            lines.append(f"          {c.call} {got}; the oracle gives {_plain(c.expected)}")
        if len(p.calls) > 3:
            lines.append(f"          (… {len(p.calls) - 3} more calls)")
        lines.append(f"          why: {p.message}")
    return lines


def _plain(x):
    if x is None:
        return "None"
    if isinstance(x, list):
        return "[" + ", ".join(_plain(v) for v in x) + "]"
    if isinstance(x, float):
        return f"{x:.10g}"
    return str(x)


def format_header(result):
    return f"gi-oracle check: {result.source} (seed {result.seed}, up to {result.max_examples} examples per property)"


def format_summary(result):
    """The closing lines: problems with the submission as a whole, then the verdict."""
    s = result.summary()
    lines = [f"error: {message}" for message in result.errors]
    lines.append(f"{'PASS' if result.passed else 'FAIL'}: {s['functions_passed']} of {s['functions_checked']} "
                 f"functions pass ({s['properties_passed']} of {s['properties_checked']} properties hold)")
    return "\n".join(lines)


def format_report(result, only_failures=False):
    """The whole report: header, each function (its failed properties with counterexamples), verdict."""
    lines = [format_header(result), ""]
    for fr in result.functions.values():
        lines += format_function(fr, only_failures)
    return "\n".join(lines + ["", format_summary(result)])


def write_json(result, path):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(result.to_json(), f, indent=2, ensure_ascii=False)
        f.write("\n")


def gradescope(result):
    """Gradescope's results.json: one test per checked function, a point per property that holds."""
    tests = []
    for fr in result.checked:
        max_score = max(1, len(P.properties_of(fr.name)))
        score = sum(1 for p in fr.properties if p.passed) if fr.present else 0
        tests.append({"name": fr.name, "score": score, "max_score": max_score,
                      "status": "passed" if fr.passed else "failed",
                      "output": "\n".join(format_function(fr)), "visibility": "visible"})
    if result.errors and not tests:
        tests.append({"name": "submission", "score": 0, "max_score": 1, "status": "failed",
                      "output": "\n".join(result.errors), "visibility": "visible"})
    return {"score": sum(t["score"] for t in tests), "max_score": sum(t["max_score"] for t in tests),
            "output": format_summary(result), "visibility": "visible",
            "stdout_visibility": "visible", "tests": tests}


def write_gradescope(result, path):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(gradescope(result), f, indent=2, ensure_ascii=False)
        f.write("\n")
