"""Ray sets for intersection benchmarks, in a file any program can read (`gi-oracle bench rays`).

Three kinds, from one scene's camera:

- `primary`: the pixel centres of a square image (docs/conventions.md §Camera), coherent;
- `diffuse`: from each primary hit, offset by ε·N, a cosine-distributed direction about the normal
  that faces the camera (one bounce of a path tracer: incoherent);
- `shadow`: from each primary hit, offset by ε·N, towards a point on a light (a point light, else an
  area emitter, else the top of the scene's box), ending ε before it: an any-hit query.

A ray set is an `.npz` of plain arrays: `origins` and `directions` (N, 3) float64 (directions
unit), `t_max` (N,) (inf for closest-hit kinds), `any_hit` () bool, `kind` and `scene` (strings),
and the geometry the rays were made for: `triangles` (T, 3, 3) float64 (vertex v0, v1, v2 of each
triangle, counter-clockwise front) and `spheres` (S, 4) (centre, radius). An engine answers with a
hits `.npz`: `t` (N,) (inf or NaN for a miss) and `prim` (N,) int (the triangle index in
`triangles`, T + k for sphere k, −1 for a miss); for shadow rays (any hit) a blocked ray has any
t < t_max (0 will do) and a free one inf.
"""

from typing import NamedTuple

import numpy as np

KINDS = ("primary", "diffuse", "shadow")
FORMAT = "gi-oracle-rays"


class RaySetError(ValueError):
    """A ray or hits file that cannot be used (missing field, wrong shape, unknown kind)."""


class RaySet(NamedTuple):
    origins: np.ndarray  # (N, 3) float64
    directions: np.ndarray  # (N, 3) float64, unit
    t_max: np.ndarray  # (N,) float64
    any_hit: bool
    kind: str
    scene: str
    triangles: np.ndarray  # (T, 3, 3) float64
    spheres: np.ndarray  # (S, 4) float64: centre, radius

    @property
    def n(self):
        return len(self.origins)


def geometry(scene):
    """(triangles (T, 3, 3), spheres (S, 4)) of an oracle Scene, padding removed (float64)."""
    v = np.stack([np.asarray(scene.tri_v0), np.asarray(scene.tri_v1), np.asarray(scene.tri_v2)], 1).astype(np.float64)
    area = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    if len(v) == 1 and area[0] == 0:  # the loader's padding triangle of a scene without triangles
        v = v[:0]
    s = np.concatenate([np.asarray(scene.sphere_center, np.float64),
                        np.asarray(scene.sphere_radius, np.float64)[:, None]], 1)
    return v, s[s[:, 3] > 0]


def _light_point(loaded, lo, hi):
    scene = loaded.scene
    if int(scene.lights.count) > 0:
        return np.asarray(scene.lights.position, np.float64)[0]
    if int(scene.emitters.count) > 0:
        k = np.asarray(scene.emitters.triangle)[: int(scene.emitters.count)]
        tri = np.stack([np.asarray(a, np.float64)[k] for a in (scene.tri_v0, scene.tri_v1, scene.tri_v2)], 1)
        return tri.reshape(-1, 3).mean(axis=0)
    return np.array([(lo[0] + hi[0]) / 2, hi[1], (lo[2] + hi[2]) / 2])


def _cosine_directions(normal, rng):
    """Cosine-weighted unit directions about unit normals (N, 3) (Malley's method)."""
    u1, u2 = rng.random(len(normal)), rng.random(len(normal))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - u1))], 1)
    helper = np.where(np.abs(normal[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, normal)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(normal, t)
    d = local[:, :1] * t + local[:, 1:2] * b + local[:, 2:] * normal
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def make_rays(loaded, kind, n, seed=0, name=None) -> RaySet:
    """About n rays (the nearest square for primary rays; exactly n otherwise) of one kind."""
    import jax
    import jax.numpy as jnp

    from gi_oracle.reference.camera import primary_rays
    from gi_oracle.reference.intersection import closest_hit, surface_at
    from gi_oracle.reference.scene import astype

    if kind not in KINDS:
        raise RaySetError(f"ray kind {kind!r}: use one of {', '.join(KINDS)}")
    rng = np.random.default_rng(seed)
    side = max(1, int(round(np.sqrt(n))))
    triangles, spheres = geometry(loaded.scene)
    with jax.enable_x64(True):
        scene = astype(loaded.scene, jnp.float64)
        i, j = np.meshgrid(np.arange(side), np.arange(side))
        o, d = primary_rays(scene.camera, jnp.asarray(i.ravel()), jnp.asarray(j.ravel()), side, side)
        o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
        o = np.broadcast_to(o, d.shape).copy()
        if kind == "primary":
            return RaySet(o, d, np.full(len(d), np.inf), False, kind, name or loaded.name, triangles, spheres)
        hit = closest_hit(scene, jnp.asarray(o), jnp.asarray(d))
        surf = surface_at(scene, jnp.asarray(o), jnp.asarray(d), hit)
        ok = np.isfinite(np.asarray(hit.t))
    if not ok.any():
        raise RaySetError(f"no primary ray of scene {loaded.name!r} hits anything: no {kind} rays to make")
    pick = rng.choice(np.nonzero(ok)[0], size=n, replace=bool(ok.sum() < n))
    point = np.asarray(surf.point, np.float64)[pick]
    normal = np.asarray(surf.normal, np.float64)[pick]
    normal = np.where((np.sum(normal * d[pick], 1) > 0)[:, None], -normal, normal)  # towards the camera
    eps = float(loaded.scene.epsilon)
    start = point + eps * normal
    if kind == "diffuse":
        return RaySet(start, _cosine_directions(normal, rng), np.full(n, np.inf), False, kind,
                      name or loaded.name, triangles, spheres)
    pts = np.concatenate([triangles.reshape(-1, 3), spheres[:, :3]]) if len(triangles) else spheres[:, :3]
    light = _light_point(loaded, pts.min(axis=0), pts.max(axis=0))
    to = light - start
    dist = np.linalg.norm(to, axis=1)
    dist = np.where(dist > 0, dist, 1.0)
    return RaySet(start, to / dist[:, None], np.maximum(dist - eps, 0.0), True, kind, name or loaded.name,
                  triangles, spheres)


def save_rays(path, rays: RaySet):
    np.savez(path, format=FORMAT, origins=rays.origins, directions=rays.directions, t_max=rays.t_max,
             any_hit=rays.any_hit, kind=rays.kind, scene=rays.scene, triangles=rays.triangles, spheres=rays.spheres)


def _field(data, path, name, shape=None, dtype=np.float64):
    if name not in data:
        raise RaySetError(f"{path}: no field {name!r}")
    try:
        x = np.asarray(data[name], dtype)
    except (TypeError, ValueError):
        raise RaySetError(f"{path}: field {name!r} is not {np.dtype(dtype).name}") from None
    if shape is not None and (x.ndim != len(shape) or any(s is not None and a != s for a, s in zip(x.shape, shape))):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise RaySetError(f"{path}: field {name!r} has shape {x.shape}, expected {want}")
    return x


def _npz(path):
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise RaySetError(f"{path}: not a readable .npz file ({e})") from None


def load_rays(path) -> RaySet:
    data = _npz(path)
    o = _field(data, path, "origins", (None, 3))
    d = _field(data, path, "directions", (len(o), 3))
    t_max = _field(data, path, "t_max", (len(o),))
    kind = str(data["kind"]) if "kind" in data else "primary"
    if kind not in KINDS:
        raise RaySetError(f"{path}: field 'kind' is {kind!r}, expected one of {', '.join(KINDS)}")
    tris = _field(data, path, "triangles", (None, 3, 3))
    spheres = _field(data, path, "spheres", (None, 4)) if "spheres" in data else np.zeros((0, 4))
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and np.all(np.isfinite(tris))):
        raise RaySetError(f"{path}: origins, directions and triangles must be finite")
    any_hit = bool(data["any_hit"]) if "any_hit" in data else kind == "shadow"
    return RaySet(o, d, t_max, any_hit, kind, str(data["scene"]) if "scene" in data else str(path), tris, spheres)


def load_hits(path, n):
    """(t (n,) float64 with inf for misses, prim (n,) int64 with −1 for misses) of a hits file."""
    data = _npz(path)
    t = _field(data, path, "t", (n,))
    prim = _field(data, path, "prim", (n,), np.int64)
    miss = ~np.isfinite(t) | (prim < 0)
    return np.where(miss, np.inf, t), np.where(miss, -1, prim)


AGREEMENT_RTOL = 1e-4  # t within this relative distance of the oracle's counts as the same hit


def agreement(rays: RaySet, ref, answer):
    """Per-ray agreement of an engine's answer (t, prim) with the reference's (the oracle's).

    Closest hit: both miss, or both hit with t within AGREEMENT_RTOL relative (the same primitive,
    or another at the same distance: a shared edge, where either is right). Any hit (shadow rays):
    the same blocked / unblocked verdict, an answer counting as blocked where t < t_max."""
    ref_t, ref_prim = ref
    t, prim = answer
    if rays.any_hit:
        return (np.asarray(ref_t) < rays.t_max) == (np.asarray(t) < rays.t_max)
    ref_hit, hit = np.isfinite(ref_t) & (ref_prim >= 0), np.isfinite(t) & (prim >= 0)
    with np.errstate(invalid="ignore"):
        close = np.abs(np.where(hit, t, 0) - np.where(ref_hit, ref_t, 0)) <= AGREEMENT_RTOL * np.abs(np.where(ref_hit, ref_t, 1))
    return (~ref_hit & ~hit) | (ref_hit & hit & close)


def score(rays: RaySet, ref, answer, seconds=None):
    """{"rays", "agreement" (fraction), "disagreeing", "hits", ["seconds", "rays_per_s"]}."""
    ok = agreement(rays, ref, answer)
    t = np.asarray(answer[0])
    out = {"rays": int(rays.n), "agreement": float(ok.mean()) if rays.n else 1.0, "disagreeing": int((~ok).sum()),
           "hits": int((t < rays.t_max).sum()) if rays.any_hit else int(np.isfinite(t).sum())}
    if seconds is not None:
        out["seconds"] = float(seconds)
        out["rays_per_s"] = rays.n / seconds if seconds > 0 else float("inf")
    return out
