"""The mesh laws (`intersect_mesh`) on real engines, at float32: the closing table of issue 20.

    python docs/examples/mesh_engines.py [--engines mitsuba-scalar,mitsuba-llvm,open3d,embree,warp]
                                         [--seeds 0,1] [--max-examples 1000] [--json table.json]

Each engine answers `intersect_mesh(o, d, vertices, faces) -> (t, face, u, v) | None` through its
own scene (one per mesh, built once), the way a renderer author's test suite would wrap it; each runs
in a process of its own (Mitsuba's variants are process-wide). Engines that are not installed are
skipped with a note. Prints one line per engine and seed: each law's status, "k of N" and the
examples float32 cannot decide.
"""

import argparse
import json
import subprocess
import sys

import numpy as np

ENGINES = ("mitsuba-scalar", "mitsuba-llvm", "open3d", "embree", "warp")
LAWS = ("the closest hit", "no leaks through a closed mesh")


def _cached(build):
    """One scene per mesh: the laws ask many rays of each."""
    cache = {}

    def scene(vertices, faces):
        key = (vertices.tobytes(), faces.tobytes())
        if key not in cache:
            cache.clear()
            cache[key] = build(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
        return cache[key]

    return scene


def mitsuba_engine(variant):
    import mitsuba as mi

    mi.set_variant(variant)

    def build(vertices, faces):
        mesh = mi.Mesh("mesh", vertex_count=len(vertices), face_count=len(faces),
                       has_vertex_normals=False, has_vertex_texcoords=False)
        params = mi.traverse(mesh)
        params["vertex_positions"] = vertices.ravel()
        params["faces"] = faces.ravel()
        params.update()
        return mi.load_dict({"type": "scene", "mesh": mesh})

    scene = _cached(build)

    def intersect_mesh(o, d, vertices, faces):
        ray = mi.Ray3f(mi.Point3f(*map(float, o)), mi.Vector3f(*map(float, d)))
        hit = scene(vertices, faces).ray_intersect_preliminary(ray)
        if not bool(np.asarray(hit.is_valid()).ravel()[0]):
            return None
        first = lambda x: float(np.asarray(x).ravel()[0])
        return (first(hit.t), int(np.asarray(hit.prim_index).ravel()[0]),
                first(hit.prim_uv[0]), first(hit.prim_uv[1]))

    return intersect_mesh


def open3d_engine():
    import open3d as o3d

    def build(vertices, faces):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(faces))
        return scene

    scene = _cached(build)

    def intersect_mesh(o, d, vertices, faces):
        rays = o3d.core.Tensor(np.concatenate([o, d]).astype(np.float32)[None])
        out = scene(vertices, faces).cast_rays(rays)
        t = float(out["t_hit"].numpy()[0])
        if not np.isfinite(t):
            return None
        u, v = out["primitive_uvs"].numpy()[0]
        return t, int(out["primitive_ids"].numpy()[0]), float(u), float(v)

    return intersect_mesh


def embree_engine():
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    def build(vertices, faces):
        scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene, vertices[faces.astype(np.int64)])
        return scene

    scene = _cached(build)

    def intersect_mesh(o, d, vertices, faces):
        out = scene(vertices, faces).run(np.asarray([o], np.float32), np.asarray([d], np.float32), output=1)
        face = int(out["primID"][0])
        if face < 0:
            return None
        return float(out["tfar"][0]), face, float(out["u"][0]), float(out["v"][0])

    return intersect_mesh


def warp_engine():
    import warp as wp

    wp.config.quiet = True
    wp.init()

    @wp.kernel
    def cast(mesh: wp.uint64, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
             out: wp.array(dtype=wp.vec4)):
        q = wp.mesh_query_ray(mesh, o[0], d[0], 1.0e30)
        if q.result:
            out[0] = wp.vec4(q.t, float(q.face), q.u, q.v)
        else:
            out[0] = wp.vec4(-1.0, -1.0, 0.0, 0.0)

    def build(vertices, faces):
        return wp.Mesh(points=wp.array(vertices, dtype=wp.vec3, device="cpu"),
                       indices=wp.array(faces.astype(np.int32).ravel(), dtype=wp.int32, device="cpu"))

    scene = _cached(build)
    out = wp.zeros(1, dtype=wp.vec4, device="cpu")

    def intersect_mesh(o, d, vertices, faces):
        mesh = scene(vertices, faces)
        wp.launch(cast, dim=1, inputs=[mesh.id, wp.array([o], dtype=wp.vec3, device="cpu"),
                                       wp.array([d], dtype=wp.vec3, device="cpu"), out], device="cpu")
        t, face, bu, bv = out.numpy()[0]
        if t < 0:
            return None
        # Warp's barycentrics weigh the vertices (u, v, 1 − u − v); the contract's weigh V1 by u, V2 by v
        return float(t), int(face), float(bv), float(1.0 - bu - bv)

    return intersect_mesh


def engine(name):
    if name == "mitsuba-scalar":
        return mitsuba_engine("scalar_rgb")
    if name == "mitsuba-llvm":
        return mitsuba_engine("llvm_ad_rgb")
    return {"open3d": open3d_engine, "embree": embree_engine, "warp": warp_engine}[name]()


def one_row(name, seed, max_examples):
    """The laws of intersect_mesh on one engine and seed, as a dict (run in a process of its own)."""
    from gi_oracle.validators import check_implementation

    report = check_implementation({"intersect_mesh": engine(name)}, precision="float32",
                                  max_examples=max_examples, seed=seed, rate_seconds=None)
    laws = {law.name: law for law in report.functions["intersect_mesh"].properties}
    return {"engine": name, "seed": seed, "laws": {
        law: {"status": laws[law].status, "violations": laws[law].violations, "of": laws[law].rate_examples,
              "undecidable": laws[law].undecidable, "examples": laws[law].examples,
              "counterexample": laws[law].example_text, "message": laws[law].message} for law in LAWS}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engines", default=",".join(ENGINES))
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--max-examples", type=int, default=1000)
    parser.add_argument("--json")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # engine:seed, in a child process
    args = parser.parse_args(argv)
    if args.one:
        name, seed = args.one.split(":")
        print(json.dumps(one_row(name, int(seed), args.max_examples)))
        return 0
    rows = []
    print(f"intersect_mesh at float32, {args.max_examples} examples per law "
          "(k of N violate; u: undecidable in float32)")
    print(f"{'engine':<16}{'seed':>5}  " + "  ".join(f"{law:<34}" for law in LAWS))
    for name in args.engines.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            child = subprocess.run([sys.executable, __file__, "--one", f"{name}:{seed}",
                                    "--max-examples", str(args.max_examples)], capture_output=True, text=True)
            if child.returncode:
                print(f"{name:<16}{seed:>5}  skipped: {(child.stderr.strip().splitlines() or ['?'])[-1]}")
                continue
            row = json.loads(child.stdout.strip().splitlines()[-1])
            rows.append(row)
            cells = [f"{r['status']:<7} {r['violations']} of {r['of']}, u {r['undecidable']}"
                     for r in row["laws"].values()]
            print(f"{name:<16}{seed:>5}  " + "  ".join(f"{c:<34}" for c in cells), flush=True)
    for row in rows:
        for law, r in row["laws"].items():
            if r["status"] == "failed":
                print(f"\n{row['engine']} seed {row['seed']}, {law}: {r['counterexample']}\n    {r['message']}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
