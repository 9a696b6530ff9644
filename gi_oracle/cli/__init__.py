"""The `gi-oracle` command: a thin layer over the library (contract §5).

Exit codes: 0 success, 1 a check failed, 2 unusable input. Every error is one message on stderr,
never a traceback (set GI_ORACLE_DEBUG=1 to see one). Each subcommand lives in its own module
`gi_oracle.cli.<name>` with `add_arguments(parser)` and `run(args) -> int`; heavy imports (JAX,
pyvista) happen inside `run`, so `gi-oracle --help` is instant.
"""

import argparse
import importlib
import os
import sys

from .errors import exit_code

COMMANDS = {
    "render": "render a scene to an image (EXR, PNG, PFM, PPM)",
    "scenes": "list the bundled scenes",
    "tree": "show one pixel's ray tree in 3-D (pyvista), or write it as JSON / VTK",
    "radiosity": "solve a scene by radiosity and write the coloured mesh or a view",
    "check": "property-test a student's reflect, refract, intersect_sphere ... functions",
    "grade": "score a student's image against the oracle and say what is wrong",
    "bench": "measure throughput: intersect, render, radiosity",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser():
    parser = _Parser(prog="gi-oracle", description="A verified reference renderer for global illumination.")
    from gi_oracle import __version__

    parser.add_argument("--version", action="version", version=f"gi-oracle {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, help_text in COMMANDS.items():
        module = importlib.import_module(f"gi_oracle.cli.{name}")
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args._run(args)
        return int(code or 0)
    except KeyboardInterrupt:
        print("gi-oracle: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # an internal error is still one line, never a traceback
        code = exit_code(e)
        if code is not None:
            print(f"gi-oracle {args.command}: {e}", file=sys.stderr)
            return code
        if os.environ.get("GI_ORACLE_DEBUG"):
            raise
        print(f"gi-oracle {args.command}: internal error: {type(e).__name__}: {e} "
              "(set GI_ORACLE_DEBUG=1 for the traceback)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
