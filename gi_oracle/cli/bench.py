"""gi-oracle bench intersect|render|radiosity [--backends ...] [--json R.json]: benchmarks, not tests."""

import importlib

MODULES = {
    "intersect": "gi_oracle.benchmarks.throughput",
    "render": "gi_oracle.benchmarks.path_bench",
    "radiosity": "gi_oracle.benchmarks.radiosity_bench",
}


def add_arguments(p):
    p.add_argument("what", choices=sorted(MODULES), help="which benchmark")
    p.add_argument("options", nargs="...", help="options of that benchmark (see gi-oracle bench WHAT -- --help)")


def run(args):
    module = importlib.import_module(MODULES[args.what])
    options = [o for o in args.options if o != "--"]
    return int(module.main(options) or 0)
