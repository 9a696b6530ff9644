"""Device programs kept across processes, so that a second run neither traces nor lowers them.

JAX's persistent compilation cache (which the command line turns on) keeps XLA's compiled code,
but every process still traces the Python function and lowers it to StableHLO before it can look
the code up: for the path tracer that was 0.5–0.7 s of a 4 s command. `persistent_jit` keeps the
lowered program itself (`jax.export`, serialised) in a `programs` folder beside the compilation
cache, keyed by everything the program depends on: the function's name and static options, the
arguments' tree, shapes and dtypes, the JAX version, the backend, 64-bit mode and a fingerprint of
the oracle's source files. A process that finds the file deserialises it and goes straight to the
compilation cache.

Cold or warm, cached on disk or not, the program that runs is the exported one (`Exported.call`
under `jax.jit`), so the numbers are the same bit for bit whichever way it was obtained. A function
that cannot be exported runs as plain `jax.jit`.
"""

import functools
import hashlib
import os
import tempfile
import threading
from pathlib import Path

import jax

_lock = threading.Lock()
_programs = {}  # key -> jitted callable over the flat leaves


def fingerprint(root) -> str:
    """A hash of the names and contents of the Python files under `root`."""
    h = hashlib.sha256()
    root = Path(root)
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """The fingerprint of the oracle's sources (reference/): a program changes when they do."""
    return fingerprint(Path(__file__).resolve().parent)


def program_folder():
    """Where exported programs are kept: beside JAX's compilation cache, None when there is none."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache).parent / "programs" if cache else None


def _key(name, static, tree, leaves):
    parts = [name, repr(static), str(tree), repr([(tuple(x.shape), str(x.dtype)) for x in leaves]),
             jax.__version__, jax.default_backend(), str(bool(jax.config.jax_enable_x64)), source_fingerprint()]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:40]


def _load(path):
    from jax import export

    try:
        return export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # noqa: BLE001 -- unreadable, damaged (flatbuffers raises struct.error, IndexError ...)
        return None  # or from another version: made again


def _save(path, exported):
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
        with os.fdopen(fd, "wb") as f:
            f.write(exported.serialize())
        os.replace(tmp, path)  # atomic: a concurrent reader sees the whole file or none
    except (OSError, ImportError):
        pass  # a read-only cache (or no flatbuffers) costs only the next run's tracing


def _cached(key, make):
    """The program of `key` in this process, made once (threads asking at once wait for the first)."""
    program = _programs.get(key)
    if program is None:
        with _lock:
            program = _programs.get(key)
            if program is None:
                program = _programs[key] = make()
    return program


def _program(name, static, fn, tree, leaves, in_axes=None):
    """The program of fn over flat leaves (shapes of one device's arguments): jax.jit of the exported
    form, or with `in_axes` (one entry per leaf) jax.pmap of it over the local devices."""
    from jax import export

    def flat(*xs):
        return fn(*jax.tree_util.tree_unflatten(tree, xs))

    wrap = jax.jit if in_axes is None else functools.partial(jax.pmap, in_axes=tuple(in_axes))
    folder = program_folder()
    path = folder / f"{name}-{_key(name, static, tree, leaves)}.jaxexport" if folder else None
    exported = _load(path) if path is not None and path.exists() else None
    if exported is None:
        try:
            exported = export.export(jax.jit(flat))(*[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves])
        except Exception:  # noqa: BLE001 -- not exportable: plain jit, the same computation
            return wrap(flat)
        if path is not None:
            _save(path, exported)
    return wrap(exported.call)


def describe(f) -> str:
    """A function's name (partial applications with their arguments) that every process spells alike."""
    if isinstance(f, functools.partial):
        return f"{describe(f.func)}{tuple(describe(a) if callable(a) else a for a in f.args)!r}{f.keywords!r}"
    return f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', repr(f))}"


def persistent_jit(name, fn, static=()):
    """fn(*args), compiled once per argument shape, its lowered form kept across processes.

    `static` is what `fn` closes over that changes the program (its options); its repr must be the
    same in every process (no object addresses: see `describe`). Arguments are pytrees of arrays."""

    def call(*args):
        leaves, tree = jax.tree_util.tree_flatten(args)
        key = (name, static, tree, tuple((tuple(x.shape), str(x.dtype)) for x in leaves),
               bool(jax.config.jax_enable_x64))
        return _cached(key, lambda: _program(name, static, fn, tree, leaves))(*leaves)

    return call


def persistent_pmap(name, fn, static=(), mapped=(1,)):
    """fn(*args) on every local device at once by jax.pmap: one compilation for all the devices
    (a program per device compiles once per device). The positional arguments at `mapped` (None:
    all of them) carry a leading axis of one entry per device (`replicate` makes one), the others
    go to every device whole. Each device runs the program `persistent_jit` keeps for one device's
    arguments (the same exported file), so a pixel gets the same value either way
    (tests/test_programs.py)."""

    def call(*args):
        split = [mapped is None or i in mapped for i in range(len(args))]
        one = [jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), a) if m else a
               for a, m in zip(args, split)]
        leaves, tree = jax.tree_util.tree_flatten(tuple(one))
        in_axes = [0 if m else None for a, m in zip(args, split) for _ in jax.tree_util.tree_leaves(a)]
        key = (name, static, tree, tuple((tuple(x.shape), str(x.dtype)) for x in leaves),
               bool(jax.config.jax_enable_x64), tuple(in_axes), jax.local_device_count())
        return _cached(key, lambda: _program(name, static, fn, tree, leaves, in_axes))(*jax.tree_util.tree_leaves(args))

    return call


def replicate(tree):
    """A copy of a pytree on every local device, in the form persistent_pmap's mapped arguments
    take (a leading axis of one entry per device, one entry on each device): placed once, where an
    argument given whole is copied to the devices again at every call (16 MB: 3.2 ms a call
    against 0.18 ms, measured on 2 devices)."""
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = jax.local_devices()
    sharding = NamedSharding(Mesh(np.array(devices), ("devices",)), PartitionSpec("devices"))
    return jax.tree_util.tree_map(
        lambda x: jax.device_put(np.broadcast_to(np.asarray(x), (len(devices),) + np.shape(x)), sharding), tree)
