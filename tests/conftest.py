"""Project-wide pytest options (kept cheap: JAX alone is imported here, to fix its device count)."""

import os
import tempfile
from pathlib import Path

import pytest

# One BLAS thread per test process, set before NumPy is first imported: the xdist workers are the
# parallelism, and two workers' BLAS threads each on two cores made the grading tests' least-squares
# fits several times slower (the class workers of `grade --class` run one thread for the same reason).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

# One persistent JAX compilation cache for every test process: the xdist workers and the CLI
# subprocesses compile the same functions, and most of the suite's time is compilation. Set before
# JAX is imported; subprocesses inherit it through the environment.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(tempfile.gettempdir()) / "gi-oracle-jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

# The tests that run in this process keep one XLA host device, as they were written for: the
# runtime's configure() would otherwise give the process one device per core (gi_oracle.runtime), and
# tests that count a share's pixels assume one. Multi-device behaviour is tested in subprocesses with
# the count they name. The oracle's runtime sets up XLA here, the count aside, as it does in every
# process the tests start (the same vector width: on an AVX-512 CPU an image then does not depend on
# which process traced it), JAX's backend is started, and XLA_FLAGS put back, so the CLI subprocesses
# the tests start still get their own settings (one device per core).
_flags = os.environ.get("XLA_FLAGS")
if "--xla_force_host_platform_device_count" not in (_flags or ""):
    os.environ["XLA_FLAGS"] = f"{_flags or ''} --xla_force_host_platform_device_count=1".strip()
    import jax  # noqa: E402

    from gi_oracle import runtime  # noqa: E402

    runtime.configure()
    jax.devices()
    if _flags is None:
        del os.environ["XLA_FLAGS"]
    else:
        os.environ["XLA_FLAGS"] = _flags


def pytest_addoption(parser):
    parser.addoption("--regenerate-references", action="store_true", default=False,
                     help="rewrite tests/references/<scene>.exr from the oracle instead of comparing with them")


CROWDED_MB = 300  # more than a submission's folder may hold (validators.sandbox.Limits.submission_mb)


@pytest.fixture(autouse=True)
def _run_from_a_crowded_folder_of_its_own(tmp_path_factory, monkeypatch):
    """Every test starts in a folder of its own that holds more than a submission may (as the clone
    does when a newcomer's venv is inside it): a test that reads, writes or copies the folder it is
    run from fails here, wherever the suite is started."""
    folder = tmp_path_factory.mktemp("cwd")
    with open(folder / "crowded.bin", "wb") as f:
        f.truncate(CROWDED_MB << 20)  # sparse: no disk used
    monkeypatch.chdir(folder)
