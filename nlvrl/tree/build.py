"""Light tree over virtual ray lights, built in numpy (no Mitsuba, no Dr.Jit).

A VRL is a segment light: origin (3,), unit direction (3,), length t and RGB
flux Φ (3,). The tree is a binary hierarchy of clusters as in Lightcuts
(Walter et al. 2005) and VRL lightcuts (Vibert et al. 2019): every node keeps
the axis-aligned box of its segments, its summed flux ΣΦ, its summed
intensity ΣΦ·t, its longest segment and a representative VRL.

Two builders, both O(n log n) and vectorised over nodes (Python loops run
over tree levels or merge rounds only):

- ``'lbvh'``: linear BVH of Karras 2012, "Maximizing parallelism in the
  construction of BVHs, octrees, and k-d trees". Segments are sorted by the
  Morton code of their midpoints; every internal node is found independently
  by a binary search for the range it covers and its split at the highest
  differing key bit.
- ``'ploc'``: agglomerative clustering, the fast variant of Walter et al. 2008,
  "Fast agglomerative clustering for rendering": instead of a k-d tree for
  nearest-neighbour queries it uses the locally-ordered search of Meister &
  Bittner 2018 (PLOC): in Morton order each cluster looks for its best partner
  within a small window, and mutually-best pairs merge, every round at once.
  The merge cost is the Lightcuts cluster metric, intensity × (box diagonal)².

``'ploc'`` is the default, by measurement: its lightcuts are 15–20 % smaller
(median cut of photon-path VRLs at ε = 0.02: 0.18 n against 0.23 n for 4096
VRLs, ``tests/test_tree.py::test_cut_fraction_falls_with_vrl_count``), and
every query pays for the cut, while the build is paid once and is cheap either
way (16k VRLs: 0.10 s 'ploc', 0.03 s 'lbvh', against the thesis's 11.1 s;
``python -m nlvrl.bench tree_build``).
"""
import dataclasses

import numpy as np

from ..luminance import LUMINANCE

METHODS = ("lbvh", "ploc")


@dataclasses.dataclass(frozen=True)
class LightTree:
    """A light tree as flat structure-of-arrays; node 0 is the root.

    Per node (``n_nodes`` = 2·n_vrls − 1 rows):

    ======================  ==============  ==================================================
    field                   dtype, shape    meaning
    ======================  ==============  ==================================================
    ``left``, ``right``     int32 (N,)      child node indices, −1 for a leaf
    ``parent``              int32 (N,)      parent node index, −1 for the root
    ``vrl``                 int32 (N,)      the VRL index of a leaf, −1 for an internal node
    ``bbox_min/max``        float32 (N, 3)  box of the node's segments (rounded outwards)
    ``power``               float32 (N, 3)  Σ Φ over the node's VRLs (RGB)
    ``intensity``           float32 (N, 3)  Σ Φ·t over the node's VRLs (RGB)
    ``length_max``          float32 (N,)    longest segment in the node
    ``rep``                 int32 (N,)      representative VRL (a descendant leaf's VRL)
    ``depth``               int32 (N,)      edges from the root
    ======================  ==============  ==================================================

    and per VRL, ``leaf_node`` (int32 (n_vrls,)): the node of its leaf.

    The representative of a node is drawn from its children's representatives
    with probability ∝ the luminance of the children's Σ Φ·t (Walter et al.
    2005), so a node's representative is VRL i with probability
    lum(Φ_i t_i) / lum(Σ Φ t); the draw is seeded and reproducible.
    """
    left: np.ndarray
    right: np.ndarray
    parent: np.ndarray
    vrl: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    power: np.ndarray
    intensity: np.ndarray
    length_max: np.ndarray
    rep: np.ndarray
    depth: np.ndarray
    leaf_node: np.ndarray
    method: str

    @property
    def n_nodes(self):
        return int(self.left.shape[0])

    @property
    def n_vrls(self):
        return int(self.leaf_node.shape[0])

    @property
    def is_leaf(self):
        return self.left < 0

    @property
    def max_depth(self):
        return int(self.depth.max())

    @property
    def nbytes(self):
        """Bytes held by the node and leaf arrays."""
        return sum(getattr(self, f.name).nbytes for f in dataclasses.fields(self)
                   if isinstance(getattr(self, f.name), np.ndarray))


def build_tree(origin, direction, length, power, method="ploc", seed=0):
    """Build a :class:`LightTree` over n VRLs.

    ====================  ============  ====================================================
    parameter             shape         meaning
    ====================  ============  ====================================================
    ``origin``            (n, 3)        segment start points
    ``direction``         (n, 3)        unit propagation directions
    ``length``            (n,)          segment lengths t ≥ 0
    ``power``             (n, 3)        RGB flux Φ ≥ 0
    ``method``            str           ``'ploc'`` (agglomerative, Walter 2008 / Meister
                                        2018; default) or ``'lbvh'`` (Karras 2012)
    ``seed``              int           seed of the representative draw
    ====================  ============  ====================================================

    Raises ValueError naming the parameter for empty input, wrong or
    mismatched shapes, non-finite values, non-unit directions, negative
    lengths or flux, and unknown methods.
    """
    origin, direction, length, power = _validated(origin, direction, length, power)
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    end = origin + direction * length[:, None]
    lo, hi = np.minimum(origin, end), np.maximum(origin, end)
    n = origin.shape[0]
    if n == 1:
        left = right = parent = np.array([-1], np.int32)
        vrl_of_leaf = np.array([0], np.int64)
    else:
        builder = _karras_hierarchy if method == "lbvh" else _ploc_hierarchy
        left, right, vrl_of_leaf = builder(lo, hi, power * length[:, None])
        parent = np.full(2 * n - 1, -1, np.int32)
        internal = np.flatnonzero(left >= 0)
        parent[left[internal]] = internal
        parent[right[internal]] = internal
    return _aggregate(left, right, parent, vrl_of_leaf, lo, hi, power, length, method, seed)


def split_segments(origin, direction, length, power, max_length):
    """VRLs cut into pieces no longer than ``max_length``, each VRL into equal pieces.

    A VRL's contribution is Φ times an integral along its length, so the
    pieces' contributions add up to the VRL's exactly; a tree over the pieces
    has smaller boxes than one over long VRLs, hence tighter bounds and
    smaller cuts. ``max_length`` ≤ 0 or ∞ leaves the VRLs whole.

    Returns ``(origin, direction, length, power, source)``, the pieces' arrays
    as :func:`build_tree` takes them and ``source`` (int64 (m,)), the VRL each
    piece comes from; pieces of one VRL are consecutive, in order along it.
    """
    origin, direction, length, power = _validated(origin, direction, length, power)
    if not max_length > 0 or not np.isfinite(max_length):
        return origin, direction, length, power, np.arange(len(length))
    pieces = np.maximum(np.ceil(length / max_length), 1).astype(np.int64)
    source = np.repeat(np.arange(len(length)), pieces)
    number = np.arange(len(source)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    piece_length = (length / pieces)[source]
    piece_origin = origin[source] + direction[source] * (number * piece_length)[:, None]
    return piece_origin, direction[source], piece_length, power[source], source


def _validated(origin, direction, length, power):
    arrays = {}
    for name, value, trailing in (("origin", origin, (3,)), ("direction", direction, (3,)),
                                  ("length", length, ()), ("power", power, (3,))):
        a = np.asarray(value, dtype=np.float64)
        if a.ndim != 1 + len(trailing) or a.shape[1:] != trailing:
            raise ValueError(f"{name}: expected shape (n, {', '.join(map(str, trailing))})"
                             .replace(", )", ")") + f", got {a.shape}")
        if a.shape[0] == 0:
            raise ValueError(f"{name}: empty input, a light tree needs at least one VRL")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains non-finite values")
        arrays[name] = a
    n = arrays["origin"].shape[0]
    for name, a in arrays.items():
        if a.shape[0] != n:
            raise ValueError(f"{name}: has {a.shape[0]} rows but origin has {n}")
    if np.any(np.abs(np.linalg.norm(arrays["direction"], axis=1) - 1.0) > 1e-4):
        raise ValueError("direction: rows must be unit vectors")
    if np.any(arrays["length"] < 0):
        raise ValueError("length: must be non-negative")
    if np.any(arrays["power"] < 0):
        raise ValueError("power: must be non-negative")
    return arrays["origin"], arrays["direction"], arrays["length"], arrays["power"]


# ---------------------------------------------------------------- Morton codes

def _morton_order(points, bits):
    """Argsort of ``points`` (n, 3) by their ``3·bits``-bit Morton code, and the sorted codes."""
    lo = points.min(axis=0)
    extent = float((points.max(axis=0) - lo).max())
    # One scale for all axes keeps the cells cubic in elongated scenes.
    scale = (2 ** bits - 1) / extent if extent > 0 else 0.0
    cells = np.minimum(((points - lo) * scale).astype(np.uint64), np.uint64(2 ** bits - 1))
    code = np.zeros(points.shape[0], np.uint64)
    for b in range(bits - 1, -1, -1):   # interleave bits, most significant first
        for axis in range(3):
            code = (code << np.uint64(1)) | ((cells[:, axis] >> np.uint64(b)) & np.uint64(1))
    order = np.argsort(code, kind="stable")
    return order, code[order]


def _bit_length(x):
    """Number of significant bits of each uint64 in ``x`` (0 for 0)."""
    x = x.copy()
    for shift in (1, 2, 4, 8, 16, 32):   # smear the top bit downwards ...
        x |= x >> np.uint64(shift)
    top = x ^ (x >> np.uint64(1))        # ... to isolate it: a power of two, exact in float64
    return np.where(x > 0, np.frexp(top.astype(np.float64))[1], 0)


# ---------------------------------------------------------------- Karras 2012

def _karras_hierarchy(lo, hi, _intensity):
    """Internal nodes 0..n−2 (root 0) and leaves n−1..2n−2 in Morton order (Karras 2012)."""
    n = lo.shape[0]
    index_bits = max(1, int(np.ceil(np.log2(n))))
    bits = min(21, (63 - index_bits) // 3)
    order, code = _morton_order(0.5 * (lo + hi), bits)
    # Appending the rank makes all keys distinct, the tie-break of Karras §4.
    key = (code << np.uint64(index_bits)) | np.arange(n, dtype=np.uint64)

    def delta(i, j):
        """Common prefix length of keys i and j; −1 when j is outside [0, n)."""
        inside = (j >= 0) & (j < n)
        jc = np.clip(j, 0, n - 1)
        return np.where(inside, 64 - _bit_length(key[i] ^ key[jc]), -1)

    i = np.arange(n - 1)
    d = np.where(delta(i, i + 1) > delta(i, i - 1), 1, -1)
    delta_min = delta(i, i - d)
    # Exponential then binary search for the far end j of node i's range.
    l_max = np.full(n - 1, 2)
    grow = delta(i, i + l_max * d) > delta_min
    while grow.any():
        l_max = np.where(grow, 2 * l_max, l_max)
        grow = grow & (delta(i, i + l_max * d) > delta_min)
    l = np.zeros(n - 1, dtype=np.int64)
    t = l_max // 2
    while (t >= 1).any():
        step = (t >= 1) & (delta(i, i + (l + t) * d) > delta_min)
        l = np.where(step, l + t, l)
        t = t // 2
    j = i + l * d
    delta_node = delta(i, j)
    # Binary search for the split: the last key sharing more than delta_node bits with key i.
    s = np.zeros(n - 1, dtype=np.int64)
    t_prev = np.full(n - 1, 2)   # forces the first step (t = ⌈l/2⌉) for every node
    div = 2
    while (t_prev > 1).any():
        t = -(-l // div)
        step = (t_prev > 1) & (delta(i, i + (s + t) * d) > delta_node)
        s = np.where(step, s + t, s)
        t_prev = np.where(t_prev > 1, t, t_prev)
        div *= 2
    gamma = i + s * d + np.minimum(d, 0)
    first, last = np.minimum(i, j), np.maximum(i, j)
    left = np.where(first == gamma, n - 1 + gamma, gamma)
    right = np.where(last == gamma + 1, n + gamma, gamma + 1)
    left = np.concatenate([left, np.full(n, -1)]).astype(np.int32)
    right = np.concatenate([right, np.full(n, -1)]).astype(np.int32)
    return left, right, order


# ---------------------------------------------------------------- PLOC (Walter 2008 / Meister 2018)

def _ploc_hierarchy(lo, hi, intensity, radius=8):
    """Agglomerative clustering by rounds of mutually-best merges in Morton order.

    Leaves are nodes 0..n−1 (VRL order); merged nodes are appended, the root
    is renumbered to 0 at the end.
    """
    n = lo.shape[0]
    weight = intensity @ LUMINANCE
    order, _ = _morton_order(0.5 * (lo + hi), 21)
    cap = 2 * n - 1
    left = np.full(cap, -1, np.int64); right = np.full(cap, -1, np.int64)
    clusters = order.astype(np.int64)     # live cluster node ids in Morton order
    # The live clusters' boxes and weights, kept in their Morton order (no gathers per round).
    c_lo, c_hi, c_w = lo[clusters], hi[clusters], weight[clusters]
    count = n
    while clusters.size > 1:
        m = clusters.size
        r = min(radius, m - 1)
        # both[i, k] for k < r: merging cluster i with cluster i+k+1; both[i, r+k]: with
        # cluster i−k−1 (the same costs, shifted); inf past either end. Rows per cluster keep
        # the reductions below contiguous.
        both = np.full((m, 2 * r), np.inf)
        for k in range(1, r + 1):
            ext = np.maximum(c_hi[k:], c_hi[:-k]) - np.minimum(c_lo[k:], c_lo[:-k])
            cost = (c_w[k:] + c_w[:-k]) * np.einsum("ij,ij->i", ext, ext)
            both[:m - k, k - 1] = cost
            both[k:, r + k - 1] = cost
        best = np.argmin(both, axis=1)
        # Ties (identical or zero-power clusters) are broken by a hash of the pair, so that
        # mutually-best pairs stay plentiful instead of forming chains that merge one per round.
        lowest = both == both[np.arange(m), best][:, None]
        tied = np.flatnonzero(lowest.sum(axis=1) > 1)
        if tied.size:
            columns = np.arange(2 * r)
            offsets = np.where(columns < r, columns + 1, r - 1 - columns)
            partners = np.clip(tied[:, None] + offsets, 0, m - 1)
            tie = _pair_hash(clusters[tied][:, None], clusters[partners])
            best[tied] = np.argmin(np.where(lowest[tied], tie, np.inf), axis=1)
        offset = np.where(best < r, best + 1, -(best - r + 1))
        partner = np.arange(m) + offset
        mutual = partner[partner] == np.arange(m)
        first = mutual & (partner > np.arange(m))
        a = np.flatnonzero(first)
        b = partner[a]
        new = np.arange(count, count + a.size)
        left[new], right[new] = clusters[a], clusters[b]
        merged_lo, merged_hi = np.minimum(c_lo[a], c_lo[b]), np.maximum(c_hi[a], c_hi[b])
        merged_w = c_w[a] + c_w[b]
        count += a.size
        # The merged cluster takes the place of its first member; the second leaves.
        clusters[a] = new     # clusters is this function's own array (astype, then masks copy)
        c_lo[a], c_hi[a], c_w[a] = merged_lo, merged_hi, merged_w
        keep = np.ones(m, bool)
        keep[b] = False
        clusters, c_lo, c_hi, c_w = clusters[keep], c_lo[keep], c_hi[keep], c_w[keep]
    # Renumber: internal nodes in reverse creation order (root first), leaves after.
    internal = np.arange(count - 1, n - 1, -1)
    new_id = np.empty(cap, np.int64)
    new_id[internal] = np.arange(n - 1)
    new_id[:n] = n - 1 + np.arange(n)
    out_left = np.concatenate([new_id[left[internal]], np.full(n, -1)]).astype(np.int32)
    out_right = np.concatenate([new_id[right[internal]], np.full(n, -1)]).astype(np.int32)
    return out_left, out_right, np.arange(n)


def _pair_hash(a, b):
    """A symmetric pseudo-random number per pair of node ids (splitmix-style mixing)."""
    x = (np.minimum(a, b).astype(np.uint64) << np.uint64(32)) | np.maximum(a, b).astype(np.uint64)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return (x ^ (x >> np.uint64(31))).astype(np.float64)


# ---------------------------------------------------------------- per-node data

def _outward_float32(a, direction):
    """Round float64 box corners to float32 away from the box, so it still contains the segments."""
    b = a.astype(np.float32)
    wrong = (b < a) if direction > 0 else (b > a)
    return np.where(wrong, np.nextafter(b, np.float32(direction * np.inf)), b)


def _aggregate(left, right, parent, vrl_of_leaf, lo, hi, power, length, method, seed):
    """Depths top-down, then boxes, sums and representatives bottom-up, one tree level at a time."""
    n_nodes = left.shape[0]
    n = lo.shape[0]
    depth = np.zeros(n_nodes, np.int32)
    level = np.array([0])
    d = 0
    while level.size:
        depth[level] = d
        inner = level[left[level] >= 0]
        level = np.concatenate([left[inner], right[inner]])
        d += 1

    vrl = np.full(n_nodes, -1, np.int64)
    leaves = np.flatnonzero(left < 0)
    vrl[leaves] = vrl_of_leaf[leaves - (n_nodes - n)]
    leaf_node = np.empty(n, np.int64)
    leaf_node[vrl[leaves]] = leaves

    node_lo = np.empty((n_nodes, 3)); node_hi = np.empty((n_nodes, 3))
    node_power = np.empty((n_nodes, 3)); node_intensity = np.empty((n_nodes, 3))
    node_lmax = np.empty(n_nodes); rep = np.empty(n_nodes, np.int64)
    v = vrl[leaves]
    node_lo[leaves], node_hi[leaves] = lo[v], hi[v]
    node_power[leaves] = power[v]
    node_intensity[leaves] = power[v] * length[v, None]
    node_lmax[leaves] = length[v]
    rep[leaves] = v

    rng = np.random.default_rng(seed)
    internal = np.flatnonzero(left >= 0)
    by_depth = internal[np.argsort(-depth[internal], kind="stable")]
    bounds = np.flatnonzero(np.diff(depth[by_depth])) + 1
    for group in np.split(by_depth, bounds):   # deepest level first
        if group.size == 0:
            continue
        a, b = left[group], right[group]
        node_lo[group] = np.minimum(node_lo[a], node_lo[b])
        node_hi[group] = np.maximum(node_hi[a], node_hi[b])
        node_power[group] = node_power[a] + node_power[b]
        node_intensity[group] = node_intensity[a] + node_intensity[b]
        node_lmax[group] = np.maximum(node_lmax[a], node_lmax[b])
        wa, wb = node_intensity[a] @ LUMINANCE, node_intensity[b] @ LUMINANCE
        total = wa + wb
        p_a = np.divide(wa, total, out=np.full(group.size, 0.5), where=total > 0)
        rep[group] = np.where(rng.random(group.size) < p_a, rep[a], rep[b])

    return LightTree(
        left=left.astype(np.int32), right=right.astype(np.int32), parent=parent.astype(np.int32),
        vrl=vrl.astype(np.int32),
        bbox_min=_outward_float32(node_lo, -1), bbox_max=_outward_float32(node_hi, +1),
        power=node_power.astype(np.float32), intensity=node_intensity.astype(np.float32),
        length_max=_outward_float32(node_lmax, +1), rep=rep.astype(np.int32), depth=depth,
        leaf_node=leaf_node.astype(np.int32), method=method)
