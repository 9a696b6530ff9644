"""The cross-engine ray benchmark: ray sets, their file format, and the scoring of engines' answers."""

import json

import numpy as np
import pytest

from gi_oracle.benchmarks import engines as E
from gi_oracle.benchmarks import rays as R
from gi_oracle.benchmarks import throughput as TP
from gi_oracle.cli import main as cli_main
from gi_oracle.scenes import load_scene


@pytest.fixture(scope="module")
def box():
    return load_scene("cornell_box")


@pytest.mark.parametrize("kind", R.KINDS)
def test_ray_sets_start_off_the_surfaces_and_point_the_right_way(box, kind):
    rays = R.make_rays(box, kind, 400, seed=1)
    assert rays.n == 400 and rays.any_hit == (kind == "shadow")
    np.testing.assert_allclose(np.linalg.norm(rays.directions, axis=1), 1.0, rtol=1e-12)
    assert len(rays.triangles) == 32 and len(rays.spheres) == 0
    oracle = E.Oracle("float64")
    oracle.prepare(rays)
    t, prim = oracle.run(rays)
    if kind == "primary":  # every pixel of the closed box sees a wall
        assert np.all(np.isfinite(t)) and np.all((prim >= 0) & (prim < 32))
    if kind == "diffuse":  # most bounces meet a wall; some leave by the open front of the box
        hit = np.isfinite(t)
        assert 0.5 < hit.mean() < 1 and np.all(t[hit] > 0) and np.all((prim[hit] >= 0) & (prim[hit] < 32))
    if kind == "shadow":  # the blocks shade part of the floor, the rest sees the light
        blocked = t < rays.t_max
        assert 0.02 < blocked.mean() < 0.9


def test_ray_file_round_trip_and_score_of_a_wrong_engine(box, tmp_path):
    rays = R.make_rays(box, "primary", 256, seed=0)
    R.save_rays(tmp_path / "rays.npz", rays)
    back = R.load_rays(tmp_path / "rays.npz")
    np.testing.assert_array_equal(back.origins, rays.origins)
    np.testing.assert_array_equal(back.triangles, rays.triangles)
    assert back.kind == "primary" and not back.any_hit

    oracle = E.Oracle("float32")
    oracle.prepare(back)
    t, prim = oracle.run(back)
    ref = E.Oracle("float64")
    ref.prepare(back)
    right = R.score(back, ref.run(back), (t, prim), seconds=0.5)
    assert right["agreement"] == 1.0 and right["rays_per_s"] == pytest.approx(512)

    # a fast wrong engine: a quarter of the hits 1 % too far, and a tenth reported as misses
    wrong_t = t.copy()
    wrong_t[::4] *= 1.01
    wrong_t[1::10] = np.inf
    wrong = R.score(back, ref.run(back), (wrong_t, prim), seconds=0.001)
    assert wrong["disagreeing"] == len(set(range(0, 256, 4)) | set(range(1, 256, 10)))
    assert wrong["agreement"] == pytest.approx(1 - wrong["disagreeing"] / 256)


def test_bench_rays_and_score_commands(tmp_path, capsys):
    rays_path, hits_path, report = tmp_path / "r.npz", tmp_path / "h.npz", tmp_path / "s.json"
    assert cli_main(["bench", "rays", "--scene", "cornell_box", "--kind", "shadow", "--rays", "300",
                     "-o", str(rays_path)]) == 0
    rays = R.load_rays(rays_path)
    assert rays.n == 300 and rays.any_hit
    # another program's answer: every shadow ray unblocked, so exactly the blocked ones disagree
    np.savez(hits_path, t=np.full(300, np.inf), prim=np.full(300, -1))
    assert cli_main(["bench", "score", "--rays", str(rays_path), "--hits", str(hits_path), "--seconds", "0.01",
                     "--json", str(report)]) == 0
    s = json.loads(report.read_text())
    oracle = E.Oracle("float64")
    oracle.prepare(rays)
    blocked = oracle.run(rays)[0] < rays.t_max
    assert s["disagreeing"] == int(blocked.sum()) > 0 and s["rays_per_s"] == pytest.approx(30000)
    assert "agreement" in capsys.readouterr().out


def test_bench_score_rejects_a_hits_file_of_the_wrong_length(tmp_path, capsys):
    rays_path, hits_path = tmp_path / "r.npz", tmp_path / "h.npz"
    R.save_rays(rays_path, R.make_rays(load_scene("cornell_box"), "primary", 16))
    np.savez(hits_path, t=np.zeros(5), prim=np.zeros(5, int))
    assert cli_main(["bench", "score", "--rays", str(rays_path), "--hits", str(hits_path)]) == 2
    err = capsys.readouterr().err
    assert "h.npz" in err and "'t'" in err and "Traceback" not in err


def test_bench_intersect_scores_every_engine_and_draws_the_plot(tmp_path, capsys):
    out, png = tmp_path / "b.json", tmp_path / "b.png"
    assert TP.main(["--meshes", "400", "--kinds", "primary,shadow", "--engines", "oracle-float32,embree",
                    "--rays", "256", "--repeat", "1", "--json", str(out), "--plot", str(png)]) == 0
    data = json.loads(out.read_text())
    rows = {(r["scene"], r["kind"], r["engine"]): r for r in data["results"]}
    assert {k[:2] for k in rows} == {("cornell_box", "primary"), ("cornell_box", "shadow"),
                                     ("mesh_360", "primary"), ("mesh_360", "shadow")}
    for (scene, kind, engine), r in rows.items():
        assert r["agreement"] >= 0.995 and r["rays_per_s"] > 0
        assert r["triangles"] == (32 if scene == "cornell_box" else 360 + 8)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if not any(e == "embree" for _, _, e in rows):  # embreex not installed: a note says so
        assert any("embree" in n for n in data["notes"])


def test_a_one_core_benchmark_called_in_process_gives_the_caller_its_cores_back(tmp_path):
    """bench rays|score|intersect pin their process to one core; main() called from a test or a
    script left it pinned, and a later Mitsuba run in that process's children deadlocked."""
    import os

    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("no CPU affinity on this platform")
    before = os.sched_getaffinity(0)
    assert cli_main(["bench", "rays", "--scene", "cornell_box", "--kind", "primary", "--rays", "16",
                     "-o", str(tmp_path / "r.npz")]) == 0
    assert os.sched_getaffinity(0) == before
