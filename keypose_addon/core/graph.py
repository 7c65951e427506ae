"""The motion graph (Kovar, Gleicher, Pighin 2002) on plain arrays.

Nodes sit between frames: node ``(c, f)`` is "just before row f of clip c".
A clip edge plays rows ``start .. end-1`` of one clip; a transition edge
``A_i -> B_j`` blends rows ``A[i .. i+k-1]`` with ``B[j-k+1 .. j]`` over ``k``
frames, leaves node ``(A, i)`` and arrives at node ``(B, j+1)``.

``build_motion_graph`` (see its docstring for every option):

1. windowed distance of every pair of windows (``windowed.WindowedDistance``:
   all clips as one frame sequence, blockwise GEMMs in float32, on a lattice
   of every ``stride``-th window, the upper triangle only since the grid is
   symmetric, one block per core);
2. local minima of the grid in a 3x3-lattice neighbourhood, blockwise, not
   crossing clip pairs; self matches closer than ``gap`` frames dropped
   (``minima.scan_minima``);
3. caps that keep the graph linear in the data (``_cap``), over candidates
   whose blend is smooth (``_cap_clean_blends``, ``blend_check``);
4. the threshold: given, or automatic (``auto_threshold``: the smallest one
   whose pruned graph holds the key poses and joins the key-pose types
   without passing third types);
5. nodes, clip edges, transition edges, pruning to the largest strongly
   connected component, key pose -> (clip edge, offset), exact float64
   distance and alignment of every kept transition.

Threshold units: **m^2 per weighted point** -- the windowed distance (a sum
over the k x J weighted points of the window cloud) divided by the total
weight ``k * sum(joint weights)``; sqrt of it is an RMS distance in metres
(0.02 is about 14 cm).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from .minima import scan_minima
from .windowed import WindowedDistance, window_alignment

CLIP_EDGE = 0
TRANSITION_EDGE = 1


@dataclass
class MotionGraph:
    window: int
    threshold: float
    node_clip: np.ndarray
    node_frame: np.ndarray
    edge_src: np.ndarray
    edge_dst: np.ndarray
    edge_kind: np.ndarray
    edge_length: np.ndarray
    edge_clip: np.ndarray
    edge_start: np.ndarray
    edge_end: np.ndarray
    edge_to_clip: np.ndarray
    edge_to_frame: np.ndarray
    edge_align: np.ndarray
    key_pose_edge: np.ndarray
    key_pose_offset: np.ndarray
    lost_key_poses: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    # windowed distance of each transition edge (m^2 per weighted point,
    # exact float64); 0 for clip edges.  Optional for graphs built by hand.
    edge_distance: np.ndarray | None = None

    @property
    def n_nodes(self) -> int:
        return int(len(self.node_clip))

    @property
    def n_edges(self) -> int:
        return int(len(self.edge_src))

    def adjacency(self, weights=None) -> sparse.csr_matrix:
        """N x N sparse matrix of edge weights (default: lengths in frames).
        Parallel edges keep the smallest weight."""
        w = self.edge_length if weights is None else np.asarray(weights, dtype=np.float64)
        n = self.n_nodes
        if self.n_edges == 0:
            return sparse.csr_matrix((n, n))
        order = np.lexsort((w, self.edge_dst, self.edge_src))
        src, dst, ww = self.edge_src[order], self.edge_dst[order], w[order]
        first = np.ones(len(src), dtype=bool)
        first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
        return sparse.csr_matrix((ww[first].astype(np.float64), (src[first], dst[first])), shape=(n, n))

    def edge_between(self, weights=None) -> dict:
        """(src, dst) -> index of the lightest edge between them."""
        w = self.edge_length if weights is None else np.asarray(weights, dtype=np.float64)
        best: dict = {}
        for e in np.argsort(w, kind="stable"):
            best.setdefault((int(self.edge_src[e]), int(self.edge_dst[e])), int(e))
        return best


# ---------------------------------------------------------------------------
# building the graph


class GraphError(ValueError):
    """No usable motion graph; the message says what to change."""


def _cap(ca, ti, cb, *, segment, max_per_segment, max_per_pair):
    """Caps, for candidates sorted best first (returns a keep mask).

    The frames of each source clip are cut into segments of ``segment``
    windows.  Per segment, at most one transition goes to any one destination
    clip (its best), and at most ``max_per_segment`` leave in total (the best
    ones, so several destinations are kept).  Per ordered clip pair at most
    ``max_per_pair``.  Transitions are thus at most
    ``max_per_segment * frames / segment``: linear in the data, whatever the
    threshold, and spread along every clip instead of piling up where the
    matches happen to be best.  Each rank only depends on better candidates,
    so capping the whole list then thresholding equals thresholding then
    capping (the automatic threshold relies on it)."""
    keep = np.ones(len(ca), dtype=bool)
    if len(ca) == 0:
        return keep
    n_clips = int(max(ca.max(), cb.max())) + 1
    seg = ca * (int(ti.max()) // segment + 1) + ti // segment
    for key, limit in ((seg * n_clips + cb, 1), (seg, max_per_segment), (ca * n_clips + cb, max_per_pair)):
        idx = np.flatnonzero(keep)
        keep[idx[_rank_within(key[idx]) >= limit]] = False
    return keep


def _best_first(d, key):
    """Order by ``d`` (non-negative), ties by ``key`` (non-negative ints):
    the same order whatever the scan's block and thread layout.  The
    distances come from float32 tiles, so they are exact float32 values:
    their bit patterns order like the values, and with the key below them
    one integer sort does it."""
    d = np.asarray(d)
    d32 = d.astype(np.float32)
    if len(d) and key.max() < 2 ** 32 and np.array_equal(d32.astype(d.dtype), d) and d32.min() >= 0:
        combined = (d32.view(np.int32).astype(np.int64) << 32) | key.astype(np.int64)
        return np.argsort(combined)
    order = np.argsort(d)
    ds = d[order]
    tie = np.flatnonzero(ds[1:] == ds[:-1])
    if len(tie):
        run = np.zeros(len(d), dtype=bool)
        run[tie] = True
        run[tie + 1] = True
        idx = np.flatnonzero(run)
        sub = order[idx]
        order[idx] = sub[np.lexsort((key[sub], d[sub]))]
    return order


def _cap_clean_blends(db, window, ca, ti, cb, ts, *, segment, max_per_segment,
                      max_per_pair, frame_weights=None, tolerance: float = 1e-6):
    """``_cap`` over the candidates whose blend is clean (see
    ``build_motion_graph(check_blends=...)``), checking lazily.

    Only candidates the caps keep are blended: check those, drop the bad
    ones, cap again (a dropped one frees its place for the next best of its
    segment / clip pair), check the newly kept ones, until every kept
    candidate is checked.  The result equals capping the list of all clean
    candidates: removing a candidate the caps already rejected changes no
    one's fate (only worse ones of its key rank behind it, and they stay at
    or above the limit), so the unchecked rejected ones need no test.  The
    work stays about the size of the capped list, linear in the data.
    Returns ``(uncapped mask, clean mask (False = checked and dropped),
    number checked, alignment, seconds)``: ``alignment`` (n, 4) holds the exact
    float64 (distance, theta, x0, z0) of every checked candidate (NaN for
    the others), which the graph reuses for the kept ones; ``seconds``: time
    spent aligning and blending.  ``tolerance`` (m): a blend must stay that much under
    the bound, so rounding cannot put a kept transition a hair above it."""
    # lazy imports: synthesis and quality sit above the graph in the layering
    from .blend_check import BlendTables, transition_blend_steps
    from .quality import source_stats

    p99 = source_stats(db)["source_jump_p99_m"]
    k = int(window)
    n = len(ca)
    clean = np.ones(n, dtype=bool)
    checked = np.zeros(n, dtype=bool)
    alignment = np.full((n, 4), np.nan)
    frames_all = np.concatenate([db.positions(c) for c in range(len(db.clips))], axis=0)
    starts = np.concatenate([[0], np.cumsum([c.n_frames for c in db.clips])])
    tables = None
    seg_key = ca * (int(ti.max()) // segment + 1) + ti // segment if n else ca

    spent = 0.0

    def check(todo):
        nonlocal tables, spent
        t0 = time.perf_counter()
        dd, th, x0, z0 = window_alignment(frames_all, frames_all, starts[ca[todo]] + ti[todo],
                                          starts[cb[todo]] + ts[todo], db.joint_weights, k, up=db.up,
                                          frame_weights=frame_weights)
        alignment[todo] = np.stack([dd, th, x0, z0], axis=1)
        if tables is None:
            tables = BlendTables(db)
        steps, _ = transition_blend_steps(db, ca[todo], ti[todo], cb[todo], ts[todo],
                                          np.stack([th, x0, z0], axis=1), k, tables=tables)
        clean[todo] = (steps <= p99 - tolerance).all(axis=1)
        checked[todo] = True
        spent += time.perf_counter() - t0
        return todo[~clean[todo]]

    while True:
        idx = np.flatnonzero(clean)
        kept = _cap(ca[idx], ti[idx], cb[idx], segment=segment, max_per_segment=max_per_segment,
                    max_per_pair=max_per_pair)
        todo = idx[kept & ~checked[idx]]
        if len(todo) == 0:
            break
        bad = check(todo)
        if len(bad):
            # a rejected one's place goes to the next best of its source
            # segment, which sits in the same fast motion: check the rest of
            # those segments now instead of one re-cap per replacement
            more = np.flatnonzero(~checked & np.isin(seg_key, seg_key[bad]))
            if len(more):
                check(more)
    uncapped = np.zeros(n, dtype=bool)
    uncapped[idx[kept]] = True
    return uncapped, clean, int(checked.sum()), alignment, spent


def _rank_within(keys):
    """For a sequence already in priority order, the 0-based rank of each
    item among the items with the same key.  One unstable sort of
    ``key * n + position`` (unique values: the same order a stable sort of
    the keys gives, and numpy's quicksort is several times faster)."""
    n = len(keys)
    keys = np.asarray(keys, dtype=np.int64)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    lo = int(keys.min())
    if (int(keys.max()) - lo + 1) * n < 2 ** 62:
        order = np.argsort((keys - lo) * n + np.arange(n))
    else:                                   # keys too wide to pack: a stable sort
        order = np.argsort(keys, kind="stable")
    sk = keys[order]
    start = np.r_[0, np.flatnonzero(sk[1:] != sk[:-1]) + 1]
    counts = np.diff(np.r_[start, len(sk)])
    ranks_sorted = np.arange(len(sk)) - np.repeat(start, counts)
    ranks = np.empty(len(sk), dtype=np.int64)
    ranks[order] = ranks_sorted
    return ranks


def _assemble(db, window, trans_a, trans_i, trans_b, trans_s):
    """Nodes, clip edges and transition edges (before pruning).

    Transition ``n`` blends ``A[i .. i+k-1]`` with ``B[s .. s+k-1]``
    (``j = s + k - 1``): it leaves node ``(A, i)`` and arrives at ``(B, s + k)``."""
    k = int(window)
    lengths = np.array([c.n_frames for c in db.clips], dtype=np.int64)
    n_clips = len(lengths)
    node_c = np.concatenate([np.arange(n_clips), np.arange(n_clips), trans_a, trans_b])
    node_f = np.concatenate([np.zeros(n_clips, np.int64), lengths, trans_i, trans_s + k])
    key = np.unique(node_c * (int(lengths.max()) + 1) + node_f)        # sorted by (clip, frame)
    node_clip = key // (int(lengths.max()) + 1)
    node_frame = key % (int(lengths.max()) + 1)

    def node_id(c, f):
        return np.searchsorted(key, np.asarray(c) * (int(lengths.max()) + 1) + np.asarray(f))

    same = node_clip[1:] == node_clip[:-1]
    clip_src = np.flatnonzero(same)
    clip_dst = clip_src + 1
    t_src = node_id(trans_a, trans_i)
    t_dst = node_id(trans_b, trans_s + k)
    return node_clip, node_frame, clip_src, clip_dst, t_src, t_dst


def _largest_scc(n_nodes, src, dst):
    """Boolean mask of the nodes in the largest strongly connected component
    (ties: the component holding the lowest node index)."""
    adj = sparse.csr_matrix((np.ones(len(src)), (src, dst)), shape=(n_nodes, n_nodes))
    n_comp, labels = csgraph.connected_components(adj, directed=True, connection="strong")
    sizes = np.bincount(labels, minlength=n_comp)
    first = np.full(n_comp, n_nodes, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n_nodes))
    best = np.lexsort((first, -sizes))[0]
    return labels == best


def _prune(db, window, cands, use):
    """Assemble the graph of the candidates ``use`` and find its largest SCC.
    Returns None when that component holds no transition, else a dict with
    the nodes (``node_clip``, ``node_frame``, ``in_scc``), the kept clip edges
    (``clip_src``, ``clip_dst``), the kept transitions (``t_src``, ``t_dst``,
    ``rows``: their indices into the candidate arrays) in old node ids."""
    rows = np.flatnonzero(use)
    ca, ti, cb, ts = (c[rows] for c in cands)
    node_clip, node_frame, clip_src, clip_dst, t_src, t_dst = _assemble(db, window, ca, ti, cb, ts)
    in_scc = _largest_scc(len(node_clip), np.r_[clip_src, t_src], np.r_[clip_dst, t_dst])
    tk = in_scc[t_src] & in_scc[t_dst]
    if not tk.any():
        return None
    ck = in_scc[clip_src] & in_scc[clip_dst]
    return dict(node_clip=node_clip, node_frame=node_frame, in_scc=in_scc, clip_src=clip_src[ck],
                clip_dst=clip_dst[ck], t_src=t_src[tk], t_dst=t_dst[tk], rows=rows[tk])


def _kp_on_clip_edges(db, pruned):
    """Index of the kept clip edge holding each key pose (-1: none)."""
    nc, nf = pruned["node_clip"], pruned["node_frame"]
    cs, cd = pruned["clip_src"], pruned["clip_dst"]
    if not db.key_poses or len(cs) == 0:
        return np.full(len(db.key_poses), -1, dtype=np.int64)
    scale = int(nf.max()) + 1
    key = nc[cs] * scale + nf[cs]
    order = np.argsort(key)
    kp_c = np.array([kp.clip for kp in db.key_poses])
    kp_f = np.array([kp.frame for kp in db.key_poses])
    pos = np.searchsorted(key[order], kp_c * scale + kp_f, side="right") - 1
    e = order[np.clip(pos, 0, None)]
    ok = (pos >= 0) & (nc[cs[e]] == kp_c) & (nf[cs[e]] <= kp_f) & (kp_f < nf[cd[e]])
    return np.where(ok, e, -1)


def _coverage(db, window, pruned):
    """(key poses on kept clip edges, frames on kept clip edges)."""
    if pruned is None:
        return 0, 0
    nf = pruned["node_frame"]
    frames = int((nf[pruned["clip_dst"]] - nf[pruned["clip_src"]]).sum())
    return int(np.sum(_kp_on_clip_edges(db, pruned) >= 0)), frames


def type_connectivity(db, window, pruned, cands, max_targets: int = 200):
    """How well the graph serves searches that avoid unrequested types.

    For key poses ``a`` and ``b`` of different types: can a walk go from
    ``a`` to ``b`` passing no key pose of a third type (clip edges and the
    blend windows of transitions both count as passing)?  Returns
    ``(yes, asked)`` over the ordered pairs of structurally reachable key
    poses (see ``structurally_reachable``); with many key poses only
    ``max_targets`` evenly spread ``b`` are asked (one reverse BFS each per
    other type)."""
    types = sorted({kp.type for kp in db.key_poses})
    if len(types) < 2 or pruned is None:
        return 0, 0
    k = int(window)
    bit = {t: 1 << n for n, t in enumerate(types)}
    kp_c = np.array([kp.clip for kp in db.key_poses])
    kp_f = np.array([kp.frame for kp in db.key_poses])
    kp_b = np.array([bit[kp.type] for kp in db.key_poses], dtype=np.int64)
    kp_t = np.array([types.index(kp.type) for kp in db.key_poses])
    possible = structurally_reachable(db, k)
    nc, nf, in_scc = pruned["node_clip"], pruned["node_frame"], pruned["in_scc"]
    new_id = np.cumsum(in_scc) - 1
    n = int(in_scc.sum())
    cs, cd, ts_, td_ = pruned["clip_src"], pruned["clip_dst"], pruned["t_src"], pruned["t_dst"]
    ca, ti, cb, tsr = (c[pruned["rows"]] for c in cands)
    src = new_id[np.r_[cs, ts_]]
    dst = new_id[np.r_[cd, td_]]
    mask = np.zeros(len(src), dtype=np.int64)
    e_clip, e_start, e_end = nc[cs], nf[cs], nf[cd]
    for q in range(len(kp_c)):       # key poses are few; every test is vectorised over edges
        on_clip = (e_clip == kp_c[q]) & (e_start <= kp_f[q]) & (kp_f[q] < e_end)
        on_tr = (((ca == kp_c[q]) & (ti <= kp_f[q]) & (kp_f[q] < ti + k))
                 | ((cb == kp_c[q]) & (tsr <= kp_f[q]) & (kp_f[q] < tsr + k)))
        mask[np.r_[on_clip, on_tr]] |= kp_b[q]
    holder = _kp_on_clip_edges(db, pruned)
    head = np.zeros(len(kp_c), dtype=np.int64)   # types passed from the key pose to its edge's end
    tail = np.zeros(len(kp_c), dtype=np.int64)   # ... from its edge's start to the key pose
    for q in np.flatnonzero(holder >= 0):
        e = holder[q]
        same = kp_c == kp_c[q]
        head[q] = np.bitwise_or.reduce(kp_b[same & (kp_f > kp_f[q]) & (kp_f < e_end[e])], initial=0)
        tail[q] = np.bitwise_or.reduce(kp_b[same & (kp_f >= e_start[e]) & (kp_f < kp_f[q])], initial=0)
    # targets: every key pose (at most ``max_targets``, evenly spread)
    targets = np.flatnonzero((holder >= 0) & possible)
    if len(targets) > max_targets:
        targets = targets[np.linspace(0, len(targets) - 1, max_targets).astype(np.int64)]
    counts = np.bincount(kp_t[possible], minlength=len(types))
    asked = int(sum(counts[kp_t[b]] * 0 + (counts.sum() - counts[kp_t[b]]) for b in targets))
    yes = 0
    for tb in range(len(types)):
        b_all = targets[kp_t[targets] == tb]
        for ta in range(len(types)):
            if ta == tb or len(b_all) == 0:
                continue
            allowed = bit[types[ta]] | bit[types[tb]]
            ok = (mask & ~allowed) == 0
            rev = sparse.csr_matrix((np.ones(int(ok.sum())), (dst[ok], src[ok])), shape=(n, n))
            a_idx = np.flatnonzero((kp_t == ta) & (holder >= 0) & possible)
            a_idx = a_idx[(head[a_idx] & ~allowed) == 0]
            a_node = dst[holder[a_idx]]
            for b in b_all:
                if tail[b] & ~allowed:
                    continue
                reach = np.zeros(n, dtype=bool)
                reach[csgraph.breadth_first_order(rev, int(src[holder[b]]), directed=True,
                                                  return_predecessors=False)] = True
                hit = reach[a_node]
                # or straight along one clip, a before b with nothing foreign between
                same = (kp_c[a_idx] == kp_c[b]) & (kp_f[a_idx] <= kp_f[b])
                for q in np.flatnonzero(same & ~hit):
                    between = (kp_c == kp_c[b]) & (kp_f > kp_f[a_idx[q]]) & (kp_f < kp_f[b])
                    hit[q] = not (np.bitwise_or.reduce(kp_b[between], initial=0) & ~allowed)
                yes += int(hit.sum())
    return yes, asked


def structurally_reachable(db, window: int) -> np.ndarray:
    """Key poses that a graph with this window can hold at all: transitions
    arrive at row ``s + k >= k`` and leave at row ``i <= F - k``, so a key
    pose in the first ``k`` or last ``k`` rows of its clip is never on a clip
    edge of a strongly connected graph."""
    k = int(window)
    return np.array([k <= kp.frame < db.clips[kp.clip].n_frames - k for kp in db.key_poses], dtype=bool)


# Window pairs closer than this (m^2 per weighted point, 1 mm RMS) are
# repeats of the same motion (looped takes, duplicated frames), not matches.
REPEAT = 1e-6


def _ceiling(minima, percentile):
    """The ``percentile`` of the local-minimum distances, repeats left out
    (a looped take would otherwise pull it to zero)."""
    minima = np.asarray(minima, dtype=np.float64)
    basis = minima[minima > REPEAT]
    if len(basis) == 0:
        return float(minima.max()) if len(minima) else np.inf
    return float(np.percentile(basis, percentile))


def auto_threshold(db, window, minima, uncapped, cands, *, coverage=0.95, type_coverage=0.99,
                   max_percentile=50.0, ceiling=None):
    """The automatic threshold (m^2 per weighted point).

    Candidate values ``t`` are 64 quantiles of the local-minimum distances up
    to the ``max_percentile`` percentile of the minima above ``REPEAT``
    (``ceiling`` if the caller computed it): a typical, not a good, match,
    and the threshold never goes above it.  The rule picks the smallest
    ``t`` whose pruned graph (all capped minima ``<= t``)

    * holds at least ``coverage`` of the key poses it could hold at all
      (``structurally_reachable``) -- or of the frames, less the first and
      last k of every clip, when there are no key poses -- or as many as the
      largest candidate holds, if that is fewer, and
    * with two or more key-pose types, joins at least ``type_coverage`` of
      the pairs of key poses of different types that the largest candidate
      joins without passing a key pose of a third type
      (``type_connectivity``): the path search avoids unrequested types only
      if such walks exist.

    Both counts grow with ``t`` (more transitions only add walks), so the
    smallest such ``t`` is found by bisection (about 7 graph assemblies).
    Returns ``(threshold, info)``; ``info`` goes into ``graph.stats``."""
    minima = np.asarray(minima, dtype=np.float64)
    if len(minima) == 0:
        return np.inf, {"threshold_rule": "auto: no local minima"}
    if ceiling is None:
        ceiling = _ceiling(minima, max_percentile)
    values = minima[minima <= ceiling]
    if len(values) == 0:
        values = minima[:1] if len(minima) else np.zeros(1)
    steps = np.unique(np.quantile(values, np.linspace(0.0, 1.0, 64)))
    if db.key_poses:
        possible = int(structurally_reachable(db, window).sum())
        what = "key poses"
    else:
        # the first and last k rows of a clip are never on a kept clip edge
        possible = int(sum(max(0, c.n_frames - 2 * window) for c in db.clips))
        what = "frames"
    target = int(np.ceil(coverage * possible))
    cache = {}

    def score(idx):
        if idx not in cache:
            pruned = _prune(db, window, cands, (minima <= steps[idx]) & uncapped)
            kp, frames = _coverage(db, window, pruned)
            yes, asked = type_connectivity(db, window, pruned, cands)
            cache[idx] = (kp if db.key_poses else frames, yes, asked)
        return cache[idx]

    top = len(steps) - 1
    held_top, yes_top, asked = score(top)
    type_target = int(np.ceil(type_coverage * yes_top))
    kp_target = min(target, held_top)

    def good(idx):
        held, yes, _ = score(idx)
        return held >= kp_target and yes >= type_target

    lo, hi = 0, top                    # good(top) holds by construction
    while lo < hi:
        mid = (lo + hi) // 2
        if good(mid):
            hi = mid
        else:
            lo = mid + 1
    best = lo
    held, yes, asked = cache[best]
    rule = (f"auto: smallest local minimum whose graph holds >= {coverage:.0%} of the {possible} {what} "
            f"it can hold" + (f" and joins >= {type_coverage:.0%} of the pairs of key poses of different "
                              f"types (without passing a third type) that the largest candidate joins"
                              if asked else "")
            + f"; at most the {max_percentile:g}th percentile of the local minima ({ceiling:.6g})")
    return float(steps[best]), {
        "threshold_rule": rule, "auto_target": kp_target, "auto_reached": held,
        "type_pairs_joined": yes, "type_pairs_asked": asked, "type_pairs_target": type_target,
        "auto_ceiling": ceiling,
        "auto_evaluations": len(cache),
    }


def _round_up(value, digits=4):
    """``value`` rounded up to ``digits`` significant digits, as text: a
    threshold the user can type that is not below the one meant."""
    import math

    if value <= 0 or not np.isfinite(value):
        return f"{value:g}"
    step = 10.0 ** (math.floor(math.log10(value)) - digits + 1)
    up = math.ceil(value / step - 1e-9) * step
    text = f"{up:.{digits}g}"
    while float(text) < value:
        up += step
        text = f"{up:.{digits}g}"
    return text


def _smallest_working_threshold(db, window, minima, uncapped, cands):
    """Smallest local-minimum distance whose graph keeps a transition, or None."""
    values = np.unique(minima)
    if len(values) == 0 or _prune(db, window, cands, uncapped) is None:
        return None
    lo, hi = 0, len(values) - 1           # bisection: more minima never break a loop
    while lo < hi:
        mid = (lo + hi) // 2
        if _prune(db, window, cands, (minima <= values[mid]) & uncapped) is None:
            lo = mid + 1
        else:
            hi = mid
    return float(values[lo])


def build_motion_graph(db, *, window: int = 6, threshold: float | None = None, progress=None,
                       radius: int | None = None, gap: int | None = None,
                       segment: int | None = None, max_per_segment: int = 2, max_per_pair: int = 64,
                       stride: int | None = None,
                       coverage: float = 0.95, type_coverage: float = 0.99, max_percentile: float = 50.0,
                       frame_weights=None, dtype=np.float32, block: int = 512,
                       col_tile: int = 1024, workers: int | None = None, check_blends: bool = True,
                       _failed_threshold=None) -> MotionGraph:
    """Build and prune the motion graph of ``db``.

    * ``window``: k, frames per transition window (and per blended transition).
      Default 6 (0.2 s at 30 fps), not Kovar's 1/3 s: a transition arrives
      at row ``s + k`` and leaves at row ``i <= F - k``, so key poses in the
      first or last ``k`` rows of a take can never be reached; on the fight
      set 13 of 114 key poses are within 10 frames of a clip end (2 within
      6), so k = 10 caps reachability at 89%.
    * ``threshold``: largest accepted windowed distance in **m^2 per weighted
      point** (the windowed distance divided by ``k * sum(joint weights)``);
      ``None`` picks it from the data (see ``auto_threshold``).
    * ``progress(fraction)``: called after every block of rows (0..1).
    * ``stride`` (default k // 2, 3 for k = 6): windows are compared every
      ``stride`` rows of each clip (see ``WindowedDistance``), so transitions
      leave and arrive on shared rows (fewer nodes) and the grid costs
      1/stride^2 of the elementwise work.  ``stride=1``: every window.
    * ``radius`` (frames, default ``k // 2``, rounded to whole strides, at
      least one): local minima are taken over a (2r+1)^2 neighbourhood of the
      grid: two minima closer than half a window in both clips share most of
      their frames, so they are one transition opportunity, not two.
    * ``gap``: in a clip against itself, matches with ``|i - s| < gap``
      (default 2k) are dropped: they are the clip itself, slightly shifted
      (trivial transitions that skip or repeat a few frames).
    * ``segment`` (frames, default k // 2) / ``max_per_segment`` (2) /
      ``max_per_pair`` (64): caps, best distances first (see ``_cap``): per
      run of ``segment`` source frames one transition per destination clip
      and ``max_per_segment`` in all; ``max_per_pair`` per ordered clip pair.
      They keep the graph linear in the data whatever the threshold;
      ``stats['capped']`` counts the candidates they removed.
    * ``coverage`` / ``type_coverage`` / ``max_percentile``: the automatic
      threshold rule (``auto_threshold``).
    * ``check_blends`` (default True): keep only transitions an animator
      would accept as they will be played.  A small windowed distance says
      the two windows look alike, not that blending them is smooth: inside
      fast motion (a kick) two similar windows moving at different phases
      blend into a step faster than either source (fight set: kick row 63 ->
      row 335, distance 0.0095, a joint 1.7 cm faster in one frame than the
      kick itself).  Every candidate the caps would keep is blended exactly
      as ``synthesis.synthesize`` does (``blend_check.transition_blend_steps``)
      and dropped when, at a step it touches, some joint moves more than
      the source set's 99th percentile of per-frame joint displacement
      (even where the blended sources themselves move faster, as inside a
      kick: a blend there is where a pop would show, and on the fight set
      the strict bound rejects 7 of 1,545 checked candidates and changes
      no type pair's answer).  Dropping happens before capping, so
      the next-best transition of the same segment takes the place (see
      ``_cap_clean_blends``), and before the automatic threshold, which thus
      picks from clean transitions only.  ``stats['blends_checked']`` /
      ``stats['blends_rejected']`` (the latter among the candidates under
      the threshold) say how many.  It is checked for the default blend
      (the whole window); a shorter ``synthesize(blend=...)`` is not.  When
      the clean transitions form no loop at all (e.g. two slow takes whose
      only matches are far apart), the graph is built without the check
      rather than not at all: ``stats['check_blends']`` then says so.
    * ``frame_weights``: per-frame window weights (k,), default uniform.
    * ``dtype`` (float32) / ``block`` / ``col_tile`` (lattice windows per
      tile) / ``workers`` (threads, default all cores up to 4): how the grid
      is computed; they do not change the result (ties included).

    Raises ``GraphError`` when no transition survives, naming a threshold
    that keeps one and the automatic one.  ``graph.stats`` holds the counts
    (frames, frames_kept, nodes, edges, transitions, key_poses,
    key_poses_reachable, threshold, window, local_minima, candidates,
    capped, ...) and timings (seconds_prepare / _distance / _graph).
    """

    t_start = time.perf_counter()
    threshold_arg = threshold
    k = int(window)
    if k < 1:
        raise ValueError(f"window must be at least 1 frame, got {window}")
    if threshold is not None and not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive number (m^2 per weighted point), got {threshold}")
    radius = max(1, k // 2) if radius is None else int(radius)
    radius = max(1, min(radius, k - 1)) if k > 1 else 1
    gap = 2 * k if gap is None else int(gap)
    segment = max(1, k // 2) if segment is None else max(1, int(segment))
    stride = max(1, k // 2) if stride is None else max(1, min(int(stride), k))
    lattice_radius = max(1, int(round(radius / stride)))
    weights = db.joint_weights
    positions = [db.positions(c) for c in range(len(db.clips))]
    engine = WindowedDistance(positions, weights, k, up=db.up, frame_weights=frame_weights, dtype=dtype,
                              stride=stride, separation=lattice_radius)
    total = engine.total_weight
    t_prep = time.perf_counter()
    # the scan compares raw sums: a little slack, the exact test is on the normalised values
    ceiling = np.inf if threshold is None else float(threshold) * total * (1 + 1e-5)
    ga, gb, dmin, smallest, n_dropped = scan_minima(engine, radius=lattice_radius, gap=gap, ceiling=ceiling,
                                                     block=block, col_tile=col_tile, progress=progress,
                                                     workers=workers)
    t_scan = time.perf_counter()
    raw = dmin                       # exact float32 values (for the ordering)
    dmin = dmin / total
    smallest = smallest / total
    n_minima = len(dmin)
    auto_ceiling = None
    if threshold is None and _failed_threshold is None and len(dmin):
        # the automatic threshold never exceeds this; drop what lies above before sorting
        auto_ceiling = _ceiling(dmin, max_percentile)
        keep = dmin <= auto_ceiling
        ga, gb, dmin, raw = ga[keep], gb[keep], dmin[keep], raw[keep]
    order = _best_first(raw, ga * engine.n_windows + gb)
    ga, gb, dmin = ga[order], gb[order], dmin[order]
    ca, cb = engine.clip_of_window[ga], engine.clip_of_window[gb]
    ti, ts = engine.frame_of_window[ga], engine.frame_of_window[gb]
    if check_blends:
        uncapped, blend_ok, n_checked, checked_align, t_blends = _cap_clean_blends(
            db, k, ca, ti, cb, ts, segment=segment, max_per_segment=max_per_segment,
            max_per_pair=max_per_pair, frame_weights=frame_weights)
    else:
        uncapped = _cap(ca, ti, cb, segment=segment, max_per_segment=max_per_segment,
                        max_per_pair=max_per_pair)
        blend_ok, n_checked = np.ones(len(ca), dtype=bool), 0
        checked_align, t_blends = None, 0.0
    cands = (ca, ti, cb, ts)
    auto_info = {}
    rule = "given"
    if _failed_threshold is not None:
        threshold = _failed_threshold
    elif threshold is None:
        threshold, auto_info = auto_threshold(db, k, dmin, uncapped, cands, coverage=coverage,
                                              type_coverage=type_coverage, max_percentile=max_percentile,
                                              ceiling=auto_ceiling)
        rule = auto_info.pop("threshold_rule")
    threshold = float(threshold)
    below = dmin <= threshold
    use = below & uncapped
    pruned = _prune(db, k, cands, use)
    if pruned is None and check_blends:
        # no loop of clean transitions: a graph of rough ones beats no graph
        # (the search still works; the motion's report shows the roughness)
        g = build_motion_graph(db, window=k, threshold=threshold_arg, progress=progress, radius=radius, gap=gap,
                               segment=segment, max_per_segment=max_per_segment, max_per_pair=max_per_pair,
                               stride=stride, coverage=coverage, type_coverage=type_coverage,
                               max_percentile=max_percentile, frame_weights=frame_weights, dtype=dtype,
                               block=block, col_tile=col_tile, workers=workers, check_blends=False,
                               _failed_threshold=_failed_threshold)
        g.stats["check_blends"] = "skipped: the clean transitions form no loop"
        return g
    if pruned is None:
        if np.isfinite(ceiling):     # only minima under the threshold were kept: look at all of them
            return build_motion_graph(db, window=k, threshold=None, radius=radius, gap=gap, segment=segment,
                                      max_per_segment=max_per_segment, max_per_pair=max_per_pair,
                                      stride=stride, coverage=coverage, type_coverage=type_coverage,
                                      max_percentile=max_percentile, frame_weights=frame_weights, dtype=dtype, block=block,
                                      col_tile=col_tile, workers=workers, check_blends=check_blends,
                                      _failed_threshold=threshold)
        suggestion = _smallest_working_threshold(db, k, dmin, uncapped, cands)
        if suggestion is None:
            hint = ("no two windows of the motion form a loop at any threshold: add motion, or use a shorter "
                    f"window (clips need at least {k} frames)" if not np.isfinite(smallest) else
                    f"even accepting every local minimum (the smallest is {smallest:.6g}) leaves no loop: "
                    "add motion that returns to earlier poses, or lower the window")
            raise GraphError(f"no transitions under threshold {threshold:.6g} m^2 per weighted point "
                             f"(window {k}): {hint}")
        auto = ""
        try:
            t_auto, _ = auto_threshold(db, k, dmin, uncapped, cands, coverage=coverage,
                                       type_coverage=type_coverage, max_percentile=max_percentile)
            if np.isfinite(t_auto) and t_auto > suggestion:
                auto = f" (the automatic threshold would be {_round_up(t_auto)})"
        except (ValueError, IndexError):       # no usable candidate steps: keep the basic message
            pass
        raise GraphError(f"no transitions under threshold {threshold:.6g} m^2 per weighted point (window {k}); "
                         f"the smallest local minimum is {smallest:.6g}; a threshold of {_round_up(suggestion)} "
                         f"or more keeps a loop of transitions{auto}")
    n_candidates = int(below.sum())
    n_rejected = int(np.sum(below & ~blend_ok))
    n_capped = int(np.sum(below & blend_ok & ~uncapped))
    node_clip, node_frame, in_scc = pruned["node_clip"], pruned["node_frame"], pruned["in_scc"]
    clip_src, clip_dst, t_src, t_dst = pruned["clip_src"], pruned["clip_dst"], pruned["t_src"], pruned["t_dst"]
    new_id = np.cumsum(in_scc) - 1
    sel = pruned["rows"]
    ca, cb, ti, ts, dmin = ca[sel], cb[sel], ti[sel], ts[sel], dmin[sel]

    # Exact float64 alignment, only for the kept transitions (the blend
    # check computed it already for every kept one).
    if checked_align is not None and not np.isnan(checked_align[sel]).any():
        found = checked_align[sel]
    else:
        # one batched call over all clip pairs: windows indexed in the concatenated frames
        frames_all = np.concatenate(positions, axis=0)
        starts = np.concatenate([[0], np.cumsum([len(p) for p in positions])])
        found = np.zeros((len(ti), 4))
        for lo in range(0, len(ti), 4096):       # bounded temporaries
            sl = slice(lo, lo + 4096)
            found[sl] = np.stack(window_alignment(frames_all, frames_all, starts[ca[sl]] + ti[sl],
                                                  starts[cb[sl]] + ts[sl], weights, k, up=db.up,
                                                  frame_weights=frame_weights), axis=1)
    align = found[:, 1:]
    dist_exact = found[:, 0] / total

    n_clip_edges, n_trans = len(clip_src), len(t_src)
    e_clip = np.concatenate([node_clip[clip_src], ca])
    e_start = np.concatenate([node_frame[clip_src], ti])
    e_end = np.concatenate([node_frame[clip_dst], ti + k])
    graph = MotionGraph(
        window=k, threshold=threshold,
        node_clip=node_clip[in_scc].astype(np.int64), node_frame=node_frame[in_scc].astype(np.int64),
        edge_src=new_id[np.concatenate([clip_src, t_src])].astype(np.int64),
        edge_dst=new_id[np.concatenate([clip_dst, t_dst])].astype(np.int64),
        edge_kind=np.r_[np.full(n_clip_edges, CLIP_EDGE), np.full(n_trans, TRANSITION_EDGE)].astype(np.int64),
        edge_length=(e_end - e_start).astype(np.int64),
        edge_clip=e_clip.astype(np.int64), edge_start=e_start.astype(np.int64), edge_end=e_end.astype(np.int64),
        edge_to_clip=np.r_[np.full(n_clip_edges, -1), cb].astype(np.int64),
        edge_to_frame=np.r_[np.full(n_clip_edges, -1), ts + k - 1].astype(np.int64),
        edge_align=np.concatenate([np.zeros((n_clip_edges, 3)), align]),
        key_pose_edge=np.zeros(0, np.int64), key_pose_offset=np.zeros(0, np.int64),
        edge_distance=np.r_[np.zeros(n_clip_edges), dist_exact])
    _map_key_poses(graph, db)
    t_end = time.perf_counter()
    frames_kept = int(graph.edge_length[graph.edge_kind == CLIP_EDGE].sum())
    graph.stats = {
        "frames": int(db.n_frames), "frames_kept": frames_kept,
        "nodes": graph.n_nodes, "edges": graph.n_edges, "transitions": n_trans,
        "key_poses": len(db.key_poses),
        "key_poses_reachable": int(np.sum(graph.key_pose_edge >= 0)),
        "threshold": threshold, "threshold_units": "m^2 per weighted point", "threshold_rule": rule,
        "window": k, "radius": radius, "lattice_radius": lattice_radius, "gap": gap,
        "local_minima": n_minima, "minima_dropped": n_dropped, "candidates": n_candidates,
        "capped": n_capped, "stride": stride, "segment": segment, "max_per_segment": max_per_segment,
        "max_per_pair": max_per_pair, "smallest_minimum": smallest,
        "transitions_before_pruning": int(use.sum()), "check_blends": bool(check_blends),
        "blends_checked": int(n_checked), "blends_rejected": n_rejected, **auto_info,
        "seconds_prepare": t_prep - t_start, "seconds_distance": t_scan - t_prep,
        "seconds_graph": t_end - t_scan, "seconds_blend_check": t_blends, "seconds": t_end - t_start,
    }
    if progress is not None:
        progress(1.0)
    return graph


def _map_key_poses(graph, db):
    """Key pose -> (kept clip edge holding its frame, offset in the edge)."""
    n = len(db.key_poses)
    edge = np.full(n, -1, dtype=np.int64)
    offset = np.zeros(n, dtype=np.int64)
    clip_edges = np.flatnonzero(graph.edge_kind == CLIP_EDGE)
    order = clip_edges[np.lexsort((graph.edge_start[clip_edges], graph.edge_clip[clip_edges]))]
    e_clip, e_start, e_end = graph.edge_clip[order], graph.edge_start[order], graph.edge_end[order]
    for q, kp in enumerate(db.key_poses):
        lo = np.searchsorted(e_clip, kp.clip, side="left")
        hi = np.searchsorted(e_clip, kp.clip, side="right")
        pos = lo + np.searchsorted(e_start[lo:hi], kp.frame, side="right") - 1
        if lo <= pos < hi and e_start[pos] <= kp.frame < e_end[pos]:
            edge[q] = order[pos]
            offset[q] = kp.frame - e_start[pos]
    graph.key_pose_edge = edge
    graph.key_pose_offset = offset
    graph.lost_key_poses = [int(q) for q in np.flatnonzero(edge < 0)]

