"""The README's quick start after install, timed: `gi-oracle render cornell_box --method radiosity`
then `gi-oracle grade ... --method radiosity`, first with an empty cache (cold), then again (warm).

    python -m gi_oracle.benchmarks.quickstart [--cache DIR] [--json R.json]

Each command runs as a user runs it (a fresh process of this interpreter's gi-oracle, no flags) in a
scratch folder, with $GI_ORACLE_CACHE pointing at an empty folder for the cold run. The goal: both
commands under 60 s cold on 2 cores, the warm run under a third of the cold one. The machine's load
average is printed with the figures: time it on a quiet machine.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COMMANDS = (("render", ["render", "cornell_box", "--method", "radiosity", "-o", "cornell.exr", "--no-progress"]),
            ("grade", ["grade", "--image", "cornell.exr", "--scene", "cornell_box", "--method", "radiosity"]))


def run_once(cache, folder):
    """{command: wall seconds} of the quick start's commands, in order."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "XLA_", "GI_ORACLE_"))}
    env["GI_ORACLE_CACHE"] = str(cache)
    out = {}
    for name, argv in COMMANDS:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "gi_oracle", *argv], cwd=folder, env=env, capture_output=True,
                              text=True)
        out[name] = time.perf_counter() - t0
        if done.returncode != 0:
            raise SystemExit(f"gi-oracle {name} failed ({done.returncode}): {done.stderr[-2000:]}")
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m gi_oracle.benchmarks.quickstart", description=__doc__.splitlines()[0])
    parser.add_argument("--cache", default=None, help="the cache folder to empty and fill (default: a new temporary one)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    cache = Path(args.cache or tempfile.mkdtemp(prefix="gi-oracle-quickstart-cache-"))
    shutil.rmtree(cache, ignore_errors=True)
    folder = tempfile.mkdtemp(prefix="gi-oracle-quickstart-")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores; cache {cache}")
    runs = {}
    for label in ("cold", "warm"):
        runs[label] = run_once(cache, folder)
        total = sum(runs[label].values())
        print(f"{label}: " + ", ".join(f"{k} {v:.1f} s" for k, v in runs[label].items()) + f", both {total:.1f} s",
              flush=True)
    ratio = sum(runs["warm"].values()) / sum(runs["cold"].values())
    print(f"warm / cold = {ratio:.2f}; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} after the run")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "warm_over_cold": ratio, "load_average": os.getloadavg()},
                                              indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
