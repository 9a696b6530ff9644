"""Device programs kept across processes, so that a second run neither traces, lowers nor compiles them.

`gi_oracle.runtime.configure()` makes these the makers of the oracle's programs
(`reference.execution`). JAX's persistent compilation cache keeps XLA's compiled code, but every
process still traces the Python function and lowers it to StableHLO before it can look the code up.
`persistent_jit` keeps, in a `programs` folder beside the compilation cache, two files per program:
- the lowered program itself (`jax.export`, serialised, `.jaxexport`), keyed by everything the
  program depends on: the function's name and static options, the arguments' tree, shapes and
  dtypes, the JAX version, the backend, 64-bit mode and a fingerprint of the oracle's and the
  runtime's source files;
- the compiled executable of that program (`jax.experimental.serialize_executable`, `.jaxexe`),
  keyed by the same and by what the machine code depends on besides: XLA's flags, jaxlib's
  version, the devices it runs on (ids, kind, platform version) and the CPU's model and features.
A warm process loads the executable and calls it: nothing is traced, lowered or looked up. Without
the executable file (another machine, a first run) the exported program is deserialised and
compiled, and its executable written; without that either, the function is exported first. That
compilation is XLA's own, not a copy from JAX's cache (a CPU executable from the cache
re-serialises without its functions: `_fresh_options`), so a program whose executable file is new
compiles once more even where JAX's cache has it. A one-device program has an executable per
device its arguments lie on (radiosity's kernels run one per device); a call whose arguments do
not fit the executable's shardings runs the exported program under `jax.jit` as before.

Cold or warm, cached on disk or not, the program that runs is the exported one (`Exported.call`
under `jax.jit` or `jax.pmap`, or the executable XLA compiled from exactly that), so the numbers
are the same bit for bit whichever way it was obtained (tests/test_programs.py). A function that
cannot be exported runs as plain `jax.jit`. The files are the user's own cache: like JAX's, they
are loaded without checks that a stranger's file would need (a pickle of XLA's executable).
"""

import functools
import os
import threading
from pathlib import Path

import jax

from gi_oracle import cache
from gi_oracle.cache import fingerprint
from gi_oracle.reference.execution import describe  # noqa: F401  (names as the runtime spells them)
from gi_oracle.reference.execution.devices import deal, replicate, undeal  # noqa: F401

PROGRAMS = cache.Cache("programs", version=1)  # bumped when what a kept program file holds changes
_lock = threading.Lock()
_make_lock = threading.Lock()  # a program's jitted fallback, made on its first mismatched call
_programs = {}  # key -> jitted callable over the flat leaves


@functools.lru_cache(maxsize=1)
def oracle_fingerprint() -> str:
    """The fingerprint of the oracle's sources (reference/): a kept program changes when they do."""
    import gi_oracle.reference

    return fingerprint(Path(gi_oracle.reference.__file__).resolve().parent)


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """The fingerprint of the runtime's sources (gi_oracle/runtime/): a kept program changes when they do."""
    return fingerprint(Path(__file__).resolve().parent)


def program_folder():
    """Where exported programs are kept: beside JAX's compilation cache, None when there is none."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache).parent / "programs" if cache else None


def _key(name, static, tree, leaves):
    parts = [name, repr(static), str(tree), repr([(tuple(x.shape), str(x.dtype)) for x in leaves]),
             jax.__version__, jax.default_backend(), str(bool(jax.config.jax_enable_x64)), oracle_fingerprint(), source_fingerprint()]
    return cache.digest(*parts, version=PROGRAMS.version, length=40)


def _load(path):
    """The exported program kept in `path`; None when missing, damaged or from another version."""
    from jax import export

    return cache.read(path, lambda p: export.deserialize(bytearray(p.read_bytes())))


def _save(path, exported):
    try:
        data = exported.serialize()
    except ImportError:
        return  # no flatbuffers: the next run traces again
    _write(path, data)


def _write(path, data):
    cache.write(path, data)  # a read-only cache costs only the next run's tracing


def _cached(key, make):
    """The program of `key` in this process, made once (threads asking at once wait for the first)."""
    program = _programs.get(key)
    if program is None:
        listen()  # before the first compilation: whether XLA compiled it afresh is told by the count
        with _lock:
            program = _programs.get(key)
            if program is None:
                program = _programs[key] = make()
    return program


@functools.lru_cache(maxsize=1)
def _cpu_identity() -> str:
    """The CPU's model and features (XLA compiles for the host's instruction set)."""
    import platform

    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        wanted = [line for line in lines if line.startswith(("model name", "flags", "Features"))]
        text = "\n".join(dict.fromkeys(wanted))
    except OSError:
        text = ""
    return f"{platform.machine()}\n{platform.processor()}\n{text}"


def _executable_key(key, devices, in_axes):
    """`key` and what the compiled code depends on besides: XLA's flags, jaxlib, the devices, the CPU."""
    import jaxlib

    from .flags import configured_flags

    first = devices[0]
    parts = [key, repr(in_axes), configured_flags() or os.environ.get("XLA_FLAGS", ""), jaxlib.__version__,
             repr([d.id for d in devices]), repr([d.id for d in jax.devices()]), jax.process_count(),
             first.device_kind, first.client.platform_version, _cpu_identity()]
    return cache.digest(*parts, version=PROGRAMS.version, length=40)


def _load_executable(path, devices):
    """The compiled program kept in `path`, loaded onto `devices`; None when missing or unusable."""
    import pickle

    from jax.experimental import serialize_executable

    def load(p):  # the user's own cache folder: serialize_executable's format is a pickle
        serialized, in_tree, out_tree = pickle.loads(p.read_bytes())
        return serialize_executable.deserialize_and_load(serialized, in_tree, out_tree, execution_devices=devices)

    return cache.read(path, load)  # missing, damaged, from another jaxlib: compiled again


def _save_executable(path, compiled):
    import pickle

    try:
        from jax.experimental import serialize_executable

        data = pickle.dumps(serialize_executable.serialize(compiled))
    except Exception:  # noqa: BLE001 -- an executable XLA cannot serialise: the next run compiles it
        return
    _write(path, data)


class _Program:
    """A program over flat leaves: the compiled executable where the arguments fit it (its devices
    and shardings), else the exported program under jit/pmap, made when first needed."""

    def __init__(self, compiled, make):
        self._compiled, self._make, self._program = compiled, make, None

    def __call__(self, *leaves):
        compiled = self._compiled
        if compiled is not None:
            try:
                return compiled(*leaves)
            except (TypeError, ValueError):  # arguments on other devices: the jitted program places them
                self._compiled = None
        if self._program is None:
            with _make_lock:
                if self._program is None:
                    self._program = self._make()
        return self._program(*leaves)


def _program(name, static, fn, tree, leaves, in_axes=None, call_leaves=()):
    """The program of fn over flat leaves (shapes of one device's arguments): jax.jit of the exported
    form, or with `in_axes` (one entry per leaf) jax.pmap of it over the local devices, first called
    with `call_leaves`. Its exported form and its compiled executable are read from the program
    folder, or made now and written there (timed as the stage "programs" of gi_oracle.timings)."""
    from gi_oracle import timings

    with timings.within("programs"):
        return _made_program(name, static, fn, tree, leaves, in_axes, call_leaves)


def _made_program(name, static, fn, tree, leaves, in_axes, call_leaves):
    from jax import export

    def flat(*xs):
        return fn(*jax.tree_util.tree_unflatten(tree, xs))

    wrap = jax.jit if in_axes is None else functools.partial(jax.pmap, in_axes=tuple(in_axes))
    folder = program_folder()
    key = _key(name, static, tree, leaves)
    path = folder / f"{name}-{key}.jaxexport" if folder else None
    exported = _load(path) if path is not None and path.exists() else None
    if exported is None:
        try:
            exported = export.export(jax.jit(flat))(*[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves])
        except Exception:  # noqa: BLE001 -- not exportable: plain jit, the same computation
            return wrap(flat)
        if path is not None:
            _save(path, exported)
    if path is None or jax.process_count() > 1:
        # several processes (jax.distributed): pmap maps over every process's devices, a program that
        # this process's devices alone do not name; such programs are lowered as they come
        return wrap(exported.call)
    devices = jax.local_devices() if in_axes is not None else [_device_of(call_leaves)]
    executable = folder / f"{name}-{_executable_key(key, devices, in_axes)}.jaxexe"
    compiled = _load_executable(executable, devices) if executable.exists() else None
    if compiled is None:
        program = wrap(exported.call)
        fresh = _fresh_options(executable.stem)
        try:
            hits = _cache_hits[0]
            compiled = program.lower(*call_leaves).compile(compiler_options=fresh)
            if fresh is not None and _cache_hits[0] == hits:  # a fresh compile: its executable serialises whole
                _save_executable(executable, compiled)
        except Exception:  # noqa: BLE001 -- not compilable ahead of the call: jit/pmap as calls come
            return program
    return _Program(compiled, lambda: wrap(exported.call))


def _fresh_options(tag):
    """Compiler options under which XLA compiles the executable that is kept, not JAX's cache: a CPU
    executable that came out of JAX's cache serialises without its functions (jaxlib 0.10: NOT_FOUND
    "Function ... not found" when the reloaded copy runs). An option the CPU compiler never reads
    (the GPU autotuner's cache folder), set to `tag` (the executable's key), gives the compilation
    a key of its own in JAX's cache, so a new executable is compiled afresh, once. None where the
    backend is not the CPU or gi-oracle did not set XLA up (JAX had started before it: the
    environment may not say what XLA read, which the executable's key takes)."""
    from .flags import configured_flags

    if jax.default_backend() != "cpu" or configured_flags() is None:
        return None
    return {"xla_gpu_per_fusion_autotune_cache_dir": f"unused-on-cpu/gi-oracle/{tag}"}


def _count_cache_hit(event, **kwargs):
    if event == "/jax/compilation_cache/cache_hits":
        _cache_hits[0] += 1


_cache_hits = [0]
_listening = []


def listen():
    """Count JAX's compilation-cache hits from now on (once per process): `_made_program` keeps an
    executable only when XLA compiled it afresh."""
    with _lock:
        if not _listening:
            jax.monitoring.register_event_listener(_count_cache_hit)
            _listening.append(True)


def _device_of(leaves):
    """The one device a jitted call on `leaves` runs on: that of its committed arrays, else the default."""
    for x in leaves:
        if isinstance(x, jax.Array) and getattr(x, "committed", False):
            devices = x.sharding.device_set
            if len(devices) == 1:
                return next(iter(devices))
    return jax.local_devices()[0]


def persistent_jit(name, fn, static=()):
    """fn(*args), compiled once per argument shape (and device), its lowered and compiled forms kept
    across processes.

    `static` is what `fn` closes over that changes the program (its options); its repr must be the
    same in every process (no object addresses: see `describe`). Arguments are pytrees of arrays."""

    def call(*args):
        leaves, tree = jax.tree_util.tree_flatten(args)
        key = (name, static, tree, tuple((x.shape, x.dtype) for x in leaves),
               bool(jax.config.jax_enable_x64), _device_of(leaves).id)  # an executable runs on one device
        return _cached(key, lambda: _program(name, static, fn, tree, leaves, call_leaves=leaves))(*leaves)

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
        parts = [jax.tree_util.tree_leaves(a) for a in args]
        flat = [x for part in parts for x in part]
        in_axes = tuple(0 if m else None for part, m in zip(parts, split) for _ in part)
        tree = jax.tree_util.tree_structure(tuple(args))  # what the per-device leaves below unflatten to
        # the key from shapes and dtypes alone: the per-device stand-ins are made only for a new program
        key = (name, static, tree, tuple((x.shape[1:] if axis == 0 else x.shape, x.dtype) for x, axis in
                                         zip(flat, in_axes)),
               bool(jax.config.jax_enable_x64), in_axes, jax.local_device_count())

        def make():
            leaves = [jax.ShapeDtypeStruct(x.shape[1:], x.dtype) if axis == 0 else x for x, axis in zip(flat, in_axes)]
            return _program(name, static, fn, tree, leaves, list(in_axes), flat)

        return _cached(key, make)(*flat)

    return call
