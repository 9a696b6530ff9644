"""How XLA runs the oracle in this process: host devices, vector width, and where compiled code is kept.

The oracle's fast configuration is set up whoever starts the process: the command line calls
`configure` before it imports JAX, and importing `gi_oracle.reference` calls it too, so a user's
own script that imports the oracle (having imported JAX itself or not) gets the same:
- one XLA host device per core (`--xla_force_host_platform_device_count`): `intersection.closest_hit`
  and `occluded`, called from Python, spread their rays over the devices, one program mapped over
  them, each share traced by one device; the hits are the same bit for bit on any count;
- 512-bit vectors where the CPU has them (`--xla_cpu_prefer_vector_width=512`): LLVM otherwise keeps
  to 256 bits on AVX-512 machines (the path tracer ran 15–20 % faster with it; ignored elsewhere);
- JAX's persistent compilation cache in $GI_ORACLE_CACHE/jax (default ~/.cache/gi-oracle/jax), where
  the process has none of its own, so a program compiles once per user rather than once per run.
XLA reads its flags when its CPU backend starts: once it has (the user ran a computation before
importing the oracle), nothing can be changed, and `describe` says so. A flag the user's own
XLA_FLAGS names is never changed, nor a compilation cache they chose.
"""

import os
import re
import sys
from pathlib import Path

DEVICE_FLAG = "--xla_force_host_platform_device_count"
VECTOR_FLAG = "--xla_cpu_prefer_vector_width"
VECTOR_WIDTH = 512

_state = {"configured_by": None, "xla_flags": None}  # who set the flags up ("gi-oracle", or None: JAX had
# started, or the user did) and the XLA_FLAGS XLA then read (programs.py keys compiled code by them)


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def cache_root(environ=os.environ) -> Path:
    """$GI_ORACLE_CACHE, else ~/.cache/gi-oracle: the user's cache (compiled programs, solutions, references)."""
    return Path(environ.get("GI_ORACLE_CACHE") or Path.home() / ".cache" / "gi-oracle")


def xla_flags(flags, devices=None):
    """XLA_FLAGS `flags` with the oracle's settings added where they are missing: `devices` host
    devices (replacing a count the flags hold) or, without it, one per core unless the flags name a
    count; 512-bit vectors unless the flags name a width."""
    flags = flags or ""
    if devices is not None:
        flags = re.sub(rf"{DEVICE_FLAG}=\S*", "", flags)
    if DEVICE_FLAG not in flags:
        flags = f"{flags} {DEVICE_FLAG}={devices or cores()}"
    if VECTOR_FLAG not in flags:
        flags = f"{flags} {VECTOR_FLAG}={VECTOR_WIDTH}"
    return " ".join(flags.split())


def backend_started() -> bool:
    """Whether JAX's backends exist in this process (then XLA has read its flags)."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - a JAX without the module: assume the worst
        return True
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else bool(getattr(xla_bridge, "_backends", {}))


def configure(environ=os.environ) -> bool:
    """The oracle's XLA flags and compilation cache for this process, where they can still be set
    (JAX's backend not started) and the user has not set them; True when they were set now or before."""
    if _state["configured_by"]:
        return True
    if backend_started():
        return False
    environ["XLA_FLAGS"] = xla_flags(environ.get("XLA_FLAGS", ""))
    _state["xla_flags"] = environ["XLA_FLAGS"]
    if "JAX_COMPILATION_CACHE_DIR" not in environ:
        folder = str(cache_root(environ) / "jax")
        if "jax" in sys.modules:  # imported before us: its config has read the environment already
            import jax

            if jax.config.jax_compilation_cache_dir is None:
                jax.config.update("jax_compilation_cache_dir", folder)
        else:
            environ["JAX_COMPILATION_CACHE_DIR"] = folder
    _state["configured_by"] = "gi-oracle"
    return True


def configured_flags():
    """The XLA_FLAGS XLA started with where gi-oracle set them up (before JAX's backend), else None:
    then the environment may no longer say what XLA read."""
    return _state["xla_flags"] if _state["configured_by"] else None


def describe() -> str:
    """One line: the devices, threads, vector width and compilation cache this process runs with."""
    import jax

    flags = os.environ.get("XLA_FLAGS", "")
    width = re.search(rf"{VECTOR_FLAG}=(\S+)", flags)
    who = ("set up by gi-oracle" if _state["configured_by"] else
           "JAX started before gi-oracle was imported: its own settings")
    backend = jax.default_backend()
    cache = jax.config.jax_compilation_cache_dir or "none"
    devices = jax.local_device_count()
    spread = ", a call's rays spread over them" if devices > 1 else ""
    return (f"XLA {backend}: {devices} device(s) on {cores()} core(s){spread}; "
            f"vector width {width.group(1) if width else 'default'}; compilation cache {cache} ({who})")
