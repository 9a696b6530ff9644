"""intersect_mesh's laws judged to each case's conditioning: answers float32 engines gave on
grazing faces and near edges (Mitsuba 3.9.1, whose answers Embree and Open3D share) hold, cases
float32 cannot decide are counted apart, and each message names the quantity that is wrong (face,
t, u and v) and does not contradict itself."""

import numpy as np
import pytest

from gi_oracle.validators import properties as P
from gi_oracle.validators import strategies as S
from gi_oracle.validators.laws_mesh import faces_crossed, mesh_closest_hit, mesh_watertight

TETRAHEDRON = next(m for m in S.SOLIDS if m.name == "tetrahedron")
ICOSAHEDRON = next(m for m in S.SOLIDS if m.name == "icosahedron")


def judge(law, mesh, o, d, answer, precision="float32"):
    """The law on one ray, the implementation under test answering `answer`."""
    subject = P.Subject({"intersect_mesh": lambda *args: answer}, precision=precision)
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    return law(subject, o=o, d=d, vertices=mesh.vertices, faces=np.asarray(mesh.faces), mesh=mesh)


# Mitsuba 3.9.1 scalar_rgb's answer to a ray that meets face 3 of the tetrahedron at cos θ ≈ 1e-3:
# one float32 unit in the inputs moves the exact t by more than the 1e-5 Mitsuba is off
GRAZING = ([0.0, 0.4310218393802643, -1.436739444732666], [-0.05099228024482727, -0.6787183880805969, 0.73262619972229])
GRAZING_ANSWER = (1.9610954523086548, 3, 0.4999949038028717, 0.05000562593340874)


def test_a_grazing_hit_is_judged_to_its_conditioning():
    crossings = faces_crossed(TETRAHEDRON, *map(np.asarray, GRAZING), P.tolerances("float32"))
    assert crossings.t[3] == pytest.approx(1.961085, abs=1e-6)
    assert 1e-3 < crossings.t_tol[3] < 1e-2  # 1/cos θ: hundreds of float32 units of t
    assert judge(mesh_closest_hit, TETRAHEDRON, *GRAZING, GRAZING_ANSWER) is None


def test_t_off_beyond_its_conditioning_says_t_is_wrong():
    t, face, u, v = GRAZING_ANSWER
    with pytest.raises(P.Violation) as caught:
        judge(mesh_closest_hit, TETRAHEDRON, *GRAZING, (t + 0.05, face, u, v))
    message = caught.value.message
    assert "t is wrong" in message and "face 3" in message and "hit first" not in message


def test_a_face_hit_behind_the_nearest_face_edge_is_right():
    # Mitsuba's answer: face 1 near its edge (v ≈ 9e-6), in front of face 0, which is surely crossed
    o, d = [0.0, 2.5077130794525146, 0.11002424359321594], [-0.6993699073791504, -0.714593231678009, 0.015434772707521915]
    answer = (1.314671516418457, 1, 0.08053965121507645, 9.33030605665408e-06)
    assert judge(mesh_closest_hit, ICOSAHEDRON, o, d, answer) is None


def test_a_ray_float32_cannot_decide_is_undecidable_not_a_failure():
    # from outside, a hair (1e-9) beside the tetrahedron's vertex (1, 1, 1), which it may touch or not
    o = np.array([3.0, 1.0, 1.0])
    target = np.array([1.0, 1.0, 1.0]) + np.array([0.0, 1e-9, -1e-9])
    d = S.normalized(target - o)
    assert judge(mesh_closest_hit, TETRAHEDRON, o, d, None) is P.UNDECIDABLE


def test_wrong_barycentrics_say_u_and_v_are_wrong():
    t, face, u, v = GRAZING_ANSWER
    with pytest.raises(P.Violation) as caught:
        judge(mesh_closest_hit, TETRAHEDRON, *GRAZING, (t, face, v + 0.2, u - 0.2))
    assert "u and v are wrong" in caught.value.message and "t is wrong" not in caught.value.message


def test_a_face_the_ray_misses_says_the_face_is_wrong():
    t, _, u, v = GRAZING_ANSWER
    crossings = faces_crossed(TETRAHEDRON, *map(np.asarray, GRAZING), P.tolerances("float32"))
    missed = next(k for k in range(4) if not crossings.hit[k] and not crossings.maybe[k])
    with pytest.raises(P.Violation) as caught:
        judge(mesh_closest_hit, TETRAHEDRON, *GRAZING, (t, missed, u, v))
    assert f"face {missed}" in caught.value.message and "the face is wrong" in caught.value.message


def test_a_leak_at_a_vertex_is_still_a_leak():
    # Mitsuba 3.9.1's leak: from inside, through the vertex (1, 1, 1); which face it leaves by is
    # undecidable, that it leaves is not
    o = np.array([0.0, 0.125, 0.125])
    d = S.normalized(np.array([1.0, 0.875, 0.875])).astype(np.float32).astype(np.float64)
    with pytest.raises(P.Violation) as caught:
        judge(mesh_watertight, TETRAHEDRON, o, d, None)
    assert "leaks through an edge or a vertex" in caught.value.message
