"""A tile's rays walk the BVH first as one packet while coherent, then each alone
(reference/traversal.py, `_packet_walk`). The packet tests for each ray the leaves its own walk
would, in the same order and with the same arithmetic, so neither how far the packet goes
(PACKET_MIN) nor the ray's neighbours in its tile may change a hit: compared bit for bit with the
walk without packets, on coherent (sorted) tiles and on shuffled ones."""

import jax
import numpy as np
import pytest

from gi_oracle.benchmarks import rays as R
from gi_oracle.benchmarks import throughput as T
from gi_oracle.reference import traversal
from gi_oracle.reference.scene import astype


@pytest.fixture(scope="module")
def mesh():
    return T.bench_scenes([], [3000], [])[0][1]


def _hits(scene, o, d, t_max, any_hit, packet_min, sort_rays, monkeypatch):
    monkeypatch.setattr(traversal, "PACKET_MIN", packet_min)  # read when traced: a new program each
    return [np.asarray(x) for x in jax.jit(lambda o, d, t: traversal.hits(scene, o, d, 0.0, t, None, any_hit, sort_rays))(
        o, d, t_max)]


@pytest.mark.parametrize("kind", ["primary", "diffuse", "shadow"])
def test_packets_change_no_hit(mesh, kind, monkeypatch):
    scene = astype(mesh.scene, np.float32)
    rays = R.make_rays(mesh, kind, 3000, 7, "mesh")
    o, d = rays.origins.astype(np.float32), rays.directions.astype(np.float32)
    t_max = rays.t_max.astype(np.float32) if rays.any_hit else np.full(len(o), np.inf, np.float32)
    alone = _hits(scene, o, d, t_max, rays.any_hit, 2.0, True, monkeypatch)  # above 1: no packet enters a box
    assert np.isfinite(alone[0]).mean() > 0.2
    shuffle = np.random.default_rng(3).permutation(len(o))
    for packet_min in (0.0, 0.5):  # the packet all the way down, and while coherent
        assert all(np.array_equal(a, b) for a, b in zip(_hits(scene, o, d, t_max, rays.any_hit, packet_min, True,
                                                              monkeypatch), alone)), packet_min
        mixed = _hits(scene, o[shuffle], d[shuffle], t_max[shuffle], rays.any_hit, packet_min, False, monkeypatch)
        assert all(np.array_equal(a, b[shuffle]) for a, b in zip(mixed, alone)), packet_min
