"""Ray-casting engines side by side: the oracle (float32, float64) and its peers, on the same rays.

Each engine takes a ray set's own geometry (benchmarks.rays: triangles (T, 3, 3), spheres (S, 4)),
so a ray file from anywhere runs on all of them, and answers closest-hit rays with (t, prim) and
any-hit (shadow) rays with a blocked flag. The peers are optional (`pip install gi-oracle[bench]`):
Embree 4 through `embreex` (one thread), Open3D's `RaycastingScene` (Embree inside, one thread
asked for), Mitsuba 3's `scene.ray_intersect` in its `llvm_ad_rgb` variant. Peers intersect
triangles only; a scene with spheres is skipped for them, with a note.
"""

import time

import numpy as np


class EngineUnavailable(Exception):
    """The engine cannot run here (not installed, or not for this geometry): skipped with a note."""


class Engine:
    """prepare(rays) once per ray set, then closest(o, d) -> (t, prim) or blocked(o, d, t_max) -> bool."""

    name = "?"

    def prepare(self, rays):
        raise NotImplementedError

    def closest(self, o, d):
        raise NotImplementedError

    def blocked(self, o, d, t_max):
        raise NotImplementedError

    def run(self, rays):
        """(t, prim) for closest-hit sets; for any-hit sets t = 0 (< t_max) and prim 0 where blocked."""
        if rays.any_hit:
            b = np.asarray(self.blocked(rays.origins, rays.directions, rays.t_max), bool)
            return np.where(b, 0.0, np.inf), np.where(b, 0, -1)
        t, prim = self.closest(rays.origins, rays.directions)
        t, prim = np.asarray(t, np.float64), np.asarray(prim, np.int64)
        miss = ~np.isfinite(t) | (prim < 0)
        return np.where(miss, np.inf, t), np.where(miss, -1, prim)


def _triangles_only(rays, name):
    if len(rays.spheres):
        raise EngineUnavailable(f"{name} intersects triangles only; this scene has {len(rays.spheres)} spheres")
    if not len(rays.triangles):
        raise EngineUnavailable(f"{name}: the scene has no triangles")


def oracle_scene(triangles, spheres, dtype):
    """An oracle Scene of bare geometry (the BVH built as the loader builds it) and the permutation
    from its triangle order back to the given one."""
    import jax.numpy as jnp

    from gi_oracle.reference import bvh as bvh_builder
    from gi_oracle.reference.scene import BVH, astype
    from gi_oracle.scenes import scene_from_dict

    template = scene_from_dict({
        "format": "gi-oracle-scene", "version": 1,
        "camera": {"position": [0, 0, -1], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 40,
                   "width": 2, "height": 2},
        "materials": {"m": {"kd": 0.5}}, "shapes": [{"type": "sphere", "center": [0, 0, 0], "radius": 1,
                                                     "material": "m"}]}).scene
    tris = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    n = len(tris)
    order, bvh = bvh_builder.scene_bvh(tris[:, 0], tris[:, 1], tris[:, 2])
    tris = tris[order]
    if n == 0:
        tris = np.zeros((1, 3, 3))
    sph = np.asarray(spheres, np.float64).reshape(-1, 4)
    if len(sph) == 0:
        sph = np.array([[0.0, 0.0, 0.0, -1.0]])
    scene = template._replace(
        tri_v0=tris[:, 0], tri_v1=tris[:, 1], tri_v2=tris[:, 2], tri_material=np.zeros(len(tris), np.int32),
        tri_velocity=np.zeros((len(tris), 3)), sphere_center=sph[:, :3], sphere_radius=sph[:, 3],
        sphere_material=np.zeros(len(sph), np.int32), sphere_velocity=np.zeros((len(sph), 3)),
        bvh=BVH(*bvh))
    return astype(scene, dtype), order, max(n, 1)


class Oracle(Engine):
    """The oracle's closest_hit / occluded, jitted once per ray-set shape."""

    def __init__(self, precision="float32"):
        self.precision = precision
        self.name = f"oracle-{precision}"

    def prepare(self, rays):
        import jax
        import jax.numpy as jnp

        from gi_oracle.reference.intersection import closest_hit, occluded

        self.dtype = jnp.float64 if self.precision == "float64" else jnp.float32
        with jax.enable_x64(self.precision == "float64"):
            self.scene, self.order, self.n_tri = oracle_scene(rays.triangles, rays.spheres, self.dtype)
        self.n_real = len(rays.triangles)
        self._closest = jax.jit(lambda s, o, d: closest_hit(s, o, d)[:2])
        self._blocked = jax.jit(occluded)
        self._x64 = self.precision == "float64"

    def _args(self, *arrays):
        import jax

        return [jax.device_put(np.asarray(a, self.dtype)) for a in arrays]

    def closest(self, o, d):
        import jax

        with jax.enable_x64(self._x64):
            t, prim = jax.block_until_ready(self._closest(self.scene, *self._args(o, d)))
        t, prim = np.asarray(t, np.float64), np.asarray(prim, np.int64)
        is_tri = prim < self.n_tri
        # back to the ray set's numbering: its triangles in its own order, then its spheres
        prim = np.where(is_tri, self.order[np.clip(prim, 0, len(self.order) - 1)] if len(self.order) else 0,
                        prim - self.n_tri + self.n_real)
        return t, prim

    def blocked(self, o, d, t_max):
        import jax

        with jax.enable_x64(self._x64):
            return np.asarray(jax.block_until_ready(self._blocked(self.scene, *self._args(o, d, t_max))))


class Embree(Engine):
    name = "embree"

    def prepare(self, rays):
        try:
            import embreex.rtcore_scene as rtcs
            from embreex.mesh_construction import TriangleMesh
        except ImportError:
            raise EngineUnavailable("embreex is not installed (pip install embreex)") from None
        _triangles_only(rays, self.name)
        self.scene = rtcs.EmbreeScene()
        self.mesh = TriangleMesh(self.scene, np.asarray(rays.triangles, np.float32))

    def closest(self, o, d):
        r = self.scene.run(np.asarray(o, np.float32), np.asarray(d, np.float32), output=1)
        hit = r["geomID"] >= 0
        return np.where(hit, r["tfar"], np.inf), np.where(hit, r["primID"], -1)

    def blocked(self, o, d, t_max):
        r = self.scene.run(np.asarray(o, np.float32), np.asarray(d, np.float32), query="OCCLUDED",
                           dists=np.asarray(t_max, np.float32))
        return np.asarray(r) >= 0


class Open3D(Engine):
    name = "open3d"

    def prepare(self, rays):
        try:
            import open3d as o3d
        except (ImportError, OSError) as e:
            raise EngineUnavailable(f"open3d is not importable ({e})") from None
        _triangles_only(rays, self.name)
        self.o3d = o3d
        v = np.asarray(rays.triangles, np.float32).reshape(-1, 3)
        f = np.arange(len(v), dtype=np.uint32).reshape(-1, 3)
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=1)
        self.scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))

    def _rays(self, o, d):
        return self.o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32))

    def closest(self, o, d):
        r = self.scene.cast_rays(self._rays(o, d), nthreads=1)
        t = r["t_hit"].numpy().astype(np.float64)
        prim = r["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t) & (prim != self.scene.INVALID_ID)
        return np.where(hit, t, np.inf), np.where(hit, prim, -1)

    def blocked(self, o, d, t_max):
        # one tfar for every ray: scale each direction by its t_max, so that the segment ends at t = 1
        scaled = np.asarray(d, np.float64) * np.asarray(t_max, np.float64)[:, None]
        r = self.scene.test_occlusions(self._rays(o, scaled), tfar=1.0, nthreads=1)
        return r.numpy().astype(bool) & (np.asarray(t_max) > 0)


class Mitsuba(Engine):
    name = "mitsuba"
    variant = "llvm_ad_rgb"

    def prepare(self, rays):
        try:
            import mitsuba as mi

            mi.set_variant(self.variant)
        except (ImportError, AttributeError, ValueError) as e:
            raise EngineUnavailable(f"mitsuba {self.variant} is not available ({e})") from None
        _triangles_only(rays, self.name)
        self.mi = mi
        v = np.asarray(rays.triangles, np.float32).reshape(-1, 3)
        mesh = mi.Mesh("bench", len(v), len(v) // 3)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(v.ravel())
        params["faces"] = mi.UInt32(np.arange(len(v), dtype=np.uint32))
        params.update()
        self.scene = mi.load_dict({"type": "scene", "mesh": mesh})

    def _ray(self, o, d, t_max=None):
        mi = self.mi
        o, d = np.asarray(o, np.float32), np.asarray(d, np.float32)
        ray = mi.Ray3f(mi.Point3f(o[:, 0], o[:, 1], o[:, 2]), mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))
        if t_max is not None:
            ray.maxt = mi.Float(np.asarray(t_max, np.float32))
        return ray

    def closest(self, o, d):
        si = self.scene.ray_intersect_preliminary(self._ray(o, d))
        t = np.array(si.t, np.float64)
        prim = np.array(si.prim_index, np.int64)
        hit = np.isfinite(t) & (t < 1e30)
        return np.where(hit, t, np.inf), np.where(hit, prim, -1)

    def blocked(self, o, d, t_max):
        return np.array(self.scene.ray_test(self._ray(o, d, t_max)), bool)


def engines(names):
    """Engine objects for a comma-separated list (oracle-float32, oracle-float64, embree, open3d, mitsuba)."""
    table = {"oracle-float32": lambda: Oracle("float32"), "oracle-float64": lambda: Oracle("float64"),
             "embree": Embree, "open3d": Open3D, "mitsuba": Mitsuba}
    out = []
    for name in names:
        if name not in table:
            raise ValueError(f"unknown engine {name!r}: use {', '.join(table)}")
        out.append(table[name]())
    return out


ENGINES = ("oracle-float32", "oracle-float64", "embree", "open3d", "mitsuba")


def timed(engine, rays, repeat):
    """(t, prim, best seconds of `repeat` runs after one warm-up run, the warm-up's seconds)."""
    t0 = time.perf_counter()
    t, prim = engine.run(rays)
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        engine.run(rays)
        best = min(best, time.perf_counter() - t0)
    return t, prim, best, first
