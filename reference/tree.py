"""One pixel's Whitted ray tree (docs/command_line.md `tree`), traced by the oracle and listed as nodes.

`trace_pixel` traces the pixel's primary ray with `reference.whitted.trace_tree` (jit-compiled,
one ray, every field recorded) and `pixel_tree` lists the nodes that were spawned, in the
JSON form of docs/command_line.md:

    {"pixel": [i, j], "value": rgb,
     "nodes": [{"id", "parent", "kind", "level", "origin", "direction", "hit", "local", "weight",
                "blocked", ...}]}

Node ids are depth-first: a node, its shadow rays, then its reflected and its transmitted subtree.
A shadow ray is a node of kind "shadow" under the hit it leaves, with local = weight = 0 (it adds
nothing to the sum; what its light adds is in the parent's local) and the same level as its parent
(shadow rays do not count against max_depth). Only shadow rays that are cast are listed: a light
behind the surface (N·L ≤ 0) or of zero intensity has none. `accumulate` is the post-order sum

    value(node) = local + Σ_children weight ⊙ value(child),

which equals "value", the rendered pixel. Extra keys: "slot" (the node's slot in the RayTree
arrays), "throughput" (product of the weights from the root), "contribution" (throughput ⊙ local,
what the node adds to the pixel), "value" (its subtree's sum), "material"; a shadow ray adds
"light", "target" (the light's position), "distance", "contribution" (what the light adds to the
parent's local) and "pixel_contribution" (the same, times the parent's throughput).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .camera import pixel_coordinates, primary_rays
from .film import dtype_of, precision_scope
from .intersection import closest_hit, surface_at
from .scene import astype
from .execution.trees import NODE_BUDGET, grown_capacity, too_deep
from .whitted import Features, require_finite_depth, trace_tree

FIRST_CAPACITY = 64  # node slots a pixel's tree starts with; doubled (at least) while it overflows


class PixelError(ValueError):
    """A pixel that is not in the image."""


def check_pixel(loaded, i, j):
    if not (0 <= i < loaded.width and 0 <= j < loaded.height):
        raise PixelError(f"--pixel {i} {j} lies outside the {loaded.width}×{loaded.height} image "
                         f"(0 ≤ I < {loaded.width}, 0 ≤ J < {loaded.height})")


@functools.partial(jax.jit, static_argnames=("width", "height", "max_depth", "features", "capacity"))
def _pixel_tree(scene, pixel, width, height, max_depth, features, capacity):
    # the same primary ray as render's tiles: pixel index j·W + i, through its centre
    i, j = pixel_coordinates(pixel, width)
    o, d = primary_rays(scene.camera, i, j, width, height)
    t = trace_tree(scene, o, d, max_depth, features, capacity, record="full")
    n_dot_l = jnp.sum(t.normal[..., None, :] * t.shadow_direction, axis=-1)
    blocker = closest_hit(scene, t.shadow_origin, t.shadow_direction,
                          t_max=t.shadow_distance - scene.epsilon).t
    # the tree keeps no material: the node's ray is intersected again to name it
    material = surface_at(scene, t.origin, t.direction, closest_hit(scene, t.origin, t.direction)).material
    return t, n_dot_l, blocker, material


def trace_pixel(loaded, i, j, precision="float32", features=None):
    """The oracle's RayTree of pixel (i, j) as NumPy arrays (node slots, the first is the primary
    ray), with N·L, the distance to each shadow ray's blocker (inf where none) and each node's
    material index."""
    check_pixel(loaded, i, j)
    require_finite_depth(loaded.max_depth)
    capacity = FIRST_CAPACITY
    with precision_scope(precision):
        scene = astype(loaded.scene, dtype_of(precision))
        pixel = jnp.asarray([j * loaded.width + i], jnp.int32)
        while True:
            out = _pixel_tree(scene, pixel, loaded.width, loaded.height, loaded.max_depth,
                              features or Features(), capacity)
            tree = out[0]
            if not bool(tree.overflow):
                return jax.tree_util.tree_map(np.asarray, jax.device_get(out))
            grown = grown_capacity(int(tree.needed), int(tree.depth), loaded.max_depth, capacity)
            if grown > NODE_BUDGET:
                raise too_deep(f"the ray tree of pixel {i}, {j}", NODE_BUDGET, loaded.max_depth)
            capacity = grown


def _vec(x):
    return [float(c) for c in x]


def pixel_tree(loaded, i, j, precision="float32", features=None) -> dict:
    """Pixel (i, j)'s ray tree in the JSON form of docs/command_line.md (a dict of plain Python values)."""
    t, n_dot_l, blocker, material = trace_pixel(loaded, i, j, precision, features)
    lights = loaded.scene.lights
    n_lights = int(lights.count)
    nodes = []
    # depth first without recursion (a tree may be thousands of levels deep): (slot, kind, parent id,
    # parent's throughput, level), the reflected child popped before the transmitted one
    stack = [(0, "primary", None, np.ones(3), 1)]
    while stack:
        k, kind, parent, throughput, level = stack.pop()
        throughput = throughput * t.weight[k].astype(np.float64)
        local = t.local[k].astype(np.float64)
        node_id = len(nodes)
        nodes.append({
            "id": node_id, "parent": parent, "kind": kind, "level": level,
            "origin": _vec(t.origin[k]), "direction": _vec(t.direction[k]),
            "hit": _vec(t.point[k]) if t.hit[k] else None,
            "local": _vec(t.local[k]), "weight": _vec(t.weight[k]), "blocked": False,
            "slot": int(k), "throughput": _vec(throughput), "contribution": _vec(throughput * local),
            "value": _vec(t.value[k]), "material": loaded.material_names[int(material[k])] if t.hit[k] else None,
        })
        if t.hit[k]:
            for l in range(n_lights):
                if not (n_dot_l[k, l] > 0 and np.any(lights.intensity[l] > 0)):
                    continue  # no shadow ray is needed: the light is behind the surface
                blocked = bool(t.shadow_blocked[k, l])
                o, d = t.shadow_origin[k, l], t.shadow_direction[k, l]
                stop = blocker[k, l]
                contribution = t.shadow_contribution[k, l].astype(np.float64)
                nodes.append({
                    "id": len(nodes), "parent": node_id, "kind": "shadow", "level": level,
                    "origin": _vec(o), "direction": _vec(d),
                    "hit": _vec(o + stop * d) if blocked and np.isfinite(stop) else None,
                    "local": [0.0, 0.0, 0.0], "weight": [0.0, 0.0, 0.0], "blocked": blocked,
                    "light": l, "target": _vec(lights.position[l]),
                    "distance": float(t.shadow_distance[k, l]),
                    "contribution": _vec(contribution), "pixel_contribution": _vec(throughput * contribution),
                })
        for child, child_kind in reversed(list(zip(t.child[k], ("reflected", "transmitted")))):
            if child >= 0:
                stack.append((int(child), child_kind, node_id, throughput, level + 1))

    return {"pixel": [int(i), int(j)], "value": _vec(t.value[0]), "nodes": nodes,
            "scene": loaded.name, "width": loaded.width, "height": loaded.height,
            "max_depth": loaded.max_depth, "precision": str(precision)}


def accumulate(nodes) -> np.ndarray:
    """The post-order sum of a node list: value(root) with value = local + Σ weight ⊙ value(child).

    Children are summed in the order they are listed; a node's children follow it (depth first),
    so the nodes are evaluated from the last to the first, without recursion."""
    order = {n["id"]: k for k, n in enumerate(nodes)}
    children = [[] for _ in nodes]
    root = None
    for k, n in enumerate(nodes):
        if n["parent"] is None:
            root = k if root is None else root
        else:
            children[order[n["parent"]]].append(k)
    value = [None] * len(nodes)
    pending = [root]
    post = []
    while pending:  # a post order of the tree: every node after its children
        k = pending.pop()
        post.append(k)
        pending.extend(children[k])
    for k in reversed(post):
        v = np.asarray(nodes[k]["local"], np.float64)
        for c in children[k]:
            v = v + np.asarray(nodes[c]["weight"], np.float64) * value[c]
        value[k] = v
    return value[root]
