"""The harness the laws run in: the implementation under test, its answers read as numbers, the
precision judged, and the registry of laws.

A law is a function `check(subject, **example)` that calls the implementation through `subject`
(`subject.reflect(d, n)`, ...) and either
- returns None: the law held, and the example exercised it;
- returns `NOT_EXERCISED`: the example says nothing about the law (a sphere law on a ray that
  missed, a Snell law under total internal reflection); such examples are counted apart, and a
  law that too few examples exercised is "not tested", never "passed";
- returns `UNDECIDABLE`: the case lies closer to a boundary (an edge, tangency, the critical
  angle) than the rounding of the precision judged can resolve;
- raises `Violation` with a sentence saying which law is broken and by how much.

Laws come in two tiers: "required" (the lecture's laws: a function earns its points only when all
hold) and "robustness" (watertightness through exact shared edges and vertices, which a textbook
Möller–Trumbore need not meet): advice by default, required with `strict=True`.
"""

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .student import CallFailed
from .student_worker import SIGNATURES as _WORKER_SIGNATURES

# The contract's functions with their arguments: "v" a vector of 3 floats, "s" a float,
# "m" an (V, 3) array of vertices, "f" an (F, 3) array of vertex indices.
SIGNATURES = dict(_WORKER_SIGNATURES)
SIGNATURES.setdefault("intersect_mesh", (("o", "v"), ("d", "v"), ("vertices", "m"), ("faces", "f")))
FUNCTIONS = tuple(SIGNATURES)

REQUIRED, ROBUSTNESS = "required", "robustness"
REPORT_TEXT_LIMIT = 300  # characters of anything a student returned that a report shows


class Violation(Exception):
    """A law does not hold; the message says which law and by how much."""

    def __init__(self, message):
        super().__init__(message)
        self.message = message


class _Outcome:
    def __init__(self, name):
        self.name = name

    def __repr__(self):
        return self.name


NOT_EXERCISED = _Outcome("NOT_EXERCISED")
UNDECIDABLE = _Outcome("UNDECIDABLE")


# -- precision ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Tolerances:
    """How closely a law is judged in one precision.

    unit: on unit quantities (directions, reflectances); geom: relative to the scene's size;
    decide: how far from a boundary a case must be for its outcome to be judged; eps: the machine
    epsilon, which the laws multiply by each case's conditioning (1/cos θt at grazing
    transmission, the sliver factor of a thin triangle, scale/√disc near tangency)."""

    precision: str
    eps: float
    unit: float
    geom: float
    decide: float
    bary_factor: float  # how many rounding bounds a barycentric may be off

    def conditioned(self, base, condition, limit=1e-2):
        """base + 8·eps·condition, or None where the rounding alone exceeds `limit` (undecidable)."""
        extra = 8.0 * self.eps * condition
        return None if extra > limit else base + extra


PRECISIONS = {
    "float64": Tolerances("float64", float(np.finfo(np.float64).eps), unit=1e-6, geom=1e-7, decide=1e-9,
                          bary_factor=1e4),
    "float32": Tolerances("float32", float(np.finfo(np.float32).eps), unit=64 * float(np.finfo(np.float32).eps),
                          geom=16 * float(np.finfo(np.float32).eps), decide=64 * float(np.finfo(np.float32).eps),
                          bary_factor=8.0),
}


def tolerances(precision):
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
    return PRECISIONS[precision]


def rounded(value, precision):
    """value with its floats rounded to `precision` (float64 arrays and floats still): what a
    float32 implementation can be handed."""
    if precision == "float64" or value is None or isinstance(value, (bool, str, int, np.integer)):
        return value
    if isinstance(value, float):
        return float(np.float32(value))
    if isinstance(value, np.ndarray):
        return value.astype(np.float32).astype(np.float64) if value.dtype.kind == "f" else value
    if hasattr(value, "rounded"):  # a Mesh
        return value.rounded(precision)
    if isinstance(value, (tuple, list)):
        return type(value)(rounded(v, precision) for v in value)
    return value


# -- the implementation under test ----------------------------------------------------------------

@dataclass
class Call:
    """One call the law made: arguments, and the answer (or why there was none)."""

    function: str
    args: tuple
    got: object = None
    error: str = None

    def signature(self):
        names = [name for name, _ in SIGNATURES[self.function]]
        return f"{self.function}({', '.join(names)})"


class Subject:
    """The implementation under test as seen by a law: a call by name, recorded, with every way of
    failing (an exception, a crash, a hang) turned into a Violation that says so.

    `tol` holds the tolerances of `precision`; in float32 every argument is rounded to float32
    before the call."""

    def __init__(self, functions, precision="float64"):
        self.functions = dict(functions)
        self.calls = []
        self.process_failures = 0  # crashes and hangs: the check stops shrinking after a few
        self.precision = precision
        self.tol = tolerances(precision)

    def __getattr__(self, name):
        if name in SIGNATURES:
            return lambda *args: self.call(name, *args)
        raise AttributeError(name)

    def call(self, name, *args):
        fn = self.functions.get(name)
        args = tuple(rounded(_copy(a), self.precision) for a in args)
        record = Call(name, args)
        self.calls.append(record)
        if fn is None:
            record.error = "not defined"
            raise Violation(f"{name} is not defined")
        try:
            with np.errstate(all="ignore"):
                value = fn(*(_copy(a) for a in args))  # copies: the code may change its arguments in place
        except CallFailed as exc:
            record.error = escape(exc.message)
            if exc.restarted:
                self.process_failures += 1
            raise Violation(f"{record.signature()} {record.error}") from None
        except (Exception, SystemExit) as exc:
            record.error = escape(f"{type(exc).__name__}: {exc}")
            raise Violation(f"{record.signature()} raised {record.error}") from None
        record.got = value
        return value


def _copy(a):
    return a.copy() if isinstance(a, np.ndarray) else a


def implementation_functions(impl):
    """name → callable for the contract's functions that `impl` (module, object or mapping) defines."""
    if hasattr(impl, "keys") and hasattr(impl, "__getitem__"):
        return {name: impl[name] for name in FUNCTIONS if name in impl and callable(impl[name])}
    return {name: getattr(impl, name) for name in FUNCTIONS if callable(getattr(impl, name, None))}


# -- text a report may show -----------------------------------------------------------------------

def escape(text, limit=REPORT_TEXT_LIMIT):
    """`text` with every control or invisible character written as an escape (\\x1b, \\n, \\u202e)
    and at most `limit` characters: what a student wrote cannot move the cursor or fake a line."""
    text = str(text)
    out = "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in text)
    if len(out) > limit:
        out = out[:limit] + f"… ({len(out) - limit} more characters)"
    return out


def fmt_apart(a, b):
    """Two numbers with the fewest significant digits (7 at least, 17 at most) that tell them apart."""
    a, b = float(a), float(b)
    for digits in range(7, 18):
        sa, sb = f"{a:.{digits}g}", f"{b:.{digits}g}"
        if sa != sb:
            return sa, sb
    return sa, sb


def fmt(x):
    """A number or vector for a message: 7 significant digits; anything else escaped and capped."""
    if x is None:
        return "None"
    if isinstance(x, (float, int, np.floating, np.integer)) and not isinstance(x, bool):
        return f"{float(x):.7g}"
    if isinstance(x, np.ndarray) and x.dtype.kind in "fiu":
        head = ", ".join(f"{float(v):.7g}" for v in x.ravel()[:16])  # a huge answer is shown by its start
        return escape(f"[{head}{', …' if x.size > 16 else ''}]")
    if isinstance(x, (tuple, list)):
        return escape("(" + ", ".join(fmt(v) for v in x[:16]) + (", …" if len(x) > 16 else "") + ")")
    try:
        return escape(repr(x))
    except Exception:  # a student's object whose repr raises
        return f"<a {escape(type(x).__name__, 60)}>"


# -- reading answers ------------------------------------------------------------------------------

def _numbers(value, what):
    """value as a float64 array, or Violation saying what it is instead."""
    if isinstance(value, (str, bytes, dict, bool)) or value is None:
        raise Violation(f"{what} returned {fmt(value)}, not numbers")
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise Violation(f"{what} returned {fmt(value)}, not numbers") from None
    return array


def as_vector(value, what, allow_none=False):
    """A finite vector of shape (3,) (or None where `allow_none`)."""
    if value is None:
        if allow_none:
            return None
        raise Violation(f"{what} returned None, expected a vector of 3 numbers")
    array = _numbers(value, what)
    if array.shape != (3,):
        raise Violation(f"{what} returned shape {array.shape}, expected a vector of shape (3,): {fmt(array)}")
    if not np.all(np.isfinite(array)):
        raise Violation(f"{what} returned {fmt(array)}: NaN or infinity")
    return array


def as_scalar(value, what, allow_none=False):
    """A finite float (or None where `allow_none`)."""
    if value is None:
        if allow_none:
            return None
        raise Violation(f"{what} returned None, expected a number")
    array = _numbers(value, what)
    if array.shape != ():
        raise Violation(f"{what} returned shape {array.shape}, expected a single number: {fmt(array)}")
    x = float(array)
    if not math.isfinite(x):
        raise Violation(f"{what} returned {x}: NaN or infinity")
    return x


def as_hit(value, what):
    """intersect_triangle's answer: None or (t, u, v), three finite numbers."""
    if value is None:
        return None
    array = _numbers(value, what)
    if array.shape != (3,):
        raise Violation(f"{what} returned shape {array.shape}, expected (t, u, v) or None: {fmt(array)}")
    if not np.all(np.isfinite(array)):
        raise Violation(f"{what} returned {fmt(array)}: NaN or infinity (a miss is None)")
    return tuple(float(x) for x in array)


def as_mesh_hit(value, what, faces):
    """intersect_mesh's answer: None or (t, face, u, v), face a whole index into `faces`."""
    if value is None:
        return None
    array = _numbers(value, what)
    if array.shape != (4,):
        raise Violation(f"{what} returned shape {array.shape}, expected (t, face, u, v) or None: {fmt(array)}")
    if not np.all(np.isfinite(array)):
        raise Violation(f"{what} returned {fmt(array)}: NaN or infinity (a miss is None)")
    t, face, u, v = (float(x) for x in array)
    if face != int(face) or not 0 <= face < faces:
        raise Violation(f"{what} returned face {fmt(face)}, not the index of one of the mesh's {faces} faces")
    return t, int(face), u, v


def as_distance(value, what):
    """intersect_sphere's answer: None or a finite t > 0."""
    if value is None:
        return None
    t = _numbers(value, what)
    if t.shape != ():
        raise Violation(f"{what} returned shape {t.shape}, expected a number t or None: {fmt(t)}")
    t = float(t)
    if not math.isfinite(t):
        raise Violation(f"{what} returned t = {t}: a miss is None, not NaN or infinity")
    if t <= 0:
        raise Violation(f"{what} returned t = {fmt(t)} ≤ 0: the hit must lie ahead of the origin (t > 0); "
                        "a miss is None")
    return t


def require(condition, message):
    if not condition:
        raise Violation(message)


# -- the registry of laws -------------------------------------------------------------------------

@dataclass(frozen=True)
class Property:
    """One law an implementation must obey: `check(subject, **example)` over `strategy`'s examples.

    tier: "required" or "robustness"; examples: a fixed number (a closed form has one), None for
    --max-examples; cover: a function giving the law's fixed `(clause, example)` list
    (validators/cover.py), run before the random examples on every seed."""

    function: str
    name: str
    statement: str
    strategy: object
    check: Callable = field(repr=False)
    examples: int = None
    tier: str = REQUIRED
    cover: Callable = field(default=None, repr=False)

    def cover_examples(self):
        return tuple(self.cover()) if self.cover is not None else ()

    def min_exercised(self, max_examples):
        """How many examples must exercise the law before it counts as tested."""
        if self.examples is not None:
            return 1
        return max(1, min(10, max_examples // 10))


PROPERTIES = []


def law(function, name, statement, strategy, examples=None, tier=REQUIRED, cover=None):
    def register(check):
        PROPERTIES.append(Property(function, name, statement, strategy, check, examples, tier, cover))
        return check

    return register


def properties_of(function, strict=True):
    """The laws of `function`: all of them (strict), or the required tier alone."""
    return [p for p in PROPERTIES if p.function == function and (strict or p.tier == REQUIRED)]
