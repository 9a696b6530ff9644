"""A grade whose reference is cached (every submission after the first, a kit's every run) imports
nothing it does not use: no JAX, no pyvista, no scipy.stats (docs/performance.md §Grading)."""

import json
import subprocess
import sys

from gi_oracle.cli import main
from gi_oracle.scenes.loader import resolve_scene_path

GRADE = """
import json, sys
from gi_oracle.cli import main
code = main(json.loads(sys.argv[1]))
heavy = ("jax", "pyvista", "scipy.stats", "colour", "matplotlib")
print(json.dumps({"code": code, "imported": sorted(m for m in heavy if m in sys.modules)}))
"""


def test_a_cached_grade_imports_neither_jax_nor_pyvista_nor_scipy_stats(tmp_path, monkeypatch):
    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "cache"))
    image = tmp_path / "render.exr"
    assert main(["render", "shadows", "--width", "40", "--height", "30", "-o", str(image), "--no-progress"]) == 0
    scene = tmp_path / "shadows.json"
    raw = json.loads(resolve_scene_path("shadows").read_text())
    raw["camera"].update(width=40, height=30)
    scene.write_text(json.dumps(raw))
    grade = ["grade", "--image", str(image), "--scene", str(scene)]
    first = subprocess.run([sys.executable, "-c", GRADE, json.dumps(grade)], capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    rendered = json.loads(first.stdout.splitlines()[-1])
    assert rendered["code"] == 0 and "jax" in rendered["imported"]  # it rendered the reference: the probe sees JAX
    cached = subprocess.run([sys.executable, "-c", GRADE, json.dumps(grade)], capture_output=True, text=True,
                            timeout=600)
    assert cached.returncode == 0, cached.stderr[-2000:]
    assert json.loads(cached.stdout.splitlines()[-1]) == {"code": 0, "imported": []}
