"""A student program speaking the JSON-lines protocol of docs/student_functions.md §Protocol, with a fault chosen on the command line.

    python exec_program.py MODE

MODE "correct": reflect and fresnel_dielectric answer correctly, every other function is unknown.
MODE hang | crash | segfault | garbage | nan | shape | memory: reflect has that fault,
fresnel_dielectric stays correct (the check must go on past the fault).
MODE "all": a different fault in each of the six functions.
"""

import json
import math
import os
import signal
import sys
import time


def reflect(d, n):
    dn = sum(a * b for a, b in zip(d, n))
    return [a - 2.0 * dn * b for a, b in zip(d, n)]


def fresnel_dielectric(cos_i, n1, n2):
    sin_t2 = (n1 / n2) ** 2 * (1.0 - cos_i * cos_i)
    if sin_t2 >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin_t2)
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)
    return 0.5 * (rs * rs + rp * rp)


def fault(kind, call_id, request_fn):
    """Misbehave as `kind`; return the line to print (None: print nothing)."""
    if kind == "hang":
        time.sleep(3600)
    if kind == "crash":
        raise RuntimeError("boom: an uncaught exception ends the program")
    if kind == "segfault":
        os.kill(os.getpid(), signal.SIGSEGV)
    if kind == "garbage":
        return "the answer is 42"
    if kind == "nan":
        return json.dumps({"id": call_id, "result": float("nan") if request_fn == "fresnel_dielectric"
                           else [float("nan")] * 3})
    if kind == "shape":
        return json.dumps({"id": call_id, "result": [1.0, 2.0]})
    if kind == "memory":
        hoard = bytearray(64 << 30)  # 64 GiB
        return json.dumps({"id": call_id, "result": [len(hoard)] * 3})
    raise ValueError(kind)


ALL = {"reflect": "hang", "refract": "crash", "intersect_sphere": "garbage",
       "intersect_triangle": "memory", "shade_phong": "shape", "fresnel_dielectric": "nan"}


def main():
    mode = sys.argv[1]
    for line in sys.stdin:
        request = json.loads(line)
        call_id, fn, args = request["id"], request["fn"], request["args"]
        kind = ALL.get(fn) if mode == "all" else (mode if fn == "reflect" and mode != "correct" else None)
        if kind is not None:
            out = fault(kind, call_id, fn)
        elif fn == "reflect":
            out = json.dumps({"id": call_id, "result": reflect(*args)})
        elif fn == "fresnel_dielectric":
            out = json.dumps({"id": call_id, "result": fresnel_dielectric(*args)})
        else:
            out = json.dumps({"id": call_id, "error": f"unknown function {fn}"})
        print(out, flush=True)


if __name__ == "__main__":
    main()
