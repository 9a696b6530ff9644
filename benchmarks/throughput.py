"""Intersection throughput: rays per second for primary and shadow rays.

    python -m gi_oracle.benchmarks.throughput [--size 512] [--triangles 200000] [--backends oracle,embree] [--json R.json]

Scenes: the bundled Cornell box (32 triangles, brute force) and a closed bumpy sphere of
≥ 100k triangles (through the BVH) inside it. Primary rays are the camera's pixel centres; shadow
rays go from each primary hit to the centre of the Cornell light. Each figure is the best of
`--repeat` timed runs after a warm-up run (compilation is reported separately). The Embree
backend (`pip install embreex`) runs the same rays when it is installed.
"""

import argparse
import json
import time

import numpy as np


def bumpy_sphere(n_triangles, center, radius, seed=0):
    """A closed latitude–longitude sphere of about n_triangles triangles with random radii."""
    lat = max(4, int(np.sqrt(n_triangles / 4)))
    lon = 2 * lat
    rng = np.random.default_rng(seed)
    th = np.pi * np.arange(lat + 1) / lat
    ph = 2 * np.pi * np.arange(lon) / lon
    r = radius * (1 + 0.05 * rng.random((lat + 1, lon)))
    r[0], r[-1] = radius, radius
    x = r * np.sin(th)[:, None] * np.cos(ph)[None]
    y = r * np.cos(th)[:, None] * np.ones_like(ph)[None]
    z = r * np.sin(th)[:, None] * np.sin(ph)[None]
    v = np.stack([x, y, z], -1).reshape(-1, 3) + center
    a, b = np.meshgrid(np.arange(lat), np.arange(lon), indexing="ij")
    p, q = a * lon + b, a * lon + (b + 1) % lon
    s, t = (a + 1) * lon + b, (a + 1) * lon + (b + 1) % lon
    upper = np.stack([p, t, q], -1)[1:].reshape(-1, 3)
    lower = np.stack([p, s, t], -1)[:-1].reshape(-1, 3)
    return v, np.concatenate([upper, lower])


def scenes(n_triangles):
    from gi_oracle.scenes import load_scene, scene_from_dict

    box = load_scene("cornell_box")
    v, f = bumpy_sphere(n_triangles, np.array([278.0, 200.0, 280.0]), 150.0)
    raw = json.loads(json.dumps(box.raw))
    raw["shapes"] = [s for s in raw["shapes"] if s.get("name") in ("floor", "ceiling", "back_wall", "light")]
    # append the mesh triangles directly (no file): same loader path as a mesh shape
    raw["shapes"] += [{"type": "triangle", "vertices": v[t].tolist(), "material": "white"} for t in f]
    mesh = scene_from_dict(raw, box.path)
    return {"cornell_box": box, f"mesh_{len(f) // 1000}k": mesh}


def _rays(loaded, size):
    import jax.numpy as jnp

    from gi_oracle.reference.camera import primary_rays
    from gi_oracle.reference.scene import astype

    scene = astype(loaded.scene, jnp.float32)
    i, j = np.meshgrid(np.arange(size), np.arange(size))
    o, d = primary_rays(scene.camera, jnp.asarray(i.ravel()), jnp.asarray(j.ravel()), size, size)
    return scene, o, d


def oracle(loaded, size, repeat):
    import jax
    import jax.numpy as jnp

    from gi_oracle.reference.intersection import closest_hit, occluded, surface_at

    scene, o, d = _rays(loaded, size)
    light = jnp.asarray([278.0, 548.3, 279.5], jnp.float32)
    primary = jax.jit(lambda s, a, b: closest_hit(s, a, b).t)

    @jax.jit
    def shadow_rays(s, a, b):
        hit = closest_hit(s, a, b)
        p = surface_at(s, a, b, hit).point
        to = light - p
        dist = jnp.linalg.norm(to, axis=-1)
        return p + 1e-2 * to / dist[:, None], to / dist[:, None], dist

    shadow = jax.jit(lambda s, a, b, t: occluded(s, a, b, t))
    out = {}
    t0 = time.perf_counter()
    primary(scene, o, d).block_until_ready()
    out["primary_compile_s"] = time.perf_counter() - t0
    so, sd, sdist = shadow_rays(scene, o, d)
    t0 = time.perf_counter()
    shadow(scene, so, sd, sdist - 1.0).block_until_ready()
    out["shadow_compile_s"] = time.perf_counter() - t0
    n = o.shape[0]
    for name, fn, args in (("primary", primary, (scene, o, d)), ("shadow", shadow, (scene, so, sd, sdist - 1.0))):
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn(*args).block_until_ready()
            best = min(best, time.perf_counter() - t0)
        out[f"{name}_rays_per_s"] = n / best
    return out


def embree(loaded, size, repeat):
    import embreex.rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    scene, o, d = _rays(loaded, size)
    tris = np.stack([np.asarray(scene.tri_v0), np.asarray(scene.tri_v1), np.asarray(scene.tri_v2)], 1)
    rt = rtcs.EmbreeScene()
    TriangleMesh(rt, tris.astype(np.float32))
    o, d = np.asarray(o, np.float32), np.asarray(d, np.float32)
    out = {}
    best = np.inf
    for _ in range(repeat + 1):
        t0 = time.perf_counter()
        rt.run(o, d, output=1)
        best = min(best, time.perf_counter() - t0)
    out["primary_rays_per_s"] = len(o) / best
    return out


BACKENDS = {"oracle": oracle, "embree": embree}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="gi-oracle bench intersect", description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512, help="image side: size² primary rays")
    parser.add_argument("--triangles", type=int, default=200_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--backends", default="oracle,embree")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    results = {}
    for scene_name, loaded in scenes(args.triangles).items():
        n_tri = int(loaded.scene.tri_v0.shape[0])
        for backend in args.backends.split(","):
            try:
                r = BACKENDS[backend](loaded, args.size, args.repeat)
            except ImportError:
                print(f"{backend:>7}  {scene_name}: not installed (pip install gi-oracle[bench])")
                continue
            results[f"{backend}/{scene_name}"] = dict(r, triangles=n_tri, rays=args.size ** 2)
            figures = "  ".join(f"{k} {v:,.3g}" for k, v in r.items())
            print(f"{backend:>7}  {scene_name} ({n_tri} triangles): {figures}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    main()
