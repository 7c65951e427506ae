"""Key-pose path search on the motion graph.

A query asks for motion that starts exactly at key pose A and ends exactly
at key pose B.  A's clip edge is played from A's row to the end of that edge
(the first node where the motion may branch), B's clip edge from its start
to B's row inclusive; in between is a walk in the graph from the node after
A's edge to the node before B's edge, found with ``scipy.sparse.csgraph``.
When A and B lie in the same clip with A not after B, the direct piece of
source rows ``A .. B`` is a candidate too (on one clip edge it is the
answer: every other route replays those rows anyway).

Cost of an edge (``avoid_unspecified=True``, the default)::

    weight(e) = length(e) + COST * transition(e) + PENALTY * unspecified(e)
    PENALTY   = sum of all edge lengths of the graph + COST * transitions + 1

``unspecified(e)`` counts the key poses whose type is neither A's nor B's
type and whose source rows the edge plays.  A transition edge counts the
key poses on BOTH source windows it blends (rows ``A[i .. i+k-1]`` and
``B[j-k+1 .. j]``): a blended frame shows a mixture of both, so either may
be visible.  The partial start and end edges are counted the same way.

Dijkstra returns a simple path, whose length is at most the sum of all edge
lengths, so a PENALTY above that sum makes the search lexicographic: the
path with the fewest unspecified key poses wins, and among those the one
with the shortest playback time.  On top of that the number of distinct
unspecified TYPES (what the report shows) is minimised first: the walk is
searched with only the smallest sets of foreign types allowed (edges
playing other foreign types removed), one Dijkstra per set, smallest sets
first, at most ``MAX_TYPE_SUBSETS`` of them per query.  Result order:
(foreign types, foreign key poses, frames).  With ``avoid_unspecified=False``
the weight is the length alone: the shortest-time path of Kovar et al.

``transition_cost`` (COST, frames, default 0 = the paper's shortest time):
every transition counts as that many extra frames, so the search prefers
longer runs of original motion to chains of short blends (fewer frames that
are mixtures of two takes) at the price of a longer motion.  Reported
frames stay the real ones; timed segments (``frames=N``) ignore it.

Pruned key poses.  Kovar's layout has no transition arriving before row k
of a clip nor leaving after row F-k, so the SCC pruning drops clip ends.  A
key pose whose own edge was pruned still STARTS a motion when a kept node
follows it in its clip (those rows are plain source frames) and ENDS one
when a kept node precedes it; otherwise PathError says so.

Timing (``frames=N``): the segment must last exactly N frames, A is its first
frame and B its last (consecutive segments of a sequence share their key-pose
frame).  We pick the walk whose natural length is closest to N (after the
fewest unspecified types and key poses when avoiding; the types are those
of the untimed optimum), by a dynamic programme over
(length, node) states, vectorised over the edges for each length (so the
cost is ``O(L_max * E)`` numpy work with ``L_max`` bounded below), which is
exact -- unlike k-shortest paths, it needs no guess of how many paths to
enumerate before one of length ~N shows up, and walks may repeat cycles to
fill time.  The synthesis then retimes that walk to exactly N frames.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from .graph import CLIP_EDGE, TRANSITION_EDGE

# Which transition rows count as "passed" (see the module docstring).
TRANSITION_ROWS = "both"


def _ease(k):
    x = (np.arange(k) + 1.0) / k
    return 2.0 * x ** 3 - 3.0 * x ** 2 + 1.0


# Largest (length x node) table of the timing DP, in cells (int64 each).
MAX_TIMING_CELLS = 30_000_000


class PathError(ValueError):
    """A path query that cannot be answered; the message tells the user what to do."""


@dataclass(frozen=True)
class Segment:
    """One played piece of a path.

    ``kind == "clip"``: rows ``start .. end-1`` of clip ``clip``.
    ``kind == "transition"``: a blend of rows ``start .. end-1`` of ``clip``
    (outgoing) with rows ``to_start .. to_end-1`` of ``to_clip`` (incoming),
    ``align = (theta, x0, z0)`` maps the incoming clip onto the outgoing one.
    """

    kind: str
    clip: int
    start: int
    end: int
    edge: int = -1
    to_clip: int = -1
    to_start: int = -1
    to_end: int = -1
    align: tuple = (0.0, 0.0, 0.0)

    @property
    def is_transition(self) -> bool:
        return self.kind == "transition"

    @property
    def length(self) -> int:
        return self.end - self.start


@dataclass
class PathResult:
    start: int                      # key-pose index of A
    end: int                        # key-pose index of B
    edges: list                     # graph edges in play order (first/last played partially)
    segments: list                  # list[Segment] in play order
    frames: int                     # natural length: rows played, A and B included
    key_poses_passed: list          # [(key-pose index, type)] in play order, A and B included
    unspecified_types: list         # sorted types passed that are neither A's nor B's
    transitions: int
    target_frames: int | None = None   # frames=N request (the synthesis retimes to it)
    avoid_unspecified: bool = True
    unspecified_key_poses: int = 0  # number of passed key poses of unspecified type
    penalty: float = 0.0            # PENALTY used (0 without avoidance)
    cost: float = 0.0               # total weight of the chosen path
    info: dict = field(default_factory=dict)

    @property
    def output_frames(self) -> int:
        """Frames of this segment in the synthesized motion (after retiming)."""
        return int(self.target_frames) if self.target_frames else int(self.frames)


# ---------------------------------------------------------------------------
# per-graph index: which key poses each edge plays (cached on the graph)
class _Index:
    def __init__(self, graph, db):
        self.n_kp = len(db.key_poses)
        offsets = db.clip_offsets
        self.offsets = offsets
        kp_clip = np.array([kp.clip for kp in db.key_poses], dtype=np.int64)
        kp_frame = np.array([kp.frame for kp in db.key_poses], dtype=np.int64)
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


def _index(graph, db) -> _Index:
    cache = getattr(graph, "_search_index", None)
    if cache is not None and cache[0] is db:
        return cache[1]
    idx = _Index(graph, db)
    try:
        graph._search_index = (db, idx)
    except AttributeError:  # pragma: no cover - slotted graph types
        pass
    return idx


# ---------------------------------------------------------------------------
def _resolve(db, key, what="key pose") -> int:
    n = len(db.key_poses)
    if isinstance(key, str):
        for i, kp in enumerate(db.key_poses):
            if (kp.label or kp.type) == key:
                return i
        for i, kp in enumerate(db.key_poses):  # a bare type means its first key pose
            if kp.type == key:
                return i
        known = ", ".join(sorted({kp.label or kp.type for kp in db.key_poses})[:12])
        raise PathError(f"unknown {what} {key!r}; mark it on the timeline first "
                        f"(known key poses: {known}{', ...' if n > 12 else ''})")
    try:
        i = int(key)
    except (TypeError, ValueError):
        raise PathError(f"{what} must be a key-pose index or name, not {key!r}") from None
    if i != key and not isinstance(key, (np.integer,)):
        raise PathError(f"{what} must be a key-pose index or name, not {key!r}")
    if not 0 <= i < n:
        raise PathError(f"unknown {what}: index {i} is out of range (the database has {n} key poses"
                        f"{'' if n else '; mark key poses with timeline markers first'})")
    return i


def _lost_error(graph, db, k, role):
    """Raise the PathError for key pose ``k`` that cannot ``role`` (start/end) a motion."""
    kp = db.key_poses[k]
    label = kp.label or kp.type
    # suggest the kept key pose of the same type closest in the data
    kept = [i for i, o in enumerate(db.key_poses)
            if o.type == kp.type and int(graph.key_pose_edge[i]) >= 0]
    hints = []
    if kept:
        best = min(kept, key=lambda i: (db.key_poses[i].clip != kp.clip,
                                        abs(db.key_poses[i].frame - kp.frame)))
        hints.append(f"e.g. {db.key_poses[best].label or db.key_poses[best].type!r}, same type")
    idx = _index(graph, db)
    if role == "end" and idx.next_node(kp.clip, kp.frame) is not None:
        hints.append("it can only start a motion: no transition reaches the frames before it")
    elif role == "start" and idx.prev_node(kp.clip, kp.frame) is not None:
        hints.append("it can only end a motion: no transition leaves the frames after it")
    hint = f" ({'; '.join(hints)})" if hints else ""
    raise PathError(f"key pose {label!r} is not on the graph after pruning; raise the threshold "
                    f"or pick another{hint}")


def _unspecified_mask(idx: _Index, types) -> np.ndarray:
    return np.array([t not in types for t in idx.types], dtype=np.float64)


class _Query:
    """Everything a single A -> B query needs (weights, partial edges)."""

    def __init__(self, graph, db, a, b, avoid, transition_cost=0.0):
        self.graph, self.db, self.a, self.b, self.avoid = graph, db, a, b, avoid
        self.cost = float(transition_cost)
        self.is_transition = graph.edge_kind == TRANSITION_EDGE
        self.idx = idx = _index(graph, db)
        kpa, kpb = db.key_poses[a], db.key_poses[b]
        self.types = {kpa.type, kpb.type}
        mask = _unspecified_mask(idx, self.types)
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
            self.head = (kpa.clip, kpa.frame, int(graph.edge_end[self.ea]))
        else:
            nxt = idx.next_node(kpa.clip, kpa.frame)
            self.src = None if nxt is None else nxt[0]
            self.head = None if nxt is None else (kpa.clip, kpa.frame, nxt[1])
        if self.eb >= 0:
            self.dst = int(graph.edge_src[self.eb])
            self.tail = (kpb.clip, int(graph.edge_start[self.eb]), kpb.frame + 1)
        else:
            prv = idx.prev_node(kpb.clip, kpb.frame)
            self.dst = None if prv is None else prv[0]
            self.tail = None if prv is None else (kpb.clip, prv[1], kpb.frame + 1)
        self.head_count = self._rows_count(*self.head) if self.head else 0
        self.tail_count = self._rows_count(*self.tail) if self.tail else 0
        self.direct = None
        if kpa.clip == kpb.clip and kpa.frame <= kpb.frame:
            # plain source rows A .. B: never longer than a walk through the
            # same clip's edges, and it shows exactly what lies between them
            rows = (kpa.clip, kpa.frame, kpb.frame + 1)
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


def _dedup(graph, weight, allowed=None):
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


def _shortest_walk(q: _Query):
    """Edges of the lightest walk src -> dst (list), its weight; None if unreachable."""
    graph = q.graph
    if not q.walkable:
        return None
    if q.src == q.dst:
        return [], 0.0
    mat, keys, keep = _dedup(graph, q.weight, q.allowed)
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


def _timed_walk(q: _Query, target: int, base_edges, base_len: int):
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


def _segments_for(graph, q: _Query, walk_edges, direct):
    """Played pieces (Segment list) and the edge list for a solved query."""
    segs = []
    if direct:
        c, s, e = q.direct[0]
        cover = np.flatnonzero((graph.edge_kind == CLIP_EDGE) & (graph.edge_clip == c)
                               & (graph.edge_start < e) & (graph.edge_end > s))
        cover = [int(x) for x in cover[np.argsort(graph.edge_start[cover])]]
        return [Segment("clip", c, s, e, edge=q.ea)], cover
    c, s, e = q.head
    if e > s:
        segs.append(Segment("clip", c, s, e, edge=q.ea))
    segs.extend(edge_segments(graph, walk_edges))
    c, s, e = q.tail
    segs.append(Segment("clip", c, s, e, edge=q.eb))
    return merge_segments(segs), [q.ea] + list(walk_edges) + [q.eb]


def edge_segments(graph, edges) -> list:
    """The played pieces (Segment list) of a walk's edges, in order."""
    k = int(graph.window)
    segs = []
    for ed in edges:
        if int(graph.edge_kind[ed]) == CLIP_EDGE:
            segs.append(Segment("clip", int(graph.edge_clip[ed]), int(graph.edge_start[ed]),
                                int(graph.edge_end[ed]), edge=ed))
        else:
            j = int(graph.edge_to_frame[ed])
            segs.append(Segment("transition", int(graph.edge_clip[ed]), int(graph.edge_start[ed]),
                                int(graph.edge_start[ed]) + k, edge=ed,
                                to_clip=int(graph.edge_to_clip[ed]), to_start=j - k + 1, to_end=j + 1,
                                align=tuple(float(x) for x in graph.edge_align[ed])))
    return segs


def merge_segments(segs) -> list:
    """Consecutive clip pieces of the same clip joined (node boundaries are invisible)."""
    merged = []
    for sg in segs:
        if (merged and sg.kind == "clip" and merged[-1].kind == "clip"
                and merged[-1].clip == sg.clip and merged[-1].end == sg.start):
            last = merged.pop()
            sg = Segment("clip", sg.clip, last.start, sg.end, edge=last.edge)
        merged.append(sg)
    return merged


def _passed(idx: _Index, segments):
    """Key poses on the played rows, in play order (transitions: both windows,
    ordered by blended frame), without repeats of the same occurrence."""
    out = []
    for sg in segments:
        if sg.kind == "clip":
            out.extend(idx.key_poses_in_rows(sg.clip, sg.start, sg.end))
        else:
            a = [(idx.kp_global[i] - idx.offsets[sg.clip] - sg.start, i)
                 for i in idx.key_poses_in_rows(sg.clip, sg.start, sg.start + idx.split)]
            b = [(idx.kp_global[i] - idx.offsets[sg.to_clip] - sg.to_start, i)
                 for i in idx.key_poses_in_rows(sg.to_clip, sg.to_end - idx.tail_rows, sg.to_end)]
            out.extend(i for _, i in sorted(a + b))
    # a clip piece after a transition may start on a row the blend already showed
    dedup = []
    for i in out:
        if not dedup or dedup[-1] != i:
            dedup.append(i)
    return dedup


def _make_result(graph, db, q: _Query, walk_edges, direct, target):
    idx = q.idx
    segs, edges = _segments_for(graph, q, walk_edges, direct)
    frames = int(sum(s.length for s in segs))
    passed = _passed(idx, segs)
    types = [idx.types[i] for i in passed]
    unspec_kp = [i for i in passed if idx.types[i] not in q.types]
    unspec = sorted({idx.types[i] for i in unspec_kp})
    n_tr = sum(1 for s in segs if s.kind == "transition")
    cost = frames + q.cost * n_tr + q.penalty * len(unspec_kp)
    return PathResult(start=q.a, end=q.b, edges=edges, segments=segs, frames=frames,
                      key_poses_passed=list(zip(passed, types)), unspecified_types=unspec,
                      transitions=n_tr, target_frames=target, avoid_unspecified=q.avoid,
                      unspecified_key_poses=len(unspec_kp), penalty=q.penalty, cost=float(cost),
                      info={"direct": bool(direct), "transition_cost": q.cost})


# Most walk searches one query may spend on the set of unspecified types.
MAX_TYPE_SUBSETS = 64


def _walk_stats(q: _Query, edges):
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


def _best_walk(q: _Query):
    """The walk between the start and end pieces.  Without avoidance: the
    shortest.  With avoidance the order is (number of unspecified TYPES,
    number of unspecified key poses, frames): the fewest foreign types is
    found exactly by trying the smallest sets of allowed foreign types first
    (one Dijkstra per set, weights = length + PENALTY * key poses; at most
    MAX_TYPE_SUBSETS sets, then the key-pose count alone decides).  Returns
    (edges or None, allowed types)."""
    if not q.walkable:
        return None, set()
    first = _shortest_walk(q)
    if first is None or not q.avoid:
        return (None if first is None else first[0]), set()
    edges, _ = first
    forced = q.rows_types(*q.head) | q.rows_types(*q.tail)
    best_types = forced | _walk_types(q, edges)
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
            w = _shortest_walk(q)
            if w is None:
                continue
            stats = _walk_stats(q, w[0])
            if found is None or (stats[2], stats[4]) < (found[1][2], found[1][4]):
                found = (forced | set(extra), stats)
        if found is not None:
            q.restrict(found[0])
            return found[1][0], found[0]
    q.restrict(best_types)
    return edges, best_types


def _walk_types(q, edges):
    if not edges:
        return set()
    present = np.any(q.idx.edge_types[np.asarray(edges)] > 0, axis=0)
    return {t for t, p in zip(q.idx.type_names, present) if p and q.mask_type(t)}


def whole_frames(frames, least: int, meaning: str) -> int:
    """``frames`` as an int >= ``least``; PathError (saying ``meaning``) otherwise."""
    try:
        n = int(frames)
    except (TypeError, ValueError):
        raise PathError(f"frames must be a whole number of frames, not {frames!r}") from None
    if n != frames or n < least:
        raise PathError(f"frames must be a whole number >= {least} ({meaning}), not {frames!r}")
    return n


def checked_transition_cost(value) -> float:
    """The transition cost as a float >= 0; PathError otherwise."""
    try:
        cost = float(value)
    except (TypeError, ValueError):
        raise PathError(f"the transition cost must be a number of frames, not {value!r}") from None
    if not np.isfinite(cost) or cost < 0:
        raise PathError(f"the transition cost must be 0 or more frames, not {value!r}")
    return cost


def find_path(graph, db, start, end, *, avoid_unspecified=True, frames=None,
              transition_cost: float = 0.0) -> PathResult:
    """Path from key pose ``start`` to key pose ``end`` (indices into
    ``db.key_poses`` or their labels).  See the module docstring for the cost,
    ``transition_cost`` (extra frames per transition) and ``frames`` (exact
    segment length, A and B included)."""
    if len(graph.key_pose_edge) != len(db.key_poses):
        raise PathError("the motion graph was built for different key poses; rebuild the graph")
    a = _resolve(db, start, "start key pose")
    b = _resolve(db, end, "end key pose")
    target = None if frames is None else whole_frames(
        frames, 2, "the first frame is the start key pose, the last the end key pose")
    cost = checked_transition_cost(transition_cost)
    q = _Query(graph, db, a, b, bool(avoid_unspecified), cost)
    walk, allowed_types = _best_walk(q)
    ends = q.ends_length()
    candidates = []   # (kind, edges, frames, unspecified key poses, unspecified types, weighted frames)
    if walk is not None:
        candidates.append(("walk",) + _walk_stats(q, walk))
    if q.direct is not None:
        (c, s, e), dc = q.direct
        candidates.append(("direct", None, e - s, dc, len(q.rows_types(c, s, e)), e - s))
    if not candidates:
        if q.src is None:
            _lost_error(graph, db, a, "start")
        if q.dst is None:
            _lost_error(graph, db, b, "end")
        la = db.key_poses[a].label or db.key_poses[a].type
        lb = db.key_poses[b].label or db.key_poses[b].type
        raise PathError(f"key pose {lb!r} cannot be reached from {la!r} in the motion graph; "
                        f"raise the threshold (more transitions) or pick other key poses")

    def score(cand, goal):
        kind, _, length, cnt, ntypes, weighted = cand
        lex = (ntypes, cnt) if q.avoid else ()
        return lex + ((abs(length - goal),) if goal else ()) + (weighted, length, 0 if kind == "direct" else 1)

    if target is None:
        best = min(candidates, key=lambda c: score(c, None))
    else:
        if walk is not None:
            if q.avoid:
                q.restrict(allowed_types)
            edges, wl = _timed_walk(q, target - ends, walk, candidates[0][2] - ends)
            candidates[0] = ("walk",) + _walk_stats(q, edges)
        best = min(candidates, key=lambda c: score(c, target))
    kind, edges = best[0], best[1]
    return _make_result(graph, db, q, edges if kind == "walk" else [], kind == "direct", target)


def plan_sequence(graph, db, key_poses, *, avoid_unspecified=True, frames=None,
                  transition_cost: float = 0.0) -> list:
    """Solve A -> B -> C ... segment by segment.  ``frames``: None, one int for
    every segment, or a list with one entry (int or None) per segment;
    ``transition_cost``: see ``find_path``."""
    seq = list(key_poses) if key_poses is not None else []
    if len(seq) < 2:
        raise PathError("pick at least two key poses (a start and an end)"
                        if seq else "the key-pose sequence is empty; pick a start and an end key pose")
    n_seg = len(seq) - 1
    if frames is None or isinstance(frames, (int, np.integer)):
        per = [frames] * n_seg
    else:
        per = list(frames)
        if len(per) != n_seg:
            raise PathError(f"frames has {len(per)} entries but the sequence has {n_seg} segments "
                            f"({len(seq)} key poses)")
    return [find_path(graph, db, seq[i], seq[i + 1], avoid_unspecified=avoid_unspecified,
                      frames=per[i], transition_cost=transition_cost) for i in range(n_seg)]
