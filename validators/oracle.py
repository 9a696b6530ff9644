"""The oracle as an implementation of the student functions (docs/student_functions.md): the one module of validators/ that calls
gi_oracle.reference (the laws judge by their own closed forms; reports show the oracle's answer
beside the student's).

The reference functions run in JAX, float64 switched on around each call only (jax.enable_x64), so
the rest of the process keeps its own JAX precision; numpy float64 in, numpy float64 out, None for
a miss or total internal reflection.
"""

import math

import numpy as np

_ORACLE = None


def oracle_implementation():
    """name → callable for every function of the student functions (docs/student_functions.md), intersect_mesh included."""
    global _ORACLE
    if _ORACLE is None:
        _ORACLE = _build_oracle()
    return _ORACLE


def oracle_answer(function, args):
    """The oracle's answer to one call (None where it has none or cannot take the arguments)."""
    try:
        return oracle_implementation()[function](*args)
    except Exception:
        return None


def _build_oracle():
    import jax

    from gi_oracle.reference import illumination, intersection, optics

    def mesh_hits(o, d, v0, v1, v2):
        return jax.vmap(intersection.intersect_triangle, in_axes=(None, None, 0, 0, 0))(o, d, v0, v1, v2)

    jitted = {
        "reflect": jax.jit(optics.reflect),
        "refract": jax.jit(optics.refract),
        "intersect_sphere": jax.jit(intersection.intersect_sphere),
        "intersect_triangle": jax.jit(intersection.intersect_triangle),
        "intersect_mesh": jax.jit(mesh_hits),
        "shade_phong": jax.jit(illumination.shade_phong),
        "fresnel_dielectric": jax.jit(optics.fresnel_dielectric),
    }

    def run(name, *args):
        with jax.enable_x64(True):
            arrays = [np.asarray(a, dtype=np.float64) for a in args]
            return jax.tree_util.tree_map(np.asarray, jitted[name](*arrays))

    def reflect(d, n):
        return np.asarray(run("reflect", d, n), dtype=np.float64)

    def refract(d, n, n1, n2):
        t, valid = run("refract", d, n, n1, n2)
        return np.asarray(t, dtype=np.float64) if bool(valid) else None

    def intersect_sphere(o, d, c, r):
        t = float(run("intersect_sphere", o, d, c, r))
        return t if math.isfinite(t) else None

    def intersect_triangle(o, d, v0, v1, v2):
        t, u, v = (float(x) for x in run("intersect_triangle", o, d, v0, v1, v2))
        return (t, u, v) if math.isfinite(t) else None

    def intersect_mesh(o, d, vertices, faces):
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        t, u, v = run("intersect_mesh", o, d, vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]])
        face = int(np.argmin(t))
        return (float(t[face]), face, float(u[face]), float(v[face])) if math.isfinite(t[face]) else None

    def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
        return np.asarray(run("shade_phong", n, l, v, ka, kd, ks, ns, ambient, light), dtype=np.float64)

    def fresnel_dielectric(cos_i, n1, n2):
        return float(run("fresnel_dielectric", cos_i, n1, n2))

    return {"reflect": reflect, "refract": refract, "intersect_sphere": intersect_sphere,
            "intersect_triangle": intersect_triangle, "shade_phong": shade_phong,
            "fresnel_dielectric": fresnel_dielectric, "intersect_mesh": intersect_mesh}
