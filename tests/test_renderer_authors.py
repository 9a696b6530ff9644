"""docs/renderer_authors.md as a renderer author reads it: what `gi_oracle.validators` exports
(always), and the document's Mitsuba 3 examples, run as written, section by section (when the
optional `mitsuba` package is installed; each block ends in the asserts it promises)."""

import re
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

import gi_oracle.validators as V

DOC = Path(__file__).resolve().parents[1] / "docs" / "renderer_authors.md"
OWN_FILES = ("statistics.py", "image_tests.py", "__init__.py")


def _blocks(text):
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def _examples():
    """{title: code} of every example the document works through, each as a reader runs it: the
    blocks before the first section (imports), then its section's blocks up to it that belong to
    no other worked example (shared helpers), then its own. A section without a "### Worked
    example" is one example."""
    text = DOC.read_text(encoding="utf-8")
    parts = re.split(r"^## (.+)$", text, flags=re.M)
    preamble = _blocks(parts[0])
    examples = {}
    for title, body in zip(parts[1::2], parts[2::2]):
        pieces = re.split(r"^### (.+)$", body, flags=re.M)
        shared = _blocks(pieces[0])
        worked = False
        for sub, sub_body in zip(pieces[1::2], pieces[2::2]):
            if sub.startswith("Worked example"):
                worked = True
                if _blocks(sub_body):
                    examples[f"{title.strip()} / {sub.strip()}"] = preamble + shared + _blocks(sub_body)
            else:
                shared = shared + _blocks(sub_body)
        if not worked and shared:
            examples[title.strip()] = preamble + shared
    return examples


EXAMPLES = _examples()
ENGINES = {"mitsuba": r"^import mitsuba", "embreex": r"^from embreex|^import embreex", "warp": r"^import warp",
           "open3d": r"^import open3d"}


def test_the_document_has_its_worked_examples():
    titles = " | ".join(EXAMPLES)
    for part in ("Samplers", "BSDFs", "mesh path / Worked example: Mitsuba", "mesh path / Worked example: Embree",
                 "mesh path / Worked example: NVIDIA Warp", "Images"):
        assert part in titles, (part, titles)
    code = "".join(sum(EXAMPLES.values(), []))
    for used in ("sample_dim=3", "np.nan", "intersect_mesh", "moment", "compare_renders", "xfail"):
        assert used in code, used


def test_every_result_field_is_in_the_document():
    from gi_oracle.validators.check import CheckResult, FunctionResult, PropertyResult

    text = DOC.read_text(encoding="utf-8")
    for cls in (CheckResult, FunctionResult, PropertyResult):
        public = [name for name in list(cls.__dataclass_fields__) + [n for n, v in vars(cls).items()
                                                                     if isinstance(v, property)]
                  if not name.startswith("_")]
        missing = [name for name in public if f"`{name}`" not in text]
        assert not missing, (cls.__name__, missing)
    exported = text[text.index("## What is exported"):]
    for name in V.__all__:
        if name != "strategies":
            assert f"`{name}`" in exported, name


def test_everything_exported_resolves():
    for name in V.__all__:
        assert getattr(V, name) is not None, name
    strategies = V.public_strategies()
    assert "mesh_ray_args" in strategies and "reflect_args" in strategies
    assert getattr(V, "mesh_ray_args") is V.strategies.mesh_ray_args
    with pytest.raises(AttributeError):
        V.no_such_test


def test_the_statistical_tests_import_neither_jax_nor_the_oracle():
    code = ("import sys\nfrom gi_oracle.validators import chi2_test, compare_renders, SphericalChart\n"
            "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith('gi_oracle.reference')"
            " or m == 'hypothesis'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_no_docstring_here_cites_a_document_users_do_not_have():
    for name in OWN_FILES:
        text = (Path(V.__file__).parent / name).read_text(encoding="utf-8")
        assert "contract §" not in text, name


def _run_regression_tests(namespace, title):
    """The example's own test_* functions, as pytest would run them: those marked xfail (strict)
    under a true condition must fail, the others pass."""
    for name, fn in list(namespace.items()):
        if not (name.startswith("test_") and callable(fn)):
            continue
        xfail = [m for m in getattr(fn, "pytestmark", []) if m.name == "xfail" and (not m.args or m.args[0])]
        if xfail:
            with pytest.raises(AssertionError):
                fn()
        else:
            fn()


@pytest.mark.slow
@pytest.mark.parametrize("title", EXAMPLES, ids=[re.sub(r"\W+", "_", t.split(":")[0] + " " + t.split("/")[-1])
                                                 .strip("_").lower()[:60] for t in EXAMPLES])
def test_worked_example_runs_as_written(title, tmp_path):
    code = "\n\n".join(EXAMPLES[title])
    for module, pattern in ENGINES.items():
        if re.search(pattern, code, flags=re.M):
            pytest.importorskip(module)  # an optional peer: `pip install -e ".[test]"` brings it
    # run from a file, as a reader's script would: Warp compiles its kernels from their source
    script = tmp_path / "renderer_authors_example.py"
    script.write_text(f"# {DOC.name}: {title}\n" + code, encoding="utf-8")
    namespace = runpy.run_path(str(script), run_name="renderer_authors_example")
    _run_regression_tests(namespace, title)
