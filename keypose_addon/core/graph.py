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
3. caps that keep the graph linear in the data (``transitions.cap``), over candidates
   whose blend is smooth (``transitions.cap_clean_blends``, ``blend_check``);
4. the threshold: given, or automatic (``threshold.auto_threshold``: the smallest one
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
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import sparse

from .lost import explain_lost
from .minima import scan_minima
from .progress import check, scaled, stage
from .pruning import prune
from .bridges import checked_graph_use
from .threshold import auto_threshold, ceiling_of, round_up, smallest_working_threshold
from .transitions import best_first, cap, cap_clean_blends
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


@dataclass(frozen=True)
class GraphOptions:
    """Every option of build_motion_graph (frozen: a retry is replace(options, ...)).

    * ``window``: k, frames per transition window (and per blended transition).
      Default 6 (0.2 s at 30 fps), not Kovar's 1/3 s: a transition arrives
      at row ``s + k`` and leaves at row ``i <= F - k``, so key poses in the
      first or last ``k`` rows of a take can never be reached; on the fight
      set 13 of 114 key poses are within 10 frames of a clip end (2 within
      6), so k = 10 caps reachability at 89%.
    * ``threshold``: largest accepted windowed distance in **m^2 per weighted
      point** (the windowed distance divided by ``k * sum(joint weights)``);
      ``None`` picks it from the data (see ``threshold.auto_threshold``).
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
      ``max_per_pair`` (64) / ``part`` (600 frames, 20 s at 30 fps): caps,
      best distances first (see ``transitions.cap``): per run of ``segment``
      source frames one transition per destination part (a clip, or each
      ``part`` frames of a longer one) and ``max_per_segment`` in all;
      ``max_per_pair`` per ordered pair of parts.
      They keep the graph linear in the data whatever the threshold;
      ``stats['capped']`` counts the candidates they removed.
    * ``coverage`` / ``type_coverage`` / ``max_percentile``: the automatic
      threshold rule (``threshold.auto_threshold``).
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
      ``transitions.cap_clean_blends``), and before the automatic threshold, which thus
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
    """
    window: int = 6
    threshold: float | None = None
    radius: int | None = None
    gap: int | None = None
    segment: int | None = None
    max_per_segment: int = 2
    max_per_pair: int = 64
    part: int = 600
    stride: int | None = None
    coverage: float = 0.95
    type_coverage: float = 0.99
    max_percentile: float = 50.0
    frame_weights: object = None
    dtype: object = np.float32
    block: int = 512
    col_tile: int = 1024
    workers: int | None = None
    check_blends: bool = True


def build_motion_graph(db, options: GraphOptions | None = None, *, progress=None, **changes) -> MotionGraph:
    """Build and prune the motion graph of ``db``.

    ``options``: a ``GraphOptions`` (default: all defaults); keyword
    arguments replace single options (``build_motion_graph(db, window=4)``).
    ``progress(fraction)``: called after every block of rows of the distance
    scan (0..0.9) and every step of the automatic threshold (..1.0); a
    ``core.progress.Progress`` also hears the stages "distance" and "graph",
    and its ``cancel()`` stops the build there with ``Cancelled``.

    Raises ``GraphError`` when no transition survives, naming a threshold
    that keeps one and the automatic one.  ``graph.stats`` holds the counts
    (frames, frames_kept, nodes, edges, transitions, key_poses,
    key_poses_reachable, threshold, window, local_minima, candidates,
    capped, ...) and timings (seconds_prepare / _distance / _graph).
    """
    options = replace(options or GraphOptions(), **changes)
    stage(progress, "distance")
    return _build(db, options, progress, failed_threshold=None)


@dataclass
class _Layout:
    """The options that default to a fraction of the window, resolved."""
    window: int
    radius: int
    gap: int
    segment: int
    stride: int
    lattice_radius: int


def _layout(options) -> _Layout:
    window = int(options.window)
    if window < 1:
        raise ValueError(f"window must be at least 1 frame, got {options.window}")
    threshold = options.threshold
    if threshold is not None and not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive number (m^2 per weighted point), got {threshold}")
    radius = max(1, window // 2) if options.radius is None else int(options.radius)
    radius = max(1, min(radius, window - 1)) if window > 1 else 1
    gap = 2 * window if options.gap is None else int(options.gap)
    segment = max(1, window // 2) if options.segment is None else max(1, int(options.segment))
    stride = max(1, window // 2) if options.stride is None else max(1, min(int(options.stride), window))
    return _Layout(window, radius, gap, segment, stride, max(1, int(round(radius / stride))))


@dataclass
class _Candidates:
    """Local minima of the windowed distance, best first, after the caps."""
    rows: tuple            # (source clip, source row, destination clip, destination row) arrays
    distance: np.ndarray   # m^2 per weighted point
    uncapped: np.ndarray   # kept by the caps
    blend_ok: np.ndarray   # not rejected by the blend check
    n_checked: int
    checked_align: object          # transitions.CheckedAlignment (check_blends) or None
    blends: object = None  # transitions.BlendChecker (check_blends), for bridges chosen later

    @property
    def seconds_blends(self):
        return 0.0 if self.blends is None else self.blends.seconds


def _rank_candidates(db, options, layout, engine, minima, progress) -> _Candidates:
    """Order the minima ``[ga, gb, dmin, raw]`` best first (the list is emptied: each unsorted
    array is freed once sorted) and apply the caps (over clean blends when ``check_blends``)."""
    ga, gb, dmin, raw = minima
    minima.clear()
    order = best_first(raw, ga * engine.n_windows + gb)
    del raw
    ga, gb, dmin = ga[order], gb[order], dmin[order]
    del order
    ca, cb = engine.clip_of_window[ga], engine.clip_of_window[gb]
    ti, ts = engine.frame_of_window[ga], engine.frame_of_window[gb]
    del ga, gb
    caps = dict(segment=layout.segment, max_per_segment=options.max_per_segment,
                max_per_pair=options.max_per_pair, part=options.part)
    if options.check_blends:
        uncapped, blend_ok, n_checked, checked_align, blends = cap_clean_blends(
            db, layout.window, ca, ti, cb, ts, frame_weights=options.frame_weights, **caps)
    else:
        uncapped = cap(ca, ti, cb, ts, **caps)
        blend_ok, n_checked = np.ones(len(ca), dtype=bool), 0
        checked_align, blends = None, None
    check(progress, 0.9)
    return _Candidates((ca, ti, cb, ts), dmin, uncapped, blend_ok, n_checked, checked_align, blends)


def _build(db, options, progress, failed_threshold):
    """One build attempt; ``failed_threshold``: a given threshold that kept no
    loop, retried over all the minima to name one that does."""
    t_start = time.perf_counter()
    lay = _layout(options)
    window = lay.window
    threshold = options.threshold
    positions = [db.positions(c) for c in range(len(db.clips))]
    engine = WindowedDistance(positions, db.joint_weights, window, up=db.up, frame_weights=options.frame_weights,
                              dtype=options.dtype, stride=lay.stride, separation=lay.lattice_radius)
    total = engine.total_weight
    t_prep = time.perf_counter()
    # the scan compares raw sums: a little slack, the exact test is on the normalised values
    ceiling = np.inf if threshold is None else float(threshold) * total * (1 + 1e-5)
    ga, gb, dmin, smallest, n_dropped = scan_minima(engine, radius=lay.lattice_radius, gap=lay.gap,
                                                     ceiling=ceiling, block=options.block,
                                                     col_tile=options.col_tile, progress=progress,
                                                     workers=options.workers)
    t_scan = time.perf_counter()
    engine.release()                 # only its lattice is needed from here on
    stage(progress, "graph")
    raw = dmin                       # exact float32 values (for the ordering)
    dmin = dmin / total
    smallest = smallest / total
    n_minima = len(dmin)
    auto_ceiling = None
    if threshold is None and failed_threshold is None and len(dmin):
        # the automatic threshold never exceeds this; drop what lies above before sorting
        auto_ceiling = ceiling_of(dmin, options.max_percentile, dropped=n_dropped)
        keep = dmin <= auto_ceiling
        ga, gb, dmin, raw = ga[keep], gb[keep], dmin[keep], raw[keep]
    minima = [ga, gb, dmin, raw]
    del ga, gb, dmin, raw
    found = _rank_candidates(db, options, lay, engine, minima, progress)
    rule_options = dict(coverage=options.coverage, type_coverage=options.type_coverage,
                        max_percentile=options.max_percentile)
    auto_info = {}
    rule = "given"
    if failed_threshold is not None:
        threshold = failed_threshold
    elif threshold is None:
        threshold, auto_info = auto_threshold(db, window, found.distance, found.uncapped, found.rows,
                                              ceiling=auto_ceiling, segment=lay.segment,
                                              checked=found if options.check_blends else None,
                                              progress=scaled(progress, 0.9, 0.99), **rule_options)
        rule = auto_info.pop("threshold_rule")
    threshold = float(threshold)
    below = found.distance <= threshold
    use = checked_graph_use(db, lay.window, found.rows, below, found.uncapped, lay.segment,
                            found if options.check_blends else None)
    pruned = prune(db, window, found.rows, use)
    if pruned is None and options.check_blends:
        # no loop of clean transitions: a graph of rough ones beats no graph
        # (the search still works; the motion's report shows the roughness)
        g = _build(db, replace(options, check_blends=False), progress, failed_threshold)
        g.stats["check_blends"] = "skipped: the clean transitions form no loop"
        return g
    if pruned is None:
        if np.isfinite(ceiling):     # only minima under the threshold were kept: look at all of them
            return _build(db, replace(options, threshold=None), progress, failed_threshold=threshold)
        raise _no_loop_error(db, window, found, threshold, smallest, rule_options)
    graph = _graph_of(db, options, lay, positions, total, found, pruned, threshold)
    if (failed_threshold is None and options.threshold is not None and np.isfinite(ceiling)
            and _misses_goal(db, options, graph)):
        # the scan kept only minima under the given threshold: look at all of
        # them, so the report can name larger thresholds that keep the lost ones
        return _build(db, replace(options, threshold=None), progress, failed_threshold=threshold)
    t_end = time.perf_counter()
    graph.stats = _stats(db, options, lay, graph, found, below, use, threshold, rule, auto_info,
                         n_minima=n_minima, n_dropped=n_dropped, smallest=smallest,
                         times=(t_start, t_prep, t_scan, t_end))
    graph.stats.update(_lost_report(db, options, lay, found, graph, threshold,
                                    given=options.threshold is not None or failed_threshold is not None))
    if progress is not None:
        progress(1.0)
    return graph


def _stats(db, options, lay, graph, found, below, use, threshold, rule, auto_info, *, n_minima, n_dropped,
           smallest, times) -> dict:
    """``graph.stats``: counts, the options as resolved, timings."""
    t_start, t_prep, t_scan, t_end = times
    n_trans = int(np.sum(graph.edge_kind == TRANSITION_EDGE))
    return {
        "frames": int(db.n_frames),
        "frames_kept": int(graph.edge_length[graph.edge_kind == CLIP_EDGE].sum()),
        "nodes": graph.n_nodes, "edges": graph.n_edges, "transitions": n_trans,
        "key_poses": len(db.key_poses),
        "key_poses_reachable": int(np.sum(graph.key_pose_edge >= 0)),
        "threshold": threshold, "threshold_units": "m^2 per weighted point", "threshold_rule": rule,
        "window": lay.window, "radius": lay.radius, "lattice_radius": lay.lattice_radius, "gap": lay.gap,
        "local_minima": n_minima, "minima_dropped": n_dropped, "candidates": int(below.sum()),
        "capped": int(np.sum(below & found.blend_ok & ~found.uncapped)), "stride": lay.stride,
        "segment": lay.segment, "max_per_segment": options.max_per_segment,
        "max_per_pair": options.max_per_pair, "smallest_minimum": smallest,
        "transitions_before_pruning": int(use.sum()), "bridges": int(np.sum(use & ~found.uncapped)),
        "check_blends": bool(options.check_blends),
        "blends_checked": int(found.n_checked), "blends_rejected": int(np.sum(below & ~found.blend_ok)),
        **auto_info,
        "seconds_prepare": t_prep - t_start, "seconds_distance": t_scan - t_prep,
        "seconds_graph": t_end - t_scan, "seconds_blend_check": found.seconds_blends,
        "seconds": t_end - t_start,
    }


def _misses_goal(db, options, graph) -> bool:
    """The graph holds fewer than ``coverage`` of the key poses."""
    return len(db.key_poses) - len(graph.lost_key_poses) < int(np.ceil(options.coverage * len(db.key_poses)))


def _lost_report(db, options, lay, found, graph, threshold, given) -> dict:
    """``lost``: why each key pose off the graph is off it (``lost.explain_lost``);
    ``coverage_goal_met``: whether the graph holds ``coverage`` of the key
    poses; the larger thresholds that would keep them are only searched for
    when it does not (or when the threshold was given)."""
    if not db.key_poses:
        return {"lost": [], "coverage_goal_met": True}
    met = not _misses_goal(db, options, graph)
    lost = explain_lost(db, lay.window, found.rows, found.distance, found.uncapped, found.blend_ok, threshold,
                        segment=lay.segment, lost=graph.lost_key_poses, ladder=not met or given,
                        stride_of=lambda w: _layout(replace(options, window=w)).stride)
    return {"lost": lost, "coverage_goal_met": bool(met),
            "coverage_goal": int(np.ceil(options.coverage * len(db.key_poses)))}


def _no_loop_error(db, window, found, threshold, smallest, rule_options) -> GraphError:
    """The error for a threshold that keeps no loop: names one that does."""
    suggestion = smallest_working_threshold(db, window, found.distance, found.uncapped, found.rows)
    if suggestion is None:
        hint = ("no two windows of the motion form a loop at any threshold: add motion, or use a shorter "
                f"window (clips need at least {window} frames)" if not np.isfinite(smallest) else
                f"even accepting every local minimum (the smallest is {smallest:.6g}) leaves no loop: "
                "add motion that returns to earlier poses, or lower the window")
        return GraphError(f"no transitions under threshold {threshold:.6g} m^2 per weighted point "
                          f"(window {window}): {hint}")
    auto = ""
    try:
        t_auto, _ = auto_threshold(db, window, found.distance, found.uncapped, found.rows, **rule_options)
        if np.isfinite(t_auto) and t_auto > suggestion:
            auto = f" (the automatic threshold would be {round_up(t_auto)})"
    except (ValueError, IndexError):       # no usable candidate steps: keep the basic message
        pass
    return GraphError(f"no transitions under threshold {threshold:.6g} m^2 per weighted point (window {window}); "
                      f"the smallest local minimum is {smallest:.6g}; a threshold of {round_up(suggestion)} "
                      f"or more keeps a loop of transitions{auto}")


def _exact_alignment(db, options, window, positions, found, sel) -> np.ndarray:
    """(n, 4) exact float64 (distance, theta, x0, z0) of the kept transitions
    (the blend check computed it already for every kept one)."""
    if found.checked_align is not None and not np.isnan(found.checked_align[sel]).any():
        return found.checked_align[sel]
    ca, ti, cb, ts = (c[sel] for c in found.rows)
    # one batched call over all clip pairs: windows indexed in the concatenated frames
    frames_all = np.concatenate(positions, axis=0)
    starts = np.concatenate([[0], np.cumsum([len(p) for p in positions])])
    out = np.zeros((len(ti), 4))
    for lo in range(0, len(ti), 4096):       # bounded temporaries
        sl = slice(lo, lo + 4096)
        out[sl] = np.stack(window_alignment(frames_all, frames_all, starts[ca[sl]] + ti[sl],
                                            starts[cb[sl]] + ts[sl], db.joint_weights, window, up=db.up,
                                            frame_weights=options.frame_weights), axis=1)
    return out


def _graph_of(db, options, lay, positions, total, found, pruned, threshold) -> MotionGraph:
    """The MotionGraph of the pruned nodes and edges (renumbered), with the
    exact distance and alignment of every kept transition."""
    window = lay.window
    node_clip, node_frame, in_scc = pruned["node_clip"], pruned["node_frame"], pruned["in_scc"]
    clip_src, clip_dst, t_src, t_dst = pruned["clip_src"], pruned["clip_dst"], pruned["t_src"], pruned["t_dst"]
    new_id = np.cumsum(in_scc) - 1
    sel = pruned["rows"]
    ca, ti, cb, ts = (c[sel] for c in found.rows)
    exact = _exact_alignment(db, options, window, positions, found, sel)
    align = exact[:, 1:]
    dist_exact = exact[:, 0] / total
    n_clip_edges, n_trans = len(clip_src), len(t_src)
    e_clip = np.concatenate([node_clip[clip_src], ca])
    e_start = np.concatenate([node_frame[clip_src], ti])
    e_end = np.concatenate([node_frame[clip_dst], ti + window])
    graph = MotionGraph(
        window=window, threshold=threshold,
        node_clip=node_clip[in_scc].astype(np.int64), node_frame=node_frame[in_scc].astype(np.int64),
        edge_src=new_id[np.concatenate([clip_src, t_src])].astype(np.int64),
        edge_dst=new_id[np.concatenate([clip_dst, t_dst])].astype(np.int64),
        edge_kind=np.r_[np.full(n_clip_edges, CLIP_EDGE), np.full(n_trans, TRANSITION_EDGE)].astype(np.int64),
        edge_length=(e_end - e_start).astype(np.int64),
        edge_clip=e_clip.astype(np.int64), edge_start=e_start.astype(np.int64), edge_end=e_end.astype(np.int64),
        edge_to_clip=np.r_[np.full(n_clip_edges, -1), cb].astype(np.int64),
        edge_to_frame=np.r_[np.full(n_clip_edges, -1), ts + window - 1].astype(np.int64),
        edge_align=np.concatenate([np.zeros((n_clip_edges, 3)), align]),
        key_pose_edge=np.zeros(0, np.int64), key_pose_offset=np.zeros(0, np.int64),
        edge_distance=np.r_[np.zeros(n_clip_edges), dist_exact])
    _map_key_poses(graph, db)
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
        pos = lo + np.searchsorted(e_start[lo:hi], kp.row, side="right") - 1
        if lo <= pos < hi and e_start[pos] <= kp.row < e_end[pos]:
            edge[q] = order[pos]
            offset[q] = kp.row - e_start[pos]
    graph.key_pose_edge = edge
    graph.key_pose_offset = offset
    graph.lost_key_poses = [int(q) for q in np.flatnonzero(edge < 0)]
