"""`check --allow-import`: packages a teacher offers a student's module beside the standard library
and NumPy, in every sandbox mode, never the grader's own; without it, the message names the module
and the flag (issue 33, item 7)."""

import os

import pytest

from gi_oracle.cli import main
from gi_oracle.validators import sandbox

USES_PIL = """import numpy as np
from PIL import Image  # a real tracer's module-level import


def reflect(d, n):
    return d - 2 * np.dot(d, n) * n
"""

READS_THE_GRADER = """import numpy as np
from PIL import Image
import gi_oracle  # the grader's own package: never shown, whatever is allowed


def reflect(d, n):
    return d - 2 * np.dot(d, n) * n
"""

MODES = ["auto"] + (["unprivileged-user"] if hasattr(os, "geteuid") and os.geteuid() == 0 else [])


def _student(tmp_path, source):
    folder = tmp_path / "student"
    folder.mkdir()
    (folder / "raytracer.py").write_text(source)
    return folder / "raytracer.py"


CASES = {  # (module, --allow-import, exit code, what the report says)
    "an allowed package imports and the functions are checked": (USES_PIL, ["--allow-import", "PIL"], 0,
                                                                   "PASS: 1 of 1 functions pass"),
    "without it, the message names the module and the flag": (USES_PIL, [], 1, "--allow-import PIL"),
    "the grader's own packages stay hidden beside an allowed one": (READS_THE_GRADER, ["--allow-import", "PIL"], 1,
                                                                    "No module named 'gi_oracle'"),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("mode", MODES)
def test_what_the_sandbox_offers_a_module(tmp_path, monkeypatch, capsys, mode, case):
    source, flags, code, said = CASES[case]
    monkeypatch.setenv("GI_ORACLE_SANDBOX", mode)
    module = _student(tmp_path, source)
    assert main(["check", str(module), "--functions", "reflect", *flags]) == code
    out = capsys.readouterr().out
    assert said in out, out
    if not flags:
        assert "No module named 'PIL'" in out


@pytest.mark.parametrize("name", ["jax", "gi_oracle", "gi_oracle.reference", "scipy", "hypothesis"])
def test_the_graders_own_packages_are_refused_with_exit_2(tmp_path, capsys, name):
    module = _student(tmp_path, USES_PIL)
    assert main(["check", str(module), "--functions", "reflect", "--allow-import", name]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "never shown" in err and "Traceback" not in err


def test_what_an_allowed_package_requires_comes_with_it_and_numpy_once():
    shown = [os.path.basename(p) for p in sandbox.student_packages(["PIL"])]
    assert "PIL" in shown and "numpy" not in shown
    with pytest.raises(sandbox.SandboxError, match="no installed package provides 'no_such_package'"):
        sandbox.student_packages(["no_such_package"])


def test_a_package_that_is_the_graders_under_another_name_is_refused(tmp_path):
    """Refused by where it lies, not only by its name: a link named `evil` to the oracle's own folder."""
    import gi_oracle.reference

    (tmp_path / "evil").symlink_to(os.path.dirname(os.path.realpath(gi_oracle.reference.__file__)))
    info = tmp_path / "evil-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: evil\nVersion: 1.0\n")
    (info / "RECORD").write_text("evil/__init__.py,,\nevil-1.0.dist-info/METADATA,,\n")
    (info / "top_level.txt").write_text("evil\n")
    with pytest.raises(sandbox.SandboxError, match="grader's own packages"):
        sandbox.student_packages(["evil"], where=str(tmp_path))
