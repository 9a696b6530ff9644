"""Project-wide pytest options (kept cheap: nothing heavy is imported here)."""

import os
import tempfile
from pathlib import Path

# One persistent JAX compilation cache for every test process: the xdist workers and the CLI
# subprocesses compile the same functions, and most of the suite's time is compilation. Set before
# JAX is imported; subprocesses inherit it through the environment.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(tempfile.gettempdir()) / "gi-oracle-jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


def pytest_addoption(parser):
    parser.addoption("--regenerate-references", action="store_true", default=False,
                     help="rewrite tests/references/<scene>.exr from the oracle instead of comparing with them")
