"""How the oracle's programs are made and fed: the maths names a program, this module compiles it.

A program is named by `jit(name, fn, static)` (one device) or `pmap(name, fn, static, mapped)`
(one copy per local device, the `mapped` positional arguments with a leading axis of one entry per
device); `static` is what `fn` closes over that changes the program. By default they are
`jax.jit` and `jax.pmap` of `fn`, and JAX runs as the caller set it up: importing the oracle
changes nothing in the process. `gi_oracle.runtime.configure()` installs the runtime's makers
(gi_oracle/runtime/programs.py: the same computation, its compiled form kept across processes).
`deal`, `undeal` and `replicate` share rows and a scene out to the devices.
"""

import functools

import numpy as np


_plain = {}  # (name, static, mapped) -> the jitted or pmapped function: a name and its options are one program


def plain_jit(name, fn, static=()):
    """fn under `jax.jit`."""
    import jax

    key = (name, static, "jit")
    if key not in _plain:
        _plain[key] = jax.jit(fn)
    return _plain[key]


def plain_pmap(name, fn, static=(), mapped=(1,)):
    """fn under `jax.pmap` over the local devices, the positional arguments at `mapped` (None: all
    of them) split along their leading axis, the others given whole to every device."""

    def call(*args):
        import jax

        in_axes = tuple(0 if mapped is None or i in mapped else None for i in range(len(args)))
        key = (name, static, in_axes)
        if key not in _plain:
            _plain[key] = jax.pmap(fn, in_axes=in_axes)
        return _plain[key](*args)

    return call


_makers = {"jit": plain_jit, "pmap": plain_pmap, "rays": None}  # gi_oracle.runtime.configure() installs its own


def install(jit_maker, pmap_maker, ray_calls=None):
    """Make the programs named from now on (and those named before, at their next call) by these;
    `ray_calls(scene, o, d, t_min, t_max, time, any_hit) -> Hit` runs every call of
    intersection.closest_hit and occluded made from Python, outside a trace (None: the traversal,
    jitted). It must give the traversal's hits bit for bit, as the runtime's dealing over devices does."""
    _makers.update(jit=jit_maker, pmap=pmap_maker, rays=ray_calls)


def ray_calls():
    """What runs a call of closest_hit / occluded from Python (`install`), None for the traversal."""
    return _makers["rays"]


def _named(kind, name, fn, static, **options):
    made = {}  # maker -> its program: a program follows the maker installed when it is called

    def call(*args):
        maker = _makers[kind]
        program = made.get(maker)
        if program is None:
            program = made[maker] = maker(name, fn, static, **options)
        return program(*args)

    return call


def jit(name, fn, static=()):
    """fn(*args) for pytrees of arrays on one device, compiled once per argument shape."""
    return _named("jit", name, fn, static)


def pmap(name, fn, static=(), mapped=(1,)):
    """fn(*args) on every local device at once; the arguments at `mapped` (None: all) carry a
    leading axis of one entry per device (`replicate` makes one), the others go whole."""
    return _named("pmap", name, fn, static, mapped=mapped)


def describe(f) -> str:
    """A function's name (partial applications with their arguments) that every process spells alike."""
    if isinstance(f, functools.partial):
        return f"{describe(f.func)}{tuple(describe(a) if callable(a) else a for a in f.args)!r}{f.keywords!r}"
    return f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', repr(f))}"


def deal(x, k, unit=1):
    """Rows x (k·m·unit, ...) dealt to k devices, (k, m·unit, ...): block b of `unit` rows to device
    b mod k. Neighbouring rows (pixels, rays) cost alike, so every device gets its part of each
    region and none waits for another."""
    x = np.asarray(x)
    blocks = x.shape[0] // (k * unit)
    dealt = x.reshape((blocks, k, unit) + x.shape[1:]).swapaxes(0, 1)
    return np.ascontiguousarray(dealt.reshape((k, blocks * unit) + x.shape[1:]))


def undeal(rows, k, unit=1):
    """Rows of `deal`'s shares one device's after another, (k·m·unit, ...), back in their order."""
    rows = np.asarray(rows)
    return rows.reshape((k, -1, unit) + rows.shape[1:]).swapaxes(0, 1).reshape(rows.shape)


def replicate(tree):
    """A copy of a pytree on every local device, in the form `pmap`'s mapped arguments take (a
    leading axis of one entry per device): placed once, where an argument given whole is copied to
    the devices again at every call."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = jax.local_devices()
    sharding = NamedSharding(Mesh(np.array(devices), ("devices",)), PartitionSpec("devices"))
    return jax.tree_util.tree_map(
        lambda x: jax.device_put(np.broadcast_to(np.asarray(x), (len(devices),) + np.shape(x)), sharding), tree)

