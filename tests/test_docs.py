"""The README and docs/ as a newcomer reads them: a short README whose quick start is what CI runs,
and pages whose links and citations lead somewhere (docs/README.md §Citing these pages)."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
PAGES = sorted(DOCS.glob("*.md"))
CODE_FOLDERS = ("gi_oracle", "reference", "validators", "benchmarks", "scenes", "tests", "docs")
README_MAX_LINES = 120

# "docs/conventions.md §Camera": a page from the repository's root, then optionally § and a heading
CITATION = re.compile(r"docs/([\w-]+\.md)(?:\s+§(.{0,80}))?", flags=re.S)
# "[conventions.md](conventions.md) §Camera" in a page: a relative link, then § and a heading
LINKED_CITATION = re.compile(r"\]\(([^)\s]+\.md)\)\s*§(.{0,80})", flags=re.S)
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def headings(page: Path):
    """The page's `##` headings, as they read."""
    return [m.group(1).strip() for m in re.finditer(r"^## (.+)$", page.read_text(encoding="utf-8"), flags=re.M)]


def cited_heading(text, page: Path):
    """The heading of `page` that the text after a § names (the longest that it begins with, ended
    by a character that cannot continue a word), or None. A heading may run over a line break."""
    text = re.sub(r"\s+", " ", text)
    found = [h for h in headings(page) if text.startswith(h) and (len(text) == len(h) or not text[len(h)].isalnum())]
    return max(found, key=len) if found else None


def quick_start():
    """The commands of the README's quick start: the lines of the first code block after its heading."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1]
    block = re.search(r"```\w*\n(.*?)```", section, flags=re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def ci_commands():
    """The command lines .ci/run runs, comments and shell plumbing left out."""
    lines = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    return [line.strip() for line in lines if line.strip().startswith("python ")]


def code_files():
    for folder in CODE_FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            if ".venv" not in path.parts and "__pycache__" not in path.parts:
                yield path


def test_the_readme_is_read_in_two_minutes():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) < README_MAX_LINES, f"README.md has {len(lines)} lines, at most {README_MAX_LINES - 1}"


def test_the_quick_start_installs_renders_grades_and_tests_as_ci_does():
    first, second = quick_start()
    assert first.startswith("python -m venv .venv && . .venv/bin/activate && pip install -e \".[test]\"")
    assert "gi-oracle render cornell_box" in first and "gi-oracle grade --image" in first
    ci = ci_commands()
    assert "python -m venv .venv" in ci
    assert any('pip install' in c and '-e ".[test]"' in c for c in ci), ci
    assert second == ci[-1] == "python -m pytest", (second, ci)


def test_every_page_cited_in_the_code_exists_with_its_heading():
    cited = 0
    for path in code_files():
        text = path.read_text(encoding="utf-8")
        for m in CITATION.finditer(text):
            page = DOCS / m.group(1)
            where = f"{path.relative_to(ROOT)}: docs/{m.group(1)}"
            assert page.is_file(), f"{where}: no such page"
            if m.group(2) is not None:
                assert cited_heading(m.group(2), page), f"{where} §{m.group(2)[:40]}: no such heading {headings(page)}"
            cited += 1
    assert cited >= 10  # the code cites its pages: the test reads something


def test_every_heading_cited_in_the_pages_is_one():
    checked = 0
    for path in [README, *PAGES]:
        text = path.read_text(encoding="utf-8")
        for m in LINKED_CITATION.finditer(text):
            page = (path.parent / m.group(1)).resolve()
            assert page.is_file(), f"{path.name}: {m.group(1)}: no such page"
            assert cited_heading(m.group(2), page), f"{path.name}: {m.group(1)} §{m.group(2)[:40]}: no such heading"
            checked += 1
        for m in CITATION.finditer(text):
            assert (DOCS / m.group(1)).is_file(), f"{path.name}: docs/{m.group(1)}: no such page"
            if m.group(2) is not None:
                where = f"{path.name}: docs/{m.group(1)} §{m.group(2)[:40]}"
                assert cited_heading(m.group(2), DOCS / m.group(1)), f"{where}: no such heading"
                checked += 1
    assert checked >= 20


def test_every_relative_link_resolves():
    checked = 0
    for path in [README, *PAGES]:
        for m in LINK.finditer(path.read_text(encoding="utf-8")):
            target = m.group(1).split("#", 1)[0]
            if re.match(r"^[a-z]+:", target) or not target:
                continue
            assert (path.parent / target).exists(), f"{path.relative_to(ROOT)}: link to {m.group(1)} leads nowhere"
            checked += 1
    assert checked >= 30


def test_the_readme_links_every_audience():
    text = README.read_text(encoding="utf-8")
    for page in ("students.md", "courses.md", "renderer_authors.md", "clusters.md", "performance.md"):
        assert f"(docs/{page})" in text, page


@pytest.mark.parametrize("page", ["layout.md", "scene_format.md", "conventions.md", "methods.md",
                                  "command_line.md", "student_functions.md", "grading_output.md"])
def test_the_specification_has_its_pages(page):
    assert len(headings(DOCS / page)) >= 3, page


def test_the_scene_format_example_is_a_scene(tmp_path, monkeypatch):
    """The example of docs/scene_format.md §Example loads, with the values the pages state."""
    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "cache"))
    from gi_oracle.scenes.loader import load_scene

    text = (DOCS / "scene_format.md").read_text(encoding="utf-8").split("## Example", 1)[1]
    example = json.loads(re.search(r"```json\n(.*?)```", text, flags=re.S).group(1))
    (tmp_path / "example.json").write_text(json.dumps(example), encoding="utf-8")
    loaded = load_scene(tmp_path / "example.json")
    scene = loaded.scene
    assert (loaded.width, loaded.height, loaded.max_depth) == (64, 48, 4)
    # the quad is two triangles facing up: (v1 − v0) × (v2 − v0) along +y (docs/conventions.md §Fronts)
    normals = np.cross(scene.tri_v1 - scene.tri_v0, scene.tri_v2 - scene.tri_v0)
    assert normals.shape == (2, 3)
    np.testing.assert_allclose(normals / np.linalg.norm(normals, axis=1, keepdims=True), [[0, 1, 0]] * 2, atol=1e-12)
    # ε = 1e-4 × the diagonal of the geometry's box (docs/conventions.md §Epsilon): x, z in ±5, y in 0 … 2
    assert float(scene.epsilon) == pytest.approx(1e-4 * np.sqrt(10 ** 2 + 2 ** 2 + 10 ** 2), rel=1e-12)
    # a grey number is a colour; kr without kt is path's mirror (docs/scene_format.md §Materials)
    red, mirror = (loaded.material_names.index(n) for n in ("red", "mirror"))
    np.testing.assert_allclose(scene.materials.ks[red], [0.3, 0.3, 0.3])
    np.testing.assert_allclose(scene.materials.mirror[mirror], [0.9, 0.9, 0.9])
    np.testing.assert_allclose(scene.materials.kd[mirror], [0, 0, 0])
