"""gi-oracle check: property-test a student's reflect, refract, intersect_sphere ... (contract §5, §6).

    gi-oracle check (STUDENT.py | --exec "CMD") [--functions f1,f2] [--max-examples N] [--seed S]
                    [--json R.json] [--gradescope results.json]

Exit 0 when every function checked passes, 1 when one fails (or the module does not import), 2 for
unusable input (no such file, an unknown function name, a command that cannot be run). The work is
done by gi_oracle.validators.check (properties), gi_oracle.validators.student (the protocol) and
gi_oracle.validators.sandbox (what the student's code may touch). The reports are written here, by
the grader alone, once every process of the student's is gone; the JSON report says under
"sandbox" what confined the student's code ("confined": false where nothing could).
"""

import json
import os
import sys

from .errors import UsageError, output_path

FUNCTIONS = ("reflect", "refract", "intersect_sphere", "intersect_triangle", "shade_phong", "fresnel_dielectric",
             "intersect_mesh")


def add_arguments(parser):
    parser.add_argument("student", nargs="?", metavar="STUDENT.py",
                        help="the student's Python module (run in a separate process)")
    parser.add_argument("--exec", metavar="CMD", dest="exec_command",
                        help='a program speaking the JSON-lines protocol on stdin/stdout, e.g. "./renderer --check"')
    parser.add_argument("--functions", metavar="f1,f2",
                        help="check only these (default: every function the submission defines): "
                             + ", ".join(FUNCTIONS))
    parser.add_argument("--max-examples", type=int, default=100, metavar="N",
                        help="hypothesis examples per property (default 100)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="seed of the examples: the same seed gives the same examples (default 0)")
    parser.add_argument("--precision", choices=("float64", "float32"), default="float64",
                        help="judge in float64 (default), or round the inputs to float32 first and judge with "
                             "float32's tolerances (cases float32 cannot decide are reported apart)")
    parser.add_argument("--strict", action="store_true",
                        help="require the robustness laws too (watertight edges and vertices of closed meshes), "
                             "which are advice by default")
    parser.add_argument("--json", metavar="R.json", help="write the full report as JSON")
    parser.add_argument("--gradescope", metavar="results.json", help="write Gradescope's results.json")
    parser.add_argument("--timeout", type=float, default=2.0, metavar="SECONDS",
                        help="time limit per call (default 2)")
    parser.add_argument("--startup-timeout", type=float, default=10.0, metavar="SECONDS",
                        help="extra time for the first call after the program (re)starts (default 10)")
    parser.add_argument("--memory-limit", type=int, default=4096, metavar="MiB",
                        help="memory of the student's sandbox, all its processes together where the OS allows a "
                             "cgroup (else each process), 0 for none (default 4096)")


def _functions(text):
    if text is None:
        return None
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in FUNCTIONS]
    if unknown or not names:
        raise UsageError(f"--functions: unknown function {', '.join(unknown) or '(none given)'}; "
                         f"choose from {', '.join(FUNCTIONS)}")
    return names


def run(args):
    functions = _functions(args.functions)
    if (args.student is None) == (args.exec_command is None):
        raise UsageError("give either a student module STUDENT.py or --exec \"CMD\" (exactly one)")
    if args.max_examples < 1:
        raise UsageError(f"--max-examples must be at least 1, not {args.max_examples}")
    if args.timeout <= 0 or args.startup_timeout < 0:
        raise UsageError("--timeout must be positive and --startup-timeout not negative")
    if args.memory_limit < 0:
        raise UsageError("--memory-limit must be 0 (none) or a number of MiB")
    json_path = output_path(args.json, "--json")
    gradescope_path = output_path(args.gradescope, "--gradescope")
    if args.student is not None:
        if not os.path.exists(args.student):
            raise UsageError(f"{args.student}: no such file")
        if not os.path.isfile(args.student):
            raise UsageError(f"{args.student} is not a file (a Python module is expected)")

    from gi_oracle.validators import check, student

    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(errors="replace")
    limits = {"time_limit": args.timeout, "memory_mb": args.memory_limit, "startup_s": args.startup_timeout}
    source = student.printable(args.student if args.student is not None else f"--exec {args.exec_command!r}")
    impl = None
    sandbox = None
    try:
        if args.student is not None:
            others = student.other_submissions(args.student)
            if others:
                print(f"warning: {', '.join(map(student.printable, others[:5]))}{' …' if len(others) > 5 else ''} "
                      "beside the module define functions of the contract, and the module can import them: "
                      "give each submission a folder of its own", file=sys.stderr, flush=True)
            try:
                impl = student.open_module(args.student, **limits)
            except student.StudentImportError as exc:
                result = check.failed_to_start(source, str(exc), functions, seed=args.seed,
                                               max_examples=args.max_examples, precision=args.precision,
                                               strict=args.strict)
        else:
            try:
                impl = student.open_program(args.exec_command, functions=functions, **limits)
            except student.StudentImportError as exc:
                raise UsageError(str(exc)) from None
        if impl is not None:
            sandbox = impl.sandbox
            if not sandbox["confined"]:
                print(_UNCONFINED.format(why=sandbox["why_unconfined"]), file=sys.stderr, flush=True)
            header = check.CheckResult(source, args.seed, args.max_examples, {}, precision=args.precision,
                                       strict=args.strict, sandbox=sandbox)
            print(check.format_header(header) + "\n", flush=True)
            result = check.check_implementation(
                impl, functions, max_examples=args.max_examples, seed=args.seed, source=source,
                precision=args.precision, strict=args.strict,
                on_function=lambda fr: print("\n".join(check.format_function(fr)), flush=True))
            print("\n" + check.format_summary(result))
        else:
            print(check.format_report(result))
    finally:
        if impl is not None:
            impl.close()  # every student process is gone before a report is opened
    if sandbox is None:
        from gi_oracle.validators import sandbox as sandboxes

        tool, why = sandboxes.bubblewrap()
        sandbox = {"confined": tool is not None, "tool": "bubblewrap" if tool else None, "why_unconfined": why}
    if json_path:
        _write(json_path, {**result.to_json(), "sandbox": sandbox})
    if gradescope_path:
        grades = check.gradescope(result)
        if not sandbox["confined"]:
            grades["output"] = "UNCONFINED: the student's code ran without a sandbox.\n" + grades["output"]
        _write(gradescope_path, grades)
    return 0 if result.passed else 1


_UNCONFINED = ("warning: UNCONFINED: no sandbox could be made ({why}); the student's code runs with your "
               "permissions, limited only by rlimits, and can read your files. The reports say \"unconfined\".")


def _write(path, data):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, ensure_ascii=False)
        f.write("\n")
