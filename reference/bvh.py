"""Bounding-volume hierarchy over triangles, built on the host with NumPy.

A median split on the longest axis of the centroids' bounds (Kay & Kajiya 1986 boxes, the
"split in the middle of the primitives" of pbrt-v4 §7.3): O(n log n), no SAH cost model. The tree
is flattened depth first: an inner node's left child is the next node, its right child is the
node `first`; a leaf has `count` > 0 triangles starting at `first` in the reordered triangle list.
Moving triangles are bounded over the whole shutter interval (linear motion: the union of the
boxes at its two ends).
"""

import numpy as np

LEAF_SIZE = 8  # triangles per leaf: a leaf test is (8 × tile) dense work; measured against 2, 4 and 16 (bench intersect)


def build_bvh(v0, v1, v2, velocity=None, shutter=(0.0, 0.0), leaf_size=LEAF_SIZE):
    """Returns (order, lo, hi, first, count): the triangle permutation and the flattened nodes."""
    tri = np.stack([v0, v1, v2], axis=1)  # (T, 3, 3)
    lo_t, hi_t = tri.min(axis=1), tri.max(axis=1)
    if velocity is not None and np.any(velocity):
        for s in shutter:
            moved = tri + velocity[:, None, :] * s
            lo_t = np.minimum(lo_t, moved.min(axis=1))
            hi_t = np.maximum(hi_t, moved.max(axis=1))
    centroid = 0.5 * (lo_t + hi_t)
    n = len(tri)
    order = np.arange(n)
    max_nodes = 2 * max(1, (n + leaf_size - 1) // leaf_size) * 2
    lo = np.zeros((max_nodes, 3))
    hi = np.zeros((max_nodes, 3))
    first = np.zeros(max_nodes, np.int64)
    count = np.zeros(max_nodes, np.int64)
    n_nodes = 0
    # explicit stack of (start, end, node index, parent needing its right child set)
    stack = [(0, n, None)]
    while stack:
        start, end, parent = stack.pop()
        node = n_nodes
        n_nodes += 1
        if parent is not None:
            first[parent] = node
        idx = order[start:end]
        lo[node] = lo_t[idx].min(axis=0)
        hi[node] = hi_t[idx].max(axis=0)
        if end - start <= leaf_size:
            first[node], count[node] = start, end - start
            continue
        c = centroid[idx]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        mid = (end - start) // 2
        part = np.argpartition(c[:, axis], mid)
        order[start:end] = idx[part]
        # right half waits on the stack; the left half is built next, so it is node + 1
        stack.append((start + mid, end, node))
        stack.append((start, start + mid, None))
    return order, lo[:n_nodes], hi[:n_nodes], first[:n_nodes], count[:n_nodes]


def empty_bvh():
    """A single empty leaf: the BVH of a scene that is traversed by brute force."""
    return np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, np.int64), np.zeros(1, np.int64)
