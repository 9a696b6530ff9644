"""gi-oracle bench intersect|rays|score|render|radiosity [options]: benchmarks, not tests.

`intersect` runs the engines side by side on the same rays; `rays` writes a ray set (.npz) any
program can read, and `score` scores another engine's answers to it (see gi_oracle.benchmarks.throughput).
"""

import importlib

MODULES = {
    "intersect": ("gi_oracle.benchmarks.throughput", "main"),
    "rays": ("gi_oracle.benchmarks.throughput", "rays_main"),
    "score": ("gi_oracle.benchmarks.throughput", "score_main"),
    "render": ("gi_oracle.benchmarks.path_bench", "main"),
    "radiosity": ("gi_oracle.benchmarks.radiosity_bench", "main"),
}


def add_arguments(p):
    p.add_argument("what", choices=sorted(MODULES), help="which benchmark")
    p.add_argument("options", nargs="...", help="options of that benchmark (see gi-oracle bench WHAT -- --help)")


def run(args):
    module, function = MODULES[args.what]
    options = [o for o in args.options if o != "--"]
    return int(getattr(importlib.import_module(module), function)(options) or 0)
