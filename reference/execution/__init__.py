"""How the oracle runs: the maths names a program, this package compiles it and feeds it.

This module is the seam: the maths calls `jit`, `pmap` and the hooks below, and
`gi_oracle.runtime.configure()` installs what stands behind them. The package's other modules run
the maths' programs over the work: `devices` (rows dealt to the local devices), `processes` (the
hosts of one `jax.distributed` run), `tiles` (an image in tiles, shared by the processes), `trees`
(the Whitted trees' node room), `estimates` (Monte Carlo pixels over devices and processes),
`spread` (radiosity's kernel calls) and `kept` (solutions kept for the next view).

A program is named by `jit(name, fn, static)` (one device) or `pmap(name, fn, static, mapped)`
(one copy per local device, the `mapped` positional arguments with a leading axis of one entry per
device); `static` is what `fn` closes over that changes the program. By default they are
`jax.jit` and `jax.pmap` of `fn`, and JAX runs as the caller set it up: importing the oracle
changes nothing in the process. `gi_oracle.runtime.configure()` installs the runtime's makers
(gi_oracle/runtime/programs.py: the same computation, its compiled form kept across processes).
"""

import functools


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


_makers = {"jit": plain_jit, "pmap": plain_pmap, "rays": None, "traced_rays": None, "store": None}  # gi_oracle.runtime.configure() installs its own


def install(jit_maker, pmap_maker, ray_calls=None, store=None, traced_ray_calls=None):
    """Make the programs named from now on (and those named before, at their next call) by these;
    `ray_calls(scene, o, d, t_min, t_max, time, any_hit) -> Hit` runs every call of
    intersection.closest_hit and occluded made from Python, outside a trace (None: the traversal,
    jitted). It must give the traversal's hits bit for bit, as the runtime's dealing over devices does.
    `traced_ray_calls`, with the same arguments, runs those traced inside the caller's own program
    (jax.jit), its arrays tracers (None: the traversal, traced there), bit for bit alike.
    `store` keeps radiosity solutions and views for the next process (its methods: `solution(key,
    loaded)`, `keep_solution(key, solution)`, `view(key)`, `keep_view(key, image)`; None: nothing
    leaves the process)."""
    _makers.update(jit=jit_maker, pmap=pmap_maker, rays=ray_calls, traced_rays=traced_ray_calls, store=store)


def ray_calls():
    """What runs a call of closest_hit / occluded from Python (`install`), None for the traversal."""
    return _makers["rays"]


def traced_ray_calls():
    """What runs a call of closest_hit / occluded traced in the caller's program (`install`), None for the traversal."""
    return _makers["traced_rays"]


def store():
    """Where solutions are kept for the next process (`install`), None for nowhere."""
    return _makers["store"]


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
