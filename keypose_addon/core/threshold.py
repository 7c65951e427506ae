"""The automatic transition threshold, and the threshold named in errors.

``auto_threshold`` picks the smallest threshold whose pruned graph holds the
key poses and joins the key-pose types without passing third types
(``type_connectivity``); ``smallest_working_threshold`` is the value an
error message offers when a given threshold keeps no loop.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from .bridges import bridge_tables, checked_graph_use
from .progress import check
from .pruning import coverage as graph_coverage
from .pruning import key_poses_on_clip_edges, prune
from .type_spans import TypeSpans


def type_connectivity(db, window, pruned, cands, max_targets: int = 200):
    """How well the graph serves searches that avoid unrequested types.

    For key poses ``a`` and ``b`` of different types: can a walk go from
    ``a`` to ``b`` passing no key pose of a third type (clip edges and the
    blend windows of transitions both count as passing)?  Returns
    ``(yes, asked)`` over the ordered pairs of structurally reachable key
    poses (see ``structurally_reachable``); with many key poses only
    ``max_targets`` evenly spread ``b`` are asked (one reverse BFS each per
    other type)."""
    spans = TypeSpans(db)
    if len(spans.types) < 2 or pruned is None:
        return 0, 0
    window = int(window)
    kp_c, kp_f, kp_t = spans.kp_clip, spans.kp_row, spans.kp_type
    possible = structurally_reachable(db, window)
    nc, nf, in_scc = pruned["node_clip"], pruned["node_frame"], pruned["in_scc"]
    new_id = np.cumsum(in_scc) - 1
    n = int(in_scc.sum())
    cs, cd, ts_, td_ = pruned["clip_src"], pruned["clip_dst"], pruned["t_src"], pruned["t_dst"]
    ca, ti, cb, tsr = (c[pruned["rows"]] for c in cands)
    src = new_id[np.r_[cs, ts_]]
    dst = new_id[np.r_[cd, td_]]
    e_clip, e_start, e_end = nc[cs], nf[cs], nf[cd]
    mask = np.r_[spans.within(e_clip, e_start, e_end),
                 spans.within(ca, ti, ti + window) | spans.within(cb, tsr, tsr + window)]
    holder = key_poses_on_clip_edges(db, pruned)
    held = np.flatnonzero(holder >= 0)
    head = np.zeros(len(kp_c), dtype=np.int64)   # types passed from the key pose to its edge's end
    tail = np.zeros(len(kp_c), dtype=np.int64)   # ... from its edge's start to the key pose
    head[held] = spans.within(kp_c[held], kp_f[held] + 1, e_end[holder[held]])
    tail[held] = spans.within(kp_c[held], e_start[holder[held]], kp_f[held])
    # targets: every key pose (at most ``max_targets``, evenly spread)
    targets = np.flatnonzero((holder >= 0) & possible)
    if len(targets) > max_targets:
        targets = targets[np.linspace(0, len(targets) - 1, max_targets).astype(np.int64)]
    counts = np.bincount(kp_t[possible], minlength=len(spans.types))
    asked = int((counts.sum() - counts[kp_t[targets]]).sum())
    yes = 0
    # the reversed graph of each type pair, as CSR rows read straight off the
    # edges sorted by destination (no COO sort and duplicate sum per pair:
    # only which nodes reach which matters, parallel edges change nothing)
    by_dst = np.argsort(dst, kind="stable")
    dst_sorted, src_by_dst, mask_by_dst = dst[by_dst], src[by_dst].astype(np.int32), mask[by_dst]
    for tb in range(len(spans.types)):
        b_all = targets[kp_t[targets] == tb]
        strong = None
        for ta in range(len(spans.types)):
            if ta == tb or len(b_all) == 0:
                continue
            allowed = spans.bits[ta] | spans.bits[tb]
            a_idx = np.flatnonzero((kp_t == ta) & (holder >= 0) & possible)
            a_idx = a_idx[(head[a_idx] & ~allowed) == 0]
            bs = b_all[(tail[b_all] & ~allowed) == 0]
            if len(a_idx) == 0 or len(bs) == 0:
                continue
            if strong is None:
                # components of the graph passing type tb only: a subgraph of every
                # pair's graph (ta, tb), so its components group the b of every pair
                # (one component search per type instead of one per pair)
                own = _reversed(n, dst_sorted, src_by_dst, (mask_by_dst & ~spans.bits[tb]) == 0)
                strong = csgraph.connected_components(own, directed=True, connection="strong")[1]
            rev = _reversed(n, dst_sorted, src_by_dst, (mask_by_dst & ~allowed) == 0)
            yes += _pairs_joined(rev, spans, allowed, a_idx, dst[holder[a_idx]], bs, src[holder[bs]], strong)
    return yes, asked


def _reversed(n, dst_sorted, src_by_dst, ok):
    """The reversed graph of the edges ``ok`` (sorted by destination) as CSR."""
    indptr = np.r_[0, np.cumsum(np.bincount(dst_sorted[ok], minlength=n))].astype(np.int32)
    indices = src_by_dst[ok]
    return sparse.csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))


def _pairs_joined(rev, spans, allowed, a_idx, a_node, b_idx, b_node, strong=None) -> int:
    """How many (a, b) pairs have a walk from a's node to b's node (``rev``:
    the allowed graph reversed, so a search from each b finds every a), or a
    run straight along one clip from a to b with no foreign type between.
    One breadth-first search per strongly connected component holding a b
    (a C loop over the edges; a batched shortest_path is several times
    slower for the same answer): nodes of one component reach the same
    nodes, and the b of a type mostly share one (the hour set: 4-5x fewer
    searches).  ``strong``: component labels of any subgraph of ``rev``
    (its components lie inside rev's, so they group the b as soundly);
    None: rev's own."""
    n = rev.shape[0]
    hit = np.zeros((len(b_idx), len(a_idx)), dtype=bool)
    b_node = np.asarray(b_node, dtype=np.int64)
    if strong is not None:
        component = strong[b_node]
    elif len(b_node) > 1:
        component = csgraph.connected_components(rev, directed=True, connection="strong")[1][b_node]
    else:
        component = b_node
    _, first, which = np.unique(component, return_index=True, return_inverse=True)
    for u, j in enumerate(first):
        reach = np.zeros(n, dtype=bool)
        reach[csgraph.breadth_first_order(rev, int(b_node[j]), directed=True, return_predecessors=False)] = True
        hit[which == u] = reach[a_node]
    return int(along_clips(hit, spans, allowed, a_idx, b_idx).sum())


def along_clips(hit, spans, allowed, a_idx, b_idx):
    """``hit`` (b, a) with the pairs that no walk joins but a run straight
    along one clip does (a before b, no foreign type between) set too."""
    kp_c, kp_f = spans.kp_clip, spans.kp_row
    same = (kp_c[a_idx][None, :] == kp_c[b_idx][:, None]) & (kp_f[a_idx][None, :] <= kp_f[b_idx][:, None]) & ~hit
    bi, ai = np.nonzero(same)
    if len(bi):
        between = spans.within(kp_c[b_idx][bi], kp_f[a_idx][ai] + 1, kp_f[b_idx][bi])
        hit[bi, ai] = (between & ~allowed) == 0
    return hit


def structurally_reachable(db, window: int) -> np.ndarray:
    """Key poses that a graph with this window can hold at all: transitions
    arrive at row ``s + k >= k`` and leave at row ``i <= F - k``, so a key
    pose in the first ``k`` or last ``k`` rows of its clip is never on a clip
    edge of a strongly connected graph."""
    window = int(window)
    return np.array([window <= kp.row < db.clips[kp.clip].n_frames - window for kp in db.key_poses], dtype=bool)


# Window pairs closer than this (m^2 per weighted point, 1 mm RMS) are
# repeats of the same motion (looped takes, duplicated frames), not matches.
REPEAT = 1e-6


def ceiling_of(minima, percentile, dropped: int = 0):
    """The ``percentile`` of the local-minimum distances, repeats left out
    (a looped take would otherwise pull it to zero).  ``dropped``: how many
    larger minima the scan did not keep (its memory bound); they count in
    the rank, so on a large library the percentile is that of all minima,
    or the largest kept one when it lies beyond them, not a percentile of
    the best few only (an hour of takes keeps a tenth of its minima, whose
    median is too strict to join walks with runs)."""
    minima = np.asarray(minima, dtype=np.float64)
    basis = minima[minima > REPEAT]
    if len(basis) == 0:
        return float(minima.max()) if len(minima) else np.inf
    if dropped:
        rank = int(percentile / 100.0 * (len(basis) + int(dropped)))
        return float(basis.max() if rank >= len(basis) else np.partition(basis, rank)[rank])
    return float(np.percentile(basis, percentile))


def auto_threshold(db, window, minima, uncapped, cands, *, coverage=0.95, type_coverage=0.99,
                   max_percentile=50.0, ceiling=None, segment=None, checked=None, progress=None):
    """The automatic threshold (m^2 per weighted point).

    Candidate values ``t`` are 64 quantiles of the local-minimum distances up
    to the ``max_percentile`` percentile of the minima above ``REPEAT``
    (``ceiling`` if the caller computed it): a typical, not a good, match,
    and the threshold never goes above it.  The rule picks the smallest
    ``t`` whose pruned graph (all capped minima ``<= t``)

    * holds ``coverage`` of the key poses it could hold at all
      (``structurally_reachable``; without key poses: of the frames, less
      the first and last k of every clip), or as many as the largest
      candidate holds, if fewer, and
    * joins ``type_coverage`` of the pairs of key poses of different types
      that the largest candidate joins without passing a third type
      (``type_connectivity``): only then can the search avoid them.

    ``segment`` / ``checked``: see ``bridges.checked_graph_use``.  Both
    counts grow with ``t`` (more transitions only add walks), so the smallest
    such ``t`` is found by bisection (about 7 graph assemblies;
    ``progress(fraction)`` after each).  Returns ``(threshold, info)``;
    ``info`` goes into ``graph.stats``."""
    minima = np.asarray(minima, dtype=np.float64)
    if len(minima) == 0:
        return np.inf, {"threshold_rule": "auto: no local minima"}
    if ceiling is None:
        ceiling = ceiling_of(minima, max_percentile)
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
    tables = bridge_tables(db, window, cands, segment) if segment is not None else None

    def score(idx):
        if idx not in cache:
            use = checked_graph_use(db, window, cands, minima <= steps[idx], uncapped, segment, checked, tables=tables)
            pruned = prune(db, window, cands, use)
            kp, frames = graph_coverage(db, window, pruned)
            yes, asked = type_connectivity(db, window, pruned, cands)
            cache[idx] = (kp if db.key_poses else frames, yes, asked)
            check(progress, min(1.0, len(cache) / (2 + math.log2(len(steps)))))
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
        "auto_ceiling": ceiling, "auto_evaluations": len(cache)}


def round_up(value, digits=4):
    """``value`` rounded up to ``digits`` significant digits, as text: a
    threshold the user can type that is not below the one meant."""

    if value <= 0 or not np.isfinite(value):
        return f"{value:g}"
    step = 10.0 ** (math.floor(math.log10(value)) - digits + 1)
    up = math.ceil(value / step - 1e-9) * step
    text = f"{up:.{digits}g}"
    while float(text) < value:
        up += step
        text = f"{up:.{digits}g}"
    return text


def smallest_working_threshold(db, window, minima, uncapped, cands):
    """Smallest local-minimum distance whose graph keeps a transition, or None."""
    values = np.unique(minima)
    if len(values) == 0 or prune(db, window, cands, uncapped) is None:
        return None
    lo, hi = 0, len(values) - 1           # bisection: more minima never break a loop
    while lo < hi:
        mid = (lo + hi) // 2
        if prune(db, window, cands, (minima <= values[mid]) & uncapped) is None:
            lo = mid + 1
        else:
            hi = mid
    return float(values[lo])


