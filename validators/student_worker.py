"""The worker process that runs a student's Python module for `gi-oracle check` (the student functions (docs/student_functions.md)).

    python -I -S -B student_worker.py --numpy FOLDER STUDENT.py

It runs in the student's sandbox (validators/sandbox.py), which shows this file alone of gi-oracle
(at /run/gi-oracle/student_worker.py): it must import nothing but the standard library and numpy.
-S: no site-packages (FOLDER, made by the sandbox, holds NumPy alone); -B: no bytecode is written
beside the student's file. It imports the module by path, says which
of the contract's functions it defines, then answers the JSON-lines protocol on stdin/stdout, one
call per line:

    → {"ready": true, "functions": ["reflect", ...]}         (or {"ready": false, "error": "...", "missing": M})
      ({"ready": false, "setup_error": "..."}: the sandbox gave no NumPy, the grader's fault)
    ← {"id": 1, "fn": "reflect", "args": [[0, 0, -1], [0, 0, 1]]}
    → {"id": 1, "result": [0, 0, 1]}                          (null for None)
    → {"id": 2, "error": "ZeroDivisionError: float division by zero (student.py, line 12)"}

Vectors arrive as numpy float64 arrays of shape (3,), scalars as floats. The student's own prints
go to stderr and stdin is /dev/null, so nothing the module prints can garble the protocol. The time
limit is kept by the parent (validators/student.py), the other limits by the sandbox.
"""

import importlib.util
import json
import os
import sys
import traceback

# The contract's functions and their arguments: "v" a vector of 3 floats, "s" a float.
SIGNATURES = {
    "reflect": (("d", "v"), ("n", "v")),
    "refract": (("d", "v"), ("n", "v"), ("n1", "s"), ("n2", "s")),
    "intersect_sphere": (("o", "v"), ("d", "v"), ("c", "v"), ("r", "s")),
    "intersect_triangle": (("o", "v"), ("d", "v"), ("v0", "v"), ("v1", "v"), ("v2", "v")),
    "shade_phong": (("n", "v"), ("l", "v"), ("v", "v"), ("ka", "v"), ("kd", "v"), ("ks", "v"),
                    ("ns", "s"), ("ambient", "v"), ("light", "v")),
    "fresnel_dielectric": (("cos_i", "s"), ("n1", "s"), ("n2", "s")),
    # for renderer authors: "m" a (V, 3) array of vertices, "f" a (F, 3) array of vertex indices
    "intersect_mesh": (("o", "v"), ("d", "v"), ("vertices", "m"), ("faces", "f")),
}
FUNCTIONS = tuple(SIGNATURES)
MAX_RESULT_NUMBERS = 64  # an answer is at most 4 numbers; anything far larger is refused, not sent


def decode_args(fn, args, np):
    """JSON arguments → numpy float64 vectors and Python floats, as the student functions (docs/student_functions.md) passes them."""
    signature = SIGNATURES[fn]
    if not isinstance(args, list) or len(args) != len(signature):
        raise ValueError(f"{fn} takes {len(signature)} arguments, the request has "
                         f"{len(args) if isinstance(args, list) else 'none'}")
    out = []
    for value, (name, kind) in zip(args, signature):
        if kind == "v":
            out.append(np.array(value, dtype=np.float64))
        elif kind == "m":
            out.append(np.array(value, dtype=np.float64).reshape(-1, 3))
        elif kind == "f":
            out.append(np.array(value, dtype=np.int64).reshape(-1, 3))
        else:
            out.append(float(value))
    return out


def encode_result(value, np):
    """A student's answer → JSON numbers, lists and null; anything else is refused with its type."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"returned a bool ({value}), not numbers")
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    if isinstance(value, (list, tuple)) or hasattr(value, "__array__"):
        array = np.asarray(value, dtype=object) if isinstance(value, (list, tuple)) else np.asarray(value)
        if array.size > MAX_RESULT_NUMBERS:
            raise TypeError(f"returned an array of shape {array.shape}, far more than 3 numbers")
        if array.dtype != object:
            if np.iscomplexobj(array):
                raise TypeError(f"returned complex numbers {array.tolist()}")
            if array.dtype.kind not in "fiu":
                raise TypeError(f"returned an array of dtype {array.dtype}, not numbers")
            return array.astype(np.float64).tolist()
        return [encode_result(v, np) for v in value]
    raise TypeError(f"returned a {type(value).__name__}, not numbers")


def describe_exception(exc, student_file):
    """'TypeError: message (student.py, line 12)': the innermost frame of the student's file."""
    where = ""
    frames = traceback.extract_tb(exc.__traceback__)
    for frame in reversed(frames):
        if os.path.abspath(frame.filename) == student_file:
            where = f" ({os.path.basename(frame.filename)}, line {frame.lineno})"
            break
    if isinstance(exc, SyntaxError) and exc.lineno is not None:
        where = f" ({os.path.basename(exc.filename or student_file)}, line {exc.lineno})"
    text = str(exc) if not isinstance(exc, SyntaxError) else (exc.msg or str(exc))
    return f"{type(exc).__name__}: {text}{where}"


def main(argv):
    numpy_path = None
    if len(argv) == 4 and argv[1] == "--numpy":  # -S: NumPy alone, from the folder the sandbox shows
        numpy_path, argv = argv[2], argv[:1] + argv[3:]
    if len(argv) != 2:
        print("usage: python -I -S -B student_worker.py [--numpy FOLDER] STUDENT.py", file=sys.stderr)
        return 2
    # keep the protocol on private descriptors; the student's prints go to stderr, its reads see EOF
    protocol_out = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    protocol_in = os.fdopen(os.dup(0), "r", encoding="utf-8")
    os.dup2(2, 1)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    sys.stdin = open(os.devnull, encoding="utf-8")

    def send(message):
        protocol_out.write(json.dumps(message) + "\n")
        protocol_out.flush()

    student_file = os.path.abspath(argv[1])
    if numpy_path:
        sys.path.insert(0, numpy_path)
    try:
        import numpy as np
    except BaseException as exc:  # the grader's setup, not the student's module: said apart
        send({"ready": False, "setup_error": f"{type(exc).__name__}: {exc}"})
        return 0
    try:
        sys.path.insert(0, os.path.dirname(student_file))  # the module may import its own helpers
        spec = importlib.util.spec_from_file_location("gi_oracle_student", student_file)
        if spec is None or spec.loader is None:
            raise ImportError(f"{student_file} is not a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules["gi_oracle_student"] = module
        spec.loader.exec_module(module)
    except BaseException as exc:  # SystemExit and KeyboardInterrupt in the module are its failure too
        missing = exc.name if isinstance(exc, ModuleNotFoundError) and isinstance(exc.name, str) else None
        send({"ready": False, "error": describe_exception(exc, student_file), "missing": missing})
        return 0
    functions = {name: getattr(module, name) for name in FUNCTIONS if callable(getattr(module, name, None))}
    send({"ready": True, "functions": list(functions)})

    for line in protocol_in:
        try:
            request = json.loads(line)
            call_id, fn, args = request["id"], request["fn"], request.get("args", [])
        except (ValueError, KeyError, TypeError):
            send({"id": None, "error": f"bad request line: {line[:200]!r}"})
            continue
        if fn not in functions:
            send({"id": call_id, "error": f"unknown function {fn!r}: the module does not define it"})
            continue
        try:
            decoded = decode_args(fn, args, np)
        except (ValueError, TypeError) as exc:
            send({"id": call_id, "error": f"bad arguments: {exc}"})
            continue
        try:
            result = functions[fn](*decoded)
        except BaseException as exc:  # a student's sys.exit() fails the call, not the worker
            send({"id": call_id, "error": describe_exception(exc, student_file)})
            continue
        try:
            payload = json.dumps({"id": call_id, "result": encode_result(result, np)})
        except (TypeError, ValueError) as exc:
            payload = json.dumps({"id": call_id, "error": str(exc)})
        protocol_out.write(payload + "\n")
        protocol_out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
