"""docs/renderer_authors.md as a renderer author reads it: what `gi_oracle.validators` exports
(always), and the document's Mitsuba 3 examples, run as written, section by section (when the
optional `mitsuba` package is installed; each block ends in the asserts it promises)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

import gi_oracle.validators as V

DOC = Path(__file__).resolve().parents[1] / "docs" / "renderer_authors.md"
OWN_FILES = ("statistics.py", "image_tests.py", "__init__.py")


def _sections():
    """{section title: [python blocks]} of the document; the blocks before the first section
    (imports, Mitsuba's variant) are the preamble of every section."""
    text = DOC.read_text(encoding="utf-8")
    parts = re.split(r"^## (.+)$", text, flags=re.M)
    blocks = lambda part: re.findall(r"```python\n(.*?)```", part, flags=re.S)
    sections = {"": blocks(parts[0])}
    for title, body in zip(parts[1::2], parts[2::2]):
        if blocks(body):
            sections[title.strip()] = blocks(body)
    return sections


SECTIONS = _sections()
EXAMPLES = [title for title in SECTIONS if title]


def test_the_document_has_the_three_worked_examples():
    assert any("Samplers" in t for t in EXAMPLES) and any("Geometry" in t for t in EXAMPLES)
    assert any("Images" in t for t in EXAMPLES)
    code = "".join(sum(SECTIONS.values(), []))
    for used in ("sample_dim=3", "np.nan", "intersect_mesh", "moment", "compare_renders"):
        assert used in code, used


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


@pytest.mark.slow
@pytest.mark.parametrize("title", EXAMPLES)
def test_worked_example_runs_as_written(title):
    pytest.importorskip("mitsuba")  # an optional peer: the examples are Mitsuba 3's
    namespace = {"__name__": "renderer_authors_example"}
    for block in SECTIONS[""] + SECTIONS[title]:
        exec(compile(block, f"{DOC.name}: {title}", "exec"), namespace)
