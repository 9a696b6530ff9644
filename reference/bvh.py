"""Bounding-volume hierarchy over triangles, built on the host with NumPy.

Binned surface-area heuristic (Wald 2007; pbrt-v4 §7.3.2): at each node the triangles' centroids
are dropped into SAH_BINS bins along each axis and the node is split at the bin boundary of least
area(L)·n(L) + area(R)·n(R). The builder works a level at a time, every node of the level in the
same few NumPy calls (sorts and segmented reductions). A node of at most LEAF_SIZE triangles is a
leaf (the kernel tests a leaf in LEAF_SIZE slots, so a smaller leaf costs the same); a node whose
centroids all fall in one bin is split at its median instead. Moving triangles are bounded over the whole shutter interval (linear
motion: the union of the boxes at its two ends).

The tree is flattened depth first: an inner node's left child is the next node, its right child is
the node `first`; a leaf has `count` > 0 triangles starting at `first` in the reordered triangle
list. For the stackless walk (reference.traversal) each node also gets, for each of the eight
octants of ray direction, where a ray goes next when it enters the node (`hit`: the nearer child
first, judged by the children's box centres along the octant's diagonal) and when it misses it
or has done its leaf (`miss`: the next subtree in that order; N past the last node).
"""

import numpy as np

LEAF_SIZE = 16  # most triangles per leaf: a leaf test is (16 × queue) dense work, wide enough to fill the vector lanes
SAH_BINS = 16  # bins per axis of the binned SAH (Wald 2007 finds 16–32 within a few per cent of the full sweep)
BRUTE_FORCE_MAX_TRIANGLES = 256  # above this, triangles are traversed through the BVH (below, testing all is cheaper)
OCTANT_SIGNS = np.array([[-1.0 if (s >> (2 - a)) & 1 else 1.0 for a in range(3)] for s in range(8)])  # octant s: bit 2 = x < 0


def _triangle_boxes(v0, v1, v2, velocity, shutter):
    tri = np.stack([v0, v1, v2], axis=1).astype(np.float64)  # (T, 3, 3)
    lo_t, hi_t = tri.min(axis=1), tri.max(axis=1)
    if velocity is not None and np.any(velocity):
        for s in shutter:
            moved = tri + np.asarray(velocity, np.float64)[:, None, :] * s
            lo_t = np.minimum(lo_t, moved.min(axis=1))
            hi_t = np.maximum(hi_t, moved.max(axis=1))
    return lo_t, hi_t


def _half_area(lo, hi):
    e = np.maximum(hi - lo, 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _group_bounds(key, n_groups, lo, hi, fill):
    """Per group g < n_groups: the min of lo and the max of hi over the rows whose key is g ((n_groups, 3)
    each; `fill`, −fill for a group without rows). A stable sort and reduceat, not ufunc.at (slow
    over (n, 3) rows)."""
    order = np.argsort(key, kind="stable")
    ks = key[order]
    starts = np.flatnonzero(np.concatenate([[True], ks[1:] != ks[:-1]])) if len(ks) else np.zeros(0, np.int64)
    glo = np.full((n_groups, 3), fill)
    ghi = np.full((n_groups, 3), -fill)
    if len(ks):
        glo[ks[starts]] = np.minimum.reduceat(lo[order], starts, axis=0)
        ghi[ks[starts]] = np.maximum.reduceat(hi[order], starts, axis=0)
    return glo, ghi


def _segment_bounds(offsets, lo, hi):
    """min of lo and max of hi over consecutive segments starting at `offsets` (none empty)."""
    return np.minimum.reduceat(lo, offsets, axis=0), np.maximum.reduceat(hi, offsets, axis=0)


def _sah_split(lo_t, hi_t, centroid, seg, n_seg, sizes, bins):
    """For each segment (node) of a level: the chosen axis, the bin of each triangle along it and the
    last bin of the left side (−1 where no bin boundary separates the centroids)."""
    big = 1e300  # empty bins: a box that any real one replaces (and whose extent stays finite)
    cmin, cmax = _segment_bounds(np.cumsum(sizes) - sizes, centroid, centroid)
    extent = cmax - cmin
    scale = np.where(extent > 0, bins / np.where(extent > 0, extent, 1.0), 0.0)
    b = np.clip(((centroid - cmin[seg]) * scale[seg]).astype(np.int64), 0, bins - 1)  # (n, 3)
    best_cost = np.full(n_seg, np.inf)
    best_axis = np.zeros(n_seg, np.int64)
    best_bin = np.full(n_seg, -1, np.int64)
    for axis in range(3):
        key = seg * bins + b[:, axis]
        count = np.bincount(key, minlength=n_seg * bins).reshape(n_seg, bins)
        blo, bhi = _group_bounds(key, n_seg * bins, lo_t, hi_t, big)
        blo, bhi = blo.reshape(n_seg, bins, 3), bhi.reshape(n_seg, bins, 3)
        left_n = np.cumsum(count, axis=1)[:, :-1]
        left_a = _half_area(np.minimum.accumulate(blo, axis=1), np.maximum.accumulate(bhi, axis=1))[:, :-1]
        right_a = _half_area(np.minimum.accumulate(blo[:, ::-1], axis=1),
                             np.maximum.accumulate(bhi[:, ::-1], axis=1))[:, ::-1][:, 1:]
        right_n = sizes[:, None] - left_n
        cost = np.where((left_n > 0) & (right_n > 0), left_a * left_n + right_a * right_n, np.inf)
        k = np.argmin(cost, axis=1)
        c = cost[np.arange(n_seg), k]
        better = c < best_cost
        best_cost = np.where(better, c, best_cost)
        best_axis = np.where(better, axis, best_axis)
        best_bin = np.where(better, k, best_bin)
    return best_axis, b, best_bin, extent


def build_bvh(v0, v1, v2, velocity=None, shutter=(0.0, 0.0), leaf_size=LEAF_SIZE, bins=SAH_BINS):
    """Returns (order, lo, hi, first, count): the triangle permutation and the flattened nodes."""
    lo_t, hi_t = _triangle_boxes(v0, v1, v2, velocity, shutter)
    centroid = 0.5 * (lo_t + hi_t)
    n = len(lo_t)
    order = np.arange(n)
    # nodes in the order they are made (level by level); renumbered depth first at the end
    node_lo, node_hi, node_start, node_size, node_left = [], [], [], [], []
    seg_start, seg_size, seg_node = np.array([0]), np.array([n]), np.array([0])
    n_made = 1
    while len(seg_start):
        n_seg = len(seg_start)
        seg = np.repeat(np.arange(n_seg), seg_size)  # segment of each position of this level
        pos = np.repeat(seg_start - np.cumsum(seg_size) + seg_size, seg_size) + np.arange(seg_size.sum())
        tri = order[pos]
        lo, hi = _segment_bounds(np.cumsum(seg_size) - seg_size, lo_t[tri], hi_t[tri])
        left = np.full(n_seg, -1, np.int64)
        inner = seg_size > leaf_size
        if inner.any():
            axis, b, split, extent = _sah_split(lo_t[tri], hi_t[tri], centroid[tri], seg, n_seg, seg_size, bins)
            side = b[np.arange(len(tri)), axis[seg]] > split[seg]  # True: right
            # no boundary separates the centroids: split at the median position along the longest axis
            median = inner & (split < 0)
            if median.any():
                long_axis = np.argmax(extent, axis=1)
                value = centroid[tri, long_axis[seg]]
                rank = np.empty(len(tri), np.int64)
                by = np.lexsort((np.arange(len(tri)), value, seg))
                rank[by] = np.arange(len(tri)) - np.repeat(np.cumsum(seg_size) - seg_size, seg_size)
                side = np.where(median[seg], rank >= seg_size[seg] // 2, side)
            side &= inner[seg]
            perm = np.lexsort((side, seg))  # stable: each segment stays in place, its left side first
            order[pos] = tri[perm]
            n_left = np.bincount(seg, weights=~side, minlength=n_seg).astype(np.int64)
            k = np.nonzero(inner)[0]
            left[k] = n_made + 2 * np.arange(len(k))
            n_made += 2 * len(k)
            next_start = np.stack([seg_start[k], seg_start[k] + n_left[k]], 1).ravel()
            next_size = np.stack([n_left[k], seg_size[k] - n_left[k]], 1).ravel()
            next_node = np.stack([left[k], left[k] + 1], 1).ravel()
        else:
            next_start = next_size = next_node = np.zeros(0, np.int64)
        node_lo.append((seg_node, lo))
        node_hi.append(hi)
        node_start.append(seg_start)
        node_size.append(seg_size)
        node_left.append(left)
        seg_start, seg_size, seg_node = next_start, next_size, next_node

    ids = np.concatenate([s for s, _ in node_lo])
    made = np.empty(n_made, np.int64)
    made[ids] = np.arange(n_made)  # position in the concatenated level arrays of each node made
    cat = lambda parts: np.concatenate(parts)[made]  # noqa: E731 -- by node id
    b_lo, b_hi = cat([x for _, x in node_lo]), cat(node_hi)
    b_start, b_size, b_left = cat(node_start), cat(node_size), cat(node_left)
    # depth-first renumbering: left child next, right child after the left subtree
    dfs = np.empty(n_made, np.int64)
    stack, k = [0], 0
    while stack:
        node = stack.pop()
        dfs[k] = node
        k += 1
        if b_left[node] >= 0:
            stack.append(b_left[node] + 1)
            stack.append(b_left[node])
    new = np.empty(n_made, np.int64)
    new[dfs] = np.arange(n_made)
    is_inner = b_left[dfs] >= 0
    first = np.where(is_inner, new[np.maximum(b_left[dfs] + 1, 0)], b_start[dfs])
    count = np.where(is_inner, 0, b_size[dfs])
    return order, b_lo[dfs], b_hi[dfs], first, count


def traversal_links(lo, hi, first, count):
    """(hit, miss), (8, N) int32 each: for each octant of ray direction, the node a ray goes on to
    after node k when it enters k's box and when it misses it (see the module's text). A leaf's hit
    is its miss: a ray that has done a leaf goes on as if it had missed it."""
    n = len(count)
    inner = np.nonzero((count == 0) & (first > np.arange(n)))[0]  # (empty_bvh's one node is no inner node)
    left, right = inner + 1, first[inner]
    centre = lo + hi
    nearer_left = (centre[left] - centre[right]) @ OCTANT_SIGNS.T <= 0  # (inner, 8)
    parent = np.full(n, -1, np.int64)
    parent[left], parent[right] = inner, inner
    depth = np.zeros(n, np.int64)
    for k in range(n):  # parents come before their children in depth-first order
        if parent[k] >= 0:
            depth[k] = depth[parent[k]] + 1
    hit = np.empty((8, n), np.int64)
    miss = np.empty((8, n), np.int64)
    near = np.where(nearer_left, left[:, None], right[:, None]).T  # (8, inner)
    far = np.where(nearer_left, right[:, None], left[:, None]).T
    by_depth = [inner[depth[inner] == d] for d in range(int(depth.max()) + 1)] if n else []
    slot = np.empty(n, np.int64)
    slot[inner] = np.arange(len(inner))
    miss[:, 0] = n
    for level in by_depth:  # a node's miss is known before its children's
        s = slot[level]
        rows = np.arange(8)[:, None]
        miss[rows, near[:, s]] = far[:, s]
        miss[rows, far[:, s]] = miss[:, level]
    hit[:] = miss
    hit[:, inner] = near
    return hit.astype(np.int32), miss.astype(np.int32)


def empty_bvh():
    """A single empty leaf: the BVH of a scene that is traversed by brute force."""
    return np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, np.int64), np.zeros(1, np.int64)


def scene_bvh(v0, v1, v2, velocity=None, shutter=(0.0, 0.0)):
    """(order, (lo, hi, first, count, hit, miss)) for a scene's triangles: the BVH of reference.scene
    and the permutation to put the triangles in its order; above BRUTE_FORCE_MAX_TRIANGLES only
    (below, an empty leaf and the identity)."""
    n = len(v0)
    if n > BRUTE_FORCE_MAX_TRIANGLES:
        order, lo, hi, first, count = build_bvh(v0, v1, v2, velocity, shutter)
    else:
        order, (lo, hi, first, count) = np.arange(n), empty_bvh()
    hit, miss = traversal_links(lo, hi, first, count)
    return order, (lo, hi, first.astype(np.int32), count.astype(np.int32), hit, miss)
