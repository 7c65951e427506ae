"""Walks in the motion graph for one key-pose query.

``edge_index`` caches, per graph, which key poses (and types) every edge
plays; ``Query`` holds the edge weights of one request (unspecified key
poses, transition cost); ``shortest_walk`` / ``timed_walk`` find the walk
between the query's end edges (Dijkstra, or the exact-length dynamic
programme of timed segments); ``best_walk`` minimises the unrequested types
first.  ``exit_tails`` gives, per node, the best exit a walk can end on
by playing on in that node's clip (gap filling).  See ``search.py`` for the rules.
"""
from __future__ import annotations

import itertools

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from .graph import TRANSITION_EDGE
from .paths import PathError

# Which transition rows count as "passed" (see the module docstring).
TRANSITION_ROWS = "both"


def _ease(k):
    x = (np.arange(k) + 1.0) / k
    return 2.0 * x ** 3 - 3.0 * x ** 2 + 1.0


# Largest (length x node) table of the timing DP, in cells (int64 each).
MAX_TIMING_CELLS = 30_000_000


# ---------------------------------------------------------------------------
# per-graph index: which key poses each edge plays (cached on the graph)
class EdgeIndex:
    def __init__(self, graph, db):
        self.n_kp = len(db.key_poses)
        offsets = db.clip_offsets
        self.offsets = offsets
        kp_clip = np.array([kp.clip for kp in db.key_poses], dtype=np.int64)
        kp_frame = np.array([kp.row for kp in db.key_poses], dtype=np.int64)
        self.kp_global = offsets[kp_clip] + kp_frame if self.n_kp else np.zeros(0, np.int64)
        self.order = np.argsort(self.kp_global, kind="stable")
        self.sorted_global = self.kp_global[self.order]
        self.types = [kp.type for kp in db.key_poses]
        self.labels = [kp.label or kp.type for kp in db.key_poses]
        k = int(graph.window)
        E = graph.n_edges
        kind = np.asarray(graph.edge_kind)
        # rows of a transition's windows that count as shown: all k of both
        # windows, or (TRANSITION_ROWS == "dominant") the outgoing rows while
        # the ease weighs them >= 1/2 and the incoming rows after that
        self.split = k if TRANSITION_ROWS == "both" else int(np.sum(_ease(k) >= 0.5))
        self.tail_rows = k if TRANSITION_ROWS == "both" else k - self.split
        ga0 = offsets[graph.edge_clip] + graph.edge_start
        is_tr = kind == TRANSITION_EDGE
        ga1 = np.where(is_tr, ga0 + self.split, offsets[graph.edge_clip] + graph.edge_end)
        to_clip = np.where(is_tr, graph.edge_to_clip, 0)
        gb1 = np.where(is_tr, offsets[to_clip] + graph.edge_to_frame + 1, 0)
        gb0 = np.where(is_tr, gb1 - self.tail_rows, 0)
        # edge x key-pose incidence as CSR, built from interval lookups
        rows, cols = [], []
        for lo, hi in ((ga0, ga1), (gb0, gb1)):
            a = np.searchsorted(self.sorted_global, lo, side="left")
            b = np.searchsorted(self.sorted_global, hi, side="left")
            cnt = np.maximum(b - a, 0)
            if cnt.sum():
                e_rep = np.repeat(np.arange(E), cnt)
                starts = np.repeat(a - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
                pos = np.arange(cnt.sum()) + starts
                rows.append(e_rep)
                cols.append(self.order[pos])
        if rows:
            r = np.concatenate(rows)
            c = np.concatenate(cols)
        else:
            r = c = np.zeros(0, np.int64)
        self.incidence = sparse.csr_matrix((np.ones(len(r)), (r, c)), shape=(E, max(self.n_kp, 1)))
        self.incidence.data[:] = 1.0  # duplicates (both windows) count once
        self.type_names = sorted(set(self.types))
        tcol = {t: n for n, t in enumerate(self.type_names)}
        onehot = sparse.csr_matrix((np.ones(self.n_kp), (np.arange(self.n_kp),
                                    [tcol[t] for t in self.types])),
                                   shape=(max(self.n_kp, 1), max(len(self.type_names), 1)))
        # (E, T) number of key poses of each type an edge plays
        self.edge_types = (self.incidence @ onehot).toarray() if self.n_kp else np.zeros((E, 1))
        # kept nodes sorted by (clip, frame), for start/end pieces of pruned key poses
        self.stride = int(max(c.n_frames for c in db.clips)) + 1
        nkey = np.asarray(graph.node_clip, np.int64) * self.stride + np.asarray(graph.node_frame, np.int64)
        self.node_order = np.argsort(nkey, kind="stable")
        self.node_key = nkey[self.node_order]
        self.total_length = float(np.sum(graph.edge_length)) if E else 0.0
        self.max_length = int(np.max(graph.edge_length)) if E else 0

    def next_node(self, clip, frame):
        """(node, frame) of the first kept node of ``clip`` after row ``frame``, or None."""
        i = np.searchsorted(self.node_key, clip * self.stride + frame + 1, side="left")
        if i < len(self.node_key) and self.node_key[i] // self.stride == clip:
            return int(self.node_order[i]), int(self.node_key[i] % self.stride)
        return None

    def prev_node(self, clip, frame):
        """(node, frame) of the last kept node of ``clip`` at or before row ``frame``, or None."""
        i = np.searchsorted(self.node_key, clip * self.stride + frame, side="right") - 1
        if i >= 0 and self.node_key[i] // self.stride == clip:
            return int(self.node_order[i]), int(self.node_key[i] % self.stride)
        return None

    def key_poses_in_rows(self, clip, start, end):
        """Key-pose indices on rows start..end-1 of a clip, in row order."""
        lo = self.offsets[clip] + start
        hi = self.offsets[clip] + end
        a = np.searchsorted(self.sorted_global, lo, side="left")
        b = np.searchsorted(self.sorted_global, hi, side="left")
        return [int(i) for i in self.order[a:b]]


def edge_index(graph, db) -> EdgeIndex:
    cache = getattr(graph, "_search_index", None)
    if cache is not None and cache[0] is db:
        return cache[1]
    idx = EdgeIndex(graph, db)
    try:
        graph._search_index = (db, idx)
    except AttributeError:  # pragma: no cover - slotted graph types
        pass
    return idx


def unspecified_mask(idx: EdgeIndex, types) -> np.ndarray:
    return np.array([t not in types for t in idx.types], dtype=np.float64)


class Query:
    """Everything a single A -> B query needs (weights, partial edges)."""

    def __init__(self, graph, db, a, b, avoid, transition_cost=0.0):
        self.graph, self.db, self.a, self.b, self.avoid = graph, db, a, b, avoid
        self.cost = float(transition_cost)
        self.is_transition = graph.edge_kind == TRANSITION_EDGE
        self.idx = idx = edge_index(graph, db)
        kpa, kpb = db.key_poses[a], db.key_poses[b]
        self.types = {kpa.type, kpb.type}
        mask = unspecified_mask(idx, self.types)
        self.mask = mask
        self.count = np.rint(idx.incidence @ mask[: idx.incidence.shape[1]] if idx.n_kp else
                             np.zeros(graph.n_edges)).astype(np.int64)
        # above the weight of any simple path, so unspecified key poses come first
        self.penalty = (idx.total_length + self.cost * float(self.is_transition.sum()) + 1.0) if avoid else 0.0
        self.weight = (graph.edge_length.astype(np.float64) + self.cost * self.is_transition
                       + self.penalty * self.count)
        self.allowed = np.ones(graph.n_edges, dtype=bool)   # edges the walk may use
        self.ea = int(graph.key_pose_edge[a])
        self.eb = int(graph.key_pose_edge[b])
        # The start piece plays A's rows up to the first node where the motion
        # may branch, the end piece from the last node before B.  A key pose
        # whose own edge was pruned can still start a motion when a kept node
        # follows it in its clip (those rows are plain source frames; the SCC
        # matters only for what comes after), and end one when a kept node
        # precedes it.
        if self.ea >= 0:
            self.src = int(graph.edge_dst[self.ea])
            self.head = (kpa.clip, kpa.row, int(graph.edge_end[self.ea]))
        else:
            nxt = idx.next_node(kpa.clip, kpa.row)
            self.src = None if nxt is None else nxt[0]
            self.head = None if nxt is None else (kpa.clip, kpa.row, nxt[1])
        if self.eb >= 0:
            self.dst = int(graph.edge_src[self.eb])
            self.tail = (kpb.clip, int(graph.edge_start[self.eb]), kpb.row + 1)
        else:
            prv = idx.prev_node(kpb.clip, kpb.row)
            self.dst = None if prv is None else prv[0]
            self.tail = None if prv is None else (kpb.clip, prv[1], kpb.row + 1)
        self.head_count = self._rows_count(*self.head) if self.head else 0
        self.tail_count = self._rows_count(*self.tail) if self.tail else 0
        self.direct = None
        if kpa.clip == kpb.clip and kpa.row <= kpb.row:
            # plain source rows A .. B: never longer than a walk through the
            # same clip's edges, and it shows exactly what lies between them
            rows = (kpa.clip, kpa.row, kpb.row + 1)
            self.direct = (rows, self._rows_count(*rows))

    def rows_types(self, clip, start, end):
        """Unspecified types on rows start..end-1 of a clip."""
        return {self.idx.types[i] for i in self.idx.key_poses_in_rows(clip, start, end) if self.mask[i]}

    def restrict(self, types):
        """Let the walk use only edges whose unspecified key poses are of ``types``."""
        cols = [n for n, t in enumerate(self.idx.type_names) if self.mask_type(t) and t not in types]
        if cols:
            self.allowed = ~np.any(self.idx.edge_types[:, cols] > 0, axis=1)
        else:
            self.allowed = np.ones(self.graph.n_edges, dtype=bool)

    def mask_type(self, t):
        return t not in self.types

    def _rows_count(self, clip, start, end):
        return int(sum(self.mask[i] for i in self.idx.key_poses_in_rows(clip, start, end)))

    @property
    def walkable(self):
        return self.src is not None and self.dst is not None

    def ends_length(self):
        if not self.walkable:
            return 0
        return (self.head[2] - self.head[1]) + (self.tail[2] - self.tail[1])


def dedup(graph, weight, allowed=None):
    """Lightest allowed edge per (src, dst): returns (csr weights, sorted keys, edge ids)."""
    n = graph.n_nodes
    order = np.lexsort((weight, graph.edge_dst, graph.edge_src))
    if allowed is not None:
        order = order[allowed[order]]
    src, dst = graph.edge_src[order], graph.edge_dst[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    keep = order[first]
    mat = sparse.csr_matrix((weight[keep], (graph.edge_src[keep], graph.edge_dst[keep])), shape=(n, n))
    keys = graph.edge_src[keep].astype(np.int64) * n + graph.edge_dst[keep]
    return mat, keys, keep  # keys are sorted (lexsort by src, dst)


def shortest_walk(q: Query):
    """Edges of the lightest walk src -> dst (list), its weight; None if unreachable."""
    graph = q.graph
    if not q.walkable:
        return None
    if q.src == q.dst:
        return [], 0.0
    mat, keys, keep = dedup(graph, q.weight, q.allowed)
    dist, pred = csgraph.dijkstra(mat, directed=True, indices=q.src, return_predecessors=True)
    if not np.isfinite(dist[q.dst]):
        return None
    nodes = [q.dst]
    while nodes[-1] != q.src:
        nodes.append(int(pred[nodes[-1]]))
    nodes.reverse()
    pair = np.asarray(nodes[:-1], dtype=np.int64) * graph.n_nodes + np.asarray(nodes[1:], dtype=np.int64)
    edges = keep[np.searchsorted(keys, pair)]
    return [int(e) for e in edges], float(dist[q.dst])


def timed_walk(q: Query, target: int, base_edges, base_len: int):
    """Walk src -> dst whose length is closest to ``target`` (fewest unspecified
    key poses first when avoiding).  ``base_*``: the untimed optimum.
    Returns (edges, length)."""
    graph = q.graph
    if target <= base_len:
        # Every walk with the optimal count is at least base_len long (and
        # without avoidance every walk is): nothing gets closer from above.
        return base_edges, base_len
    # Anything longer than target + (target - base_len) is farther away than the base.
    lmax = 2 * target - base_len
    n = graph.n_nodes
    if (lmax + 1) * n > MAX_TIMING_CELLS:
        raise PathError(f"a timed segment of {target} frames is too long for this graph "
                        f"({n} nodes); ask for fewer frames or add key poses in between")
    count = q.count if q.avoid else np.zeros(graph.n_edges, dtype=np.int64)
    key = length_table(graph, q.src, count, q.allowed, lmax)
    col = key[:, q.dst]
    reach = np.flatnonzero(col < UNREACHED)
    if len(reach) == 0:  # pragma: no cover - base walk exists
        return base_edges, base_len
    cnt = col[reach] // (graph.n_edges + 1)
    score = np.lexsort((reach, np.abs(reach - target), cnt if q.avoid else np.zeros_like(cnt)))
    L = int(reach[score[0]])
    edges = walk_back(graph, key, L, q.dst)
    return edges, int(sum(int(graph.edge_length[e]) for e in edges))


# "not reachable" in a length table (above every cost * stride + edge)
UNREACHED = np.iinfo(np.int64).max // 4


def length_table(graph, src: int, count, allowed, lmax: int) -> np.ndarray:
    """Cheapest walks from node ``src`` by exact played length.

    Returns ``key`` (lmax+1, n_nodes) int64: ``key[L, v] = cost * (E+1) + e``
    for the walk src -> v of exactly L frames with the smallest summed
    ``count`` (per edge, non-negative integers) over the ``allowed`` edges,
    ``e`` its last edge (E for the empty walk at src), ``UNREACHED`` where no
    walk has that length.  A dynamic programme over lengths, vectorised over
    the edges for each length; ``walk_back`` reads a walk out of it."""
    n, E = graph.n_nodes, graph.n_edges
    stride = E + 1
    key = np.full((lmax + 1, n), UNREACHED, dtype=np.int64)
    key[0, src] = E                                     # cost 0, "start" marker
    length = graph.edge_length.astype(np.int64)
    src_e, dst_e = graph.edge_src.astype(np.int64), graph.edge_dst.astype(np.int64)
    count = np.asarray(count, dtype=np.int64)
    ids = np.arange(E, dtype=np.int64)
    # forbidden edges get an unreachable length
    by_len = np.argsort(np.where(allowed, length, lmax + 1), kind="stable")
    by_len = by_len[allowed[by_len]]
    sorted_len = length[by_len]
    for L in range(1, lmax + 1):
        m = np.searchsorted(sorted_len, L, side="right")
        if m == 0:
            continue
        e = by_len[:m]
        prev = key[L - length[e], src_e[e]]
        ok = prev < UNREACHED
        if not ok.any():
            continue
        e = e[ok]
        cand = (prev[ok] // stride + count[e]) * stride + ids[e]
        np.minimum.at(key[L], dst_e[e], cand)
    return key


def walk_back(graph, key, L: int, v: int) -> list:
    """Edges (in play order) of the walk ``length_table`` stored for (L, v)."""
    E = graph.n_edges
    stride = E + 1
    edges = []
    while True:
        e = int(key[L, v] % stride)
        if e == E:
            break
        edges.append(e)
        L -= int(graph.edge_length[e])
        v = int(graph.edge_src[e])
    edges.reverse()
    return edges


MAX_TYPE_SUBSETS = 64


def walk_stats(q: Query, edges):
    """(edges, frames, unspecified key poses, unspecified types, weighted
    frames) of a walk including the start and end pieces; weighted frames
    add ``transition_cost`` per transition."""
    graph, idx = q.graph, q.idx
    frames = int(sum(int(graph.edge_length[e]) for e in edges)) + q.ends_length()
    weighted = frames + q.cost * int(sum(bool(q.is_transition[e]) for e in edges))
    cnt = int(sum(int(q.count[e]) for e in edges)) + q.head_count + q.tail_count
    types = q.rows_types(*q.head) | q.rows_types(*q.tail)
    if edges:
        present = np.any(idx.edge_types[np.asarray(edges)] > 0, axis=0)
        types |= {t for t, p in zip(idx.type_names, present) if p and q.mask_type(t)}
    return edges, frames, cnt, len(types), weighted


def best_walk(q: Query):
    """The walk between the start and end pieces.  Without avoidance: the
    shortest.  With avoidance the order is (number of unspecified TYPES,
    number of unspecified key poses, frames): the fewest foreign types is
    found exactly by trying the smallest sets of allowed foreign types first
    (one Dijkstra per set, weights = length + PENALTY * key poses; at most
    MAX_TYPE_SUBSETS sets, then the key-pose count alone decides).  Returns
    (edges or None, allowed types)."""
    if not q.walkable:
        return None, set()
    first = shortest_walk(q)
    if first is None or not q.avoid:
        return (None if first is None else first[0]), set()
    edges, _ = first
    forced = q.rows_types(*q.head) | q.rows_types(*q.tail)
    best_types = forced | walk_types(q, edges)
    if len(best_types) == len(forced):
        return edges, best_types
    # foreign types the walk might do without
    optional = sorted(t for t in q.idx.type_names if q.mask_type(t) and t not in forced)
    budget = MAX_TYPE_SUBSETS
    for size in range(0, len(best_types) - len(forced)):
        found = None
        for extra in itertools.combinations(optional, size):
            if budget <= 0:
                q.restrict(best_types)
                return edges, best_types
            budget -= 1
            q.restrict(forced | set(extra))
            w = shortest_walk(q)
            if w is None:
                continue
            stats = walk_stats(q, w[0])
            if found is None or (stats[2], stats[4]) < (found[1][2], found[1][4]):
                found = (forced | set(extra), stats)
        if found is not None:
            q.restrict(found[0])
            return found[1][0], found[0]
    q.restrict(best_types)
    return edges, best_types


def walk_types(q, edges):
    if not edges:
        return set()
    present = np.any(q.idx.edge_types[np.asarray(edges)] > 0, axis=0)
    return {t for t, p in zip(q.idx.type_names, present) if p and q.mask_type(t)}


def exit_tails(db, graph, exit_cost, frame_cost):
    """Per graph node: the best exit among the rows from the node to the next
    node of its clip (or the clip's end), with ``frame_cost`` per row played:
    (value, rows t) -- the walk's last piece when the length is free."""
    offsets = db.clip_offsets
    n = len(exit_cost)
    node_global = offsets[graph.node_clip] + graph.node_frame
    starts = np.unique(np.concatenate([node_global, offsets[:-1]]))
    starts = starts[starts < n]
    local = np.arange(n) - np.repeat(starts, np.diff(np.append(starts, n)))
    val = exit_cost + frame_cost * (local + 1)
    seg_min = np.minimum.reduceat(val, starts)
    seg = np.searchsorted(starts, node_global)
    ok = seg < len(starts)
    best = np.full(graph.n_nodes, np.inf)
    best[ok] = seg_min[seg[ok]]
    # rows of the minimum: the first row of its segment reaching it
    seg_of_row = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, n)))
    order = np.lexsort((val, seg_of_row))
    arg = order[np.searchsorted(seg_of_row[order], np.arange(len(starts)))]
    t = np.zeros(graph.n_nodes, dtype=np.int64)
    t[ok] = arg[seg[ok]] - starts[seg[ok]] + 1
    return best, t
