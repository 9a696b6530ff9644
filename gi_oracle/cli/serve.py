"""gi-oracle serve [--idle-timeout MIN] | --status | --stop

A resident process that renders the `gi-oracle render` commands of this user and install while it
runs, so that they start no JAX of their own (gi_oracle.runtime.resident says which commands, and how).
It runs in the foreground, a line per command on stderr; `gi-oracle serve &` keeps it in the
background of a shell, `--stop` ends it, and so does an idle hour (--idle-timeout).
"""

import contextlib
import io
import sys

from .errors import UsageError

IDLE_TIMEOUT_MIN = 60.0


def add_arguments(p):
    p.add_argument("--idle-timeout", type=float, default=IDLE_TIMEOUT_MIN, metavar="MIN",
                   help=f"end after this many minutes without a command (default {IDLE_TIMEOUT_MIN:g})")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--status", action="store_true", help="say whether a resident process runs, and what it did")
    what.add_argument("--stop", action="store_true", help="end the resident process")


def run(args):
    from gi_oracle.runtime import resident

    from . import main

    path = resident.socket_path()
    if args.status:
        found = resident.status(path)
        if found is None:
            print(f"gi-oracle serve: none running ({path})")
            return 1
        same = "this install" if found.get("fingerprint") == resident.install_fingerprint() else \
            "another version of the files: commands run where they are started"
        state = "busy" if found.get("busy") else "idle"
        print(f"gi-oracle serve: pid {found.get('pid')}, {state}, {found.get('served')} command(s) served, "
              f"{same} ({path})")
        return 0
    if args.stop:
        if resident.stop(path):
            print("gi-oracle serve: stopped")
            return 0
        print(f"gi-oracle serve: none running ({path})")
        return 1
    if not args.idle_timeout > 0:
        raise UsageError(f"--idle-timeout must be a positive number of minutes, not {args.idle_timeout}")
    _warm_up()
    server = resident.Server(path, run=main, parse=_parse, idle_s=args.idle_timeout * 60)
    try:
        server.listen()
    except OSError as e:
        raise UsageError(str(e)) from None
    print(f"gi-oracle serve: rendering this user's `gi-oracle render` commands ({path}); "
          "Ctrl-C or `gi-oracle serve --stop` ends it", file=sys.stderr, flush=True)
    server.serve()
    return 0


def _warm_up():
    """What every render imports and starts, done before the first command comes."""
    import jax

    jax.devices()
    import gi_oracle.images  # noqa: F401
    import gi_oracle.reference.render  # noqa: F401
    import gi_oracle.scenes.loader  # noqa: F401


def _parse(argv):
    """The command line as the command will read it; None where it does not parse (the command then
    says why, there)."""
    from . import build_parser

    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        try:
            return build_parser().parse_args(argv)
        except SystemExit:
            return None
