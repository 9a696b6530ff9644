"""Programs kept across processes, for one device or mapped over all (gi_oracle.runtime.programs)."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gi_oracle.runtime import programs


def _poly(x, params):
    a, b = params
    return jnp.sin(x) * a + b * x * x, jnp.sum(x)


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(programs, "program_folder", lambda: tmp_path / "programs")
    monkeypatch.setattr(programs, "_programs", {})
    return tmp_path / "programs"


def test_a_program_is_saved_once_and_loaded_alike(cache_dir, monkeypatch):
    x = jnp.linspace(0.0, 3.0, 64, dtype=jnp.float32)
    params = (jnp.float32(1.5), jnp.float32(-0.25))
    first = programs.persistent_jit("poly", _poly)(x, params)
    files = sorted(cache_dir.glob("poly-*.jaxexport"))
    assert len(files) == 1 and files[0].stat().st_size > 0
    expected = np.sin(np.asarray(x)) * 1.5 - 0.25 * np.asarray(x) ** 2
    np.testing.assert_allclose(np.asarray(first[0]), expected, rtol=1e-5, atol=1e-6)

    # as a new process would: the program comes from the file, nothing is traced again
    programs._programs.clear()
    loaded, calls = programs._load, []
    monkeypatch.setattr(programs, "_load", lambda path: calls.append(path) or loaded(path))

    def no_export(*args, **kwargs):
        raise AssertionError("exported again")

    monkeypatch.setattr(jax.export, "export", no_export)
    again = programs.persistent_jit("poly", _poly)(x, params)
    assert calls == files
    for a, b in zip(first, again):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    monkeypatch.undo()
    monkeypatch.setattr(programs, "program_folder", lambda: cache_dir)
    # another shape or other static options are another program
    programs.persistent_jit("poly", _poly)(x[:32], params)
    programs.persistent_jit("poly", _poly, static=("other",))(x, params)
    assert len(list(cache_dir.glob("poly-*.jaxexport"))) == 3


def test_a_damaged_program_file_is_made_again(cache_dir):
    x = jnp.arange(8, dtype=jnp.float32)
    params = (jnp.float32(2.0), jnp.float32(1.0))
    programs.persistent_jit("poly", _poly)(x, params)
    (path,) = cache_dir.glob("poly-*.jaxexport")
    path.write_bytes(b"not a program")
    programs._programs.clear()
    out = programs.persistent_jit("poly", _poly)(x, params)
    np.testing.assert_allclose(np.asarray(out[1]), 28.0)
    assert path.stat().st_size > len(b"not a program")


def test_describe_spells_functions_without_addresses():
    import functools

    text = programs.describe(functools.partial(_poly, params=(1, 2)))
    assert text == "tests.test_programs._poly(){'params': (1, 2)}" or text.endswith("_poly(){'params': (1, 2)}")
    assert "0x" not in text


def test_the_fingerprint_follows_the_sources(tmp_path):
    """A changed, added or renamed source file is another fingerprint (so another program file)."""
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    seen = [programs.fingerprint(tmp_path)]
    assert programs.fingerprint(tmp_path) == seen[0]
    (tmp_path / "a.py").write_text("x = 2\n")
    seen.append(programs.fingerprint(tmp_path))
    (tmp_path / "sub" / "c.py").write_text("")
    seen.append(programs.fingerprint(tmp_path))
    (tmp_path / "sub" / "c.py").rename(tmp_path / "sub" / "d.py")
    seen.append(programs.fingerprint(tmp_path))
    assert len(set(seen)) == 4
    assert programs.source_fingerprint() == programs.fingerprint(Path(programs.__file__).resolve().parent)


def test_a_mapped_program_is_the_one_device_program_on_every_device(cache_dir):
    """persistent_pmap runs the exported one-device program (the same file persistent_jit keeps) on
    each local device: every device's share comes out as the one-device call gives it, bit for bit."""
    n = jax.local_device_count()
    x = jnp.linspace(-2.0, 2.0, 48 * n, dtype=jnp.float32).reshape(n, 48)
    params = (jnp.float32(0.75), jnp.float32(3.0))
    mapped = programs.persistent_pmap("poly", _poly, mapped=(0,))(x, params)
    assert len(list(cache_dir.glob("poly-*.jaxexport"))) == 1
    single = programs.persistent_jit("poly", _poly)
    assert len(list(cache_dir.glob("poly-*.jaxexport"))) == 1  # the same program file
    assert mapped[0].shape == (n, 48) and mapped[1].shape == (n,)
    for k in range(n):
        one = single(x[k], params)
        np.testing.assert_array_equal(np.asarray(mapped[0][k]), np.asarray(one[0]))
        np.testing.assert_array_equal(np.asarray(mapped[1][k]), np.asarray(one[1]))


def test_replicated_arguments_are_mapped_like_whole_ones(cache_dir):
    """programs.replicate gives every device its own copy (a leading device axis): mapped, it makes
    the same numbers as the argument given whole to every device."""
    n = jax.local_device_count()
    x = jnp.linspace(0.0, 1.0, 16 * n, dtype=jnp.float32).reshape(n, 16)
    params = (jnp.float32(-1.25), jnp.float32(0.5))
    copies = programs.replicate(params)
    assert [c.shape for c in copies] == [(n,), (n,)]
    assert all(len(c.sharding.device_set) == n for c in copies)
    whole = programs.persistent_pmap("poly", _poly, mapped=(0,))(x, params)
    mapped = programs.persistent_pmap("poly", _poly, mapped=(0, 1))(x, copies)
    for a, b in zip(whole, mapped):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(list(cache_dir.glob("poly-*.jaxexport"))) == 1


_PROCESS = r"""
import sys
from pathlib import Path

import numpy as np

from gi_oracle import runtime  # XLA set up (one device per core, the vector width) before JAX starts
runtime.configure()
from gi_oracle.runtime import programs
import jax
import jax.numpy as jnp

folder, mode, offset = Path(sys.argv[1]), sys.argv[2], float(sys.argv[3])
name = sys.argv[4] if len(sys.argv) > 4 else "poly"
programs.program_folder = lambda: folder
if mode == "warm":  # the executable file alone: nothing may be traced, exported or lowered
    def refuse(*args, **kwargs):
        raise AssertionError("traced or lowered again")
    jax.jit = jax.pmap = jax.export.export = refuse
if mode == "lowered":  # today's path without an executable: the exported program under jit/pmap
    programs._fresh_options = lambda tag: None


def poly(x, params):
    a, b = params
    return jnp.sin(x) * a + b * x * x + offset, jnp.sum(x)  # offset: a program JAX's cache has not seen


n = jax.local_device_count()
x = jnp.linspace(-2.0, 2.0, 48 * n, dtype=jnp.float32).reshape(n, 48)
params = (jnp.float32(0.75), jnp.float32(3.0))
one = programs.persistent_jit(name, poly)(x[0], params)
mapped = programs.persistent_pmap(name, poly, mapped=(0,))(x, params)
print(n, "".join(np.asarray(a).tobytes().hex() for a in (*one, *mapped)))
"""


def test_a_compiled_executable_is_kept_and_runs_the_same_numbers(tmp_path):
    """A process that finds a program's compiled executable (one device, and mapped over two)
    runs it without tracing or lowering anything, and its numbers are those of the process that
    compiled it and of the exported program lowered as before, bit for bit."""
    import os
    import random
    import subprocess
    import sys

    script = tmp_path / "process.py"
    script.write_text(_PROCESS)
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    env["GI_ORACLE_CACHE"] = str(tmp_path / "cache")
    env["GI_ORACLE_DEVICES"] = "2"
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    offset = repr(random.random())

    def run(mode):
        done = subprocess.run([sys.executable, str(script), str(tmp_path / "programs"), mode, offset], env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        return done.stdout.split()

    cold = run("cold")
    assert cold[0] == "2"
    kept = sorted(p.name.split("-")[0] for p in (tmp_path / "programs").glob("*.jaxexe"))
    assert kept == ["poly", "poly"]  # one device's and the mapped program's
    assert run("warm") == cold
    for path in (tmp_path / "programs").glob("*.jaxexe"):
        path.unlink()
    assert run("lowered") == cold
    # another key for the same computation (a changed source file, an upgrade) while JAX's cache
    # holds it: the executable is compiled afresh and kept, and runs the same numbers
    done = subprocess.run([sys.executable, str(script), str(tmp_path / "programs"), "cold", offset, "renamed"],
                          env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split() == cold
    assert len(list((tmp_path / "programs").glob("renamed-*.jaxexe"))) == 2


def test_a_damaged_executable_is_compiled_again(tmp_path):
    """An unreadable executable file is no error: the program runs from JAX's compilation cache (whose
    executables do not serialise whole again: the file is not rewritten then), and is compiled again
    and its file rewritten where that cache lacks it too."""
    import os
    import random
    import shutil
    import subprocess
    import sys

    script = tmp_path / "process.py"
    script.write_text(_PROCESS)
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    env["GI_ORACLE_CACHE"] = str(tmp_path / "cache")
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    offset = repr(random.random())
    args = [sys.executable, str(script), str(tmp_path / "programs"), "cold", offset]
    first = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    files = sorted((tmp_path / "programs").glob("*.jaxexe"))
    assert len(files) == 2
    for path in files:
        path.write_bytes(b"not an executable")
    again = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout == first.stdout
    shutil.rmtree(tmp_path / "cache" / "jax")
    again = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout == first.stdout
    assert all(path.stat().st_size > len(b"not an executable") for path in files)
