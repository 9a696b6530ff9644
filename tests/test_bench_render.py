"""`gi-oracle bench render`'s whole-command race against another installation (`--baseline PYTHON`)."""

import sys

import numpy as np
import pytest

from gi_oracle.benchmarks import path_bench


def test_a_baseline_installation_is_raced_warm_and_its_time_over_ours_reported():
    row = path_bench.head_to_head("cornell_box", 16, 1, 1, use_mitsuba=False, baseline=sys.executable)
    assert len(row["ours_warm_s"]) == 1 and len(row["baseline_warm_s"]) == 1
    assert row["speed_vs_baseline"] == round(float(np.median(row["baseline_warm_s"])) /
                                             float(np.median(row["ours_warm_s"])), 3)
    assert row["speed_vs_baseline"] > 0
    assert len(row["cpu_s"]["baseline_all"]) == 2  # the run that fills its cache, then the warm one
    assert row["baseline"] == sys.executable and row["mitsuba_s"] is None
    # where the one warm run's time went: the stages it timed, and the rest of its wall time
    stages = row["ours_warm_stages_s"]
    assert list(stages) == ["interpreter start and exit", "command line", "JAX and the runtime", "modules", "scene",
                            "programs", "render", "write"]
    assert all(s >= 0 for s in stages.values())
    assert sum(stages.values()) == pytest.approx(row["ours_warm_s"][0], abs=0.02)
    assert row["mitsuba_stages_s"] is None
    # the same render handed to a resident `gi-oracle serve` (head_to_head checks its image is ours, bit
    # for bit): its programs were kept there by the first render, so none is loaded
    assert len(row["ours_resident_s"]) == 1
    kept = row["ours_resident_stages_s"]
    assert "programs" not in kept and kept["render"] > 0
    assert sum(kept.values()) == pytest.approx(row["ours_resident_s"][0], abs=0.02)


def test_a_baseline_that_cannot_run_gi_oracle_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as ended:
        path_bench.main(["--baseline", str(tmp_path / "no-python"), "--no-whole", "--cases", "path:cornell_box"])
    assert ended.value.code == 2
    assert "--baseline" in capsys.readouterr().err
