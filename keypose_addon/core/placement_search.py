"""The path to a key pose whose natural end is closest to a target in the scene.

Among the walks that meet the search's other rules (no more unrequested
types nor key poses than the rules' optimum, ``search.find_path``; for a
timed segment a natural length as close to the requested frames as the
timed optimum's, or within ``TIMED_SLACK`` of them) we take the one whose
end, placed by the start transform and its transitions' alignments
(``core.placement``), is closest to the target, measured in frames of
full-rate warp (``placement.needed_frames``: the larger of distance / 2 cm
and turn / 2 degrees), preferring walks whose error the warp can remove
within its per-frame bound, then the lighter walk (search weight).

Candidates: a bounded k-best search over single detours.  One Dijkstra from
the start piece's node and one to the end piece's node (the rules' weights
and allowed edges) give a shortest-path tree each; the floor transform,
length and foreign key poses along every tree path are accumulated by
pointer doubling (log depth steps, vectorised over the nodes).  Every
allowed edge u -> w then makes one candidate walk, shortest to u, the edge,
shortest from w, scored all at once; walks longer than ``MAX_ROUTE_FACTOR``
times the rules' optimum plus ``MAX_ROUTE_EXTRA_S`` seconds are left out.
The rules' optimum itself (and the direct piece of a clip) are candidates
too, so without a reachable improvement the search returns that.

The prediction sees only each walk's end.  The warp also turns every step
with the body, which swings the rest of the path round (estimated as for a
straight, even path: the chord turned by half the turn and shortened by
sinc of it), and its shift goes where the feet are in the air.  So the
``RESCORED`` best candidates by the prediction (and the ``RESCORED`` least
beyond reach) are re-scored exactly: their root's floor track and planted
feet are laid out from the source rows (``root_track``, no synthesis) and
the warp's own per-segment function (``placement.bend``) runs on it.  Among
those the search takes the reachable one needing the least correction (in
bins of ``USED_BIN`` frames of full-rate warp, a path needing none first),
then the one whose feet slide least on the floor where not planted (the
foot lock holds only planted feet; the rest would show as skate).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csgraph

from . import placement as pl
from .contacts import find_legs, foot_contacts
from .graph import TRANSITION_EDGE
from .quality import CONTACT_MARGIN_M, leg_feet
from .search import _make_result, find_path, plan_sequence
from .synthesis import synthesize
from .walks import Query, dedup

MAX_ROUTE_FACTOR = 4.0
MAX_ROUTE_EXTRA_S = 3.0
TIMED_SLACK = 0.1
# candidates (the best by the prediction, the least beyond reach) whose warp is simulated
RESCORED = 6
USED_BIN = 20.0


@dataclass
class _RowData:
    """What the placement search reads per edge and per source row (global row order)."""
    air: np.ndarray          # per edge: frames with a foot in the air (shares)
    air_rows: np.ndarray     # per row: share of feet in the air (at most AIR_CAP)
    planted: np.ndarray      # per row: (feet,) planted
    floor: np.ndarray        # per row: floor pose (heading, x, y) where captured
    slide: np.ndarray        # per row: speed (m/s) of the foot joints low on the floor but not planted, summed
    low: np.ndarray          # per row: foot joints low on the floor (the skate measure's steps)


def edge_air(graph, db):
    """Per edge: the frames it plays weighted by the share of feet in the air
    (a blended frame is in the air only where neither take plants the foot),
    and the air of every source row (global frame order); cached on the graph."""
    rows = row_data(graph, db)
    return rows.air, rows.air_rows


def _slides(db, planted):
    """Per row: (summed speed of the foot joints near the floor and not planted,
    their count), as ``quality.foot_skate`` counts steps, from each clip's rows."""
    feet, _ = leg_feet(db)
    legs, _ = find_legs(db)
    leg_of = [next((i for i, lg in enumerate(legs) if j in lg.points), -1) for j in feet]
    a, b = db.floor
    slide, low_n = np.zeros(len(planted)), np.zeros(len(planted))
    if not feet:
        return slide, low_n
    off = db.clip_offsets
    for c in range(len(db.clips)):
        f = db.positions(c)[:, feet]
        h = f[..., db.up]
        low = h <= h.min(axis=0, keepdims=True) + CONTACT_MARGIN_M
        sel = low[:-1] & low[1:]
        speed = np.hypot(np.diff(f[..., a], axis=0), np.diff(f[..., b], axis=0)) * float(db.clips[c].fps)
        held = np.column_stack([planted[off[c] + 1:off[c + 1], k] if k >= 0 and k < planted.shape[1]
                                else np.zeros(len(f) - 1, dtype=bool) for k in leg_of])
        slide[off[c] + 1:off[c + 1]] = np.where(sel & ~held, speed, 0.0).sum(axis=1)
        low_n[off[c] + 1:off[c + 1]] = sel.sum(axis=1)
    return slide, low_n


def row_data(graph, db):
    """The placement search's per-edge and per-row data (``_RowData``), cached on the graph."""
    cached = getattr(graph, "_placement_rows", None)
    if cached is not None and cached[0] is db:
        return cached[1]
    fc = foot_contacts(db)
    planted = np.concatenate([fc.feet(c) for c in fc.clips]).astype(np.float64)
    air_rows = np.minimum(1.0 - planted.mean(axis=1), pl.AIR_CAP) if planted.shape[1] else np.zeros(len(planted))
    csum = np.concatenate([[0.0], np.cumsum(air_rows)])
    off = db.clip_offsets
    g0 = off[graph.edge_clip] + graph.edge_start
    air = csum[off[graph.edge_clip] + graph.edge_end] - csum[g0]
    tr = np.flatnonzero(graph.edge_kind == TRANSITION_EDGE)
    if len(tr) and planted.shape[1]:
        k = int(graph.window)
        rows_a = g0[tr, None] + np.arange(k)
        rows_b = off[graph.edge_to_clip[tr]][:, None] + graph.edge_to_frame[tr, None] - k + 1 + np.arange(k)
        both = np.maximum(planted[rows_a], planted[rows_b])
        air[tr] = np.minimum(1.0 - both.mean(axis=2), pl.AIR_CAP).sum(axis=1)
    floor = np.concatenate([pl.floor_poses(db, db.positions(c)) for c in range(len(db.clips))]) \
        if db.clips else np.zeros((0, 3))
    planted = planted.astype(bool)
    rows = _RowData(air, air_rows, planted, floor, *_slides(db, planted))
    try:
        graph._placement_rows = (db, rows)
    except AttributeError:  # pragma: no cover - slotted graph types
        pass
    return rows


def root_track(graph, db, segments, start_transform, frames=None):
    """The root's floor track of a path as played, without synthesising it:
    (floor poses (F, 3) placed by ``start_transform`` and the transitions'
    alignments, planted feet (F, feet), the mean speed of the feet sliding
    near the floor unplanted).  A transition's frames go linearly from the
    outgoing rows to the aligned incoming ones; a timed path (``frames``) is
    resampled to that many frames."""
    pieces = np.array([(sg.clip, sg.start, sg.end, sg.to_clip if sg.is_transition else sg.clip,
                        sg.to_start if sg.is_transition else sg.start, sg.is_transition) for sg in segments],
                      dtype=np.int64).reshape(-1, 6)
    align = np.array([sg.align if sg.is_transition else (0.0, 0.0, 0.0) for sg in segments],
                     dtype=np.float64).reshape(-1, 3)
    return _track(graph, db, pieces, align, start_transform, frames)


def _walk_track(graph, db, q, walk, start_transform, frames=None):
    """``root_track`` of the path that plays ``q``'s head piece, the graph edges
    ``walk`` and its tail piece, from the edge arrays (no Segment objects)."""
    E = np.asarray(walk, dtype=np.int64)
    k = int(graph.window)
    tr = graph.edge_kind[E] == TRANSITION_EDGE
    clip, start = graph.edge_clip[E], graph.edge_start[E]
    body = np.column_stack([clip, start, np.where(tr, start + k, graph.edge_end[E]),
                            np.where(tr, graph.edge_to_clip[E], clip),
                            np.where(tr, graph.edge_to_frame[E] - k + 1, start), tr]).astype(np.int64)
    ends = [np.array([[c, s0, s1, c, s0, 0]], dtype=np.int64) for c, s0, s1 in (q.head, q.tail)]
    pieces = np.concatenate([ends[0] if q.head[2] > q.head[1] else ends[0][:0], body, ends[1]])
    align = np.zeros((len(pieces), 3))
    align[pieces[:, 5] == 1] = graph.edge_align[E[tr]]
    return _track(graph, db, pieces, align, start_transform, frames)


def _track(graph, db, pieces, align, start_transform, frames):
    """``root_track`` of pieces (n, 6): clip, first row, end row, incoming clip,
    its first row, is a transition; ``align`` (n, 3) the transitions' alignments."""
    data = row_data(graph, db)
    off = db.clip_offsets
    lens = pieces[:, 2] - pieces[:, 1]
    first = np.concatenate([[0], np.cumsum(lens)[:-1]])
    local = np.arange(int(lens.sum())) - np.repeat(first, lens)
    a = np.repeat(off[pieces[:, 0]] + pieces[:, 1], lens) + local
    b = np.repeat(off[pieces[:, 3]] + pieces[:, 4], lens) + local
    t = np.where(np.repeat(pieces[:, 5] == 1, lens), (local + 1.0) / (np.repeat(lens, lens) + 1.0), 0.0)[:, None]
    # each piece plays under the transform before it; a transition's incoming rows under the one after it
    before = np.empty((len(pieces) + 1, 3))
    th, x, y = (float(v) for v in start_transform)
    before[0] = th, x, y
    for i, (ta, xa, ya) in enumerate(align):
        if pieces[i, 5]:
            c, s = math.cos(th), math.sin(th)
            th, x, y = th + ta, c * xa - s * ya + x, s * xa + c * ya + y
        before[i + 1] = th, x, y
    poses = pl.apply(np.repeat(before[:-1], lens, axis=0), data.floor[a]) * (1.0 - t) \
        + pl.apply(np.repeat(before[1:], lens, axis=0), data.floor[b]) * t
    feet = data.planted[a] | data.planted[b]
    slide = (data.slide[a].sum() + data.slide[b].sum()) / max(data.low[a].sum() + data.low[b].sum(), 1.0)
    if frames and frames != len(poses) and len(poses) > 1:
        at = np.linspace(0.0, len(poses) - 1.0, int(frames))
        poses = np.column_stack([np.interp(at, np.arange(len(poses)), poses[:, i]) for i in range(3)])
        feet = feet[np.rint(at).astype(np.int64)]
    return poses, feet, float(slide)


def simulated_warp(track, feet, end_heading, target, max_step, max_turn, margin=0):
    """What ``placement.warp_root`` will leave of the miss of ``target`` on a
    path whose root follows ``track`` (floor poses) and ``feet``: (metres
    and radians still missing after the warp, both 0 when reachable, and the
    frames of full-rate correction it applies)."""
    n = len(track) - 1
    if n < 1:
        return np.inf, np.inf, np.inf
    bounds = pl.Placement(max_step=max_step, max_turn=max_turn)
    d_turn = pl.wrap(target.heading - end_heading) if target.heading is not None else 0.0
    w = pl.step_weights(n, feet[1:], margin=margin)
    turn, shift, bent, applied, _ = pl.bend(track[0, 1:], np.diff(track[:, 1:], axis=0), 0.0, w, d_turn,
                                            target.position, bounds)
    left = float(np.linalg.norm(np.asarray(target.position) - bent[-1])) if target.position is not None else 0.0
    used = pl.needed_frames(float(np.linalg.norm(shift.sum(axis=0))), applied, max_step, max_turn)
    return left, abs(float(d_turn) - applied), float(used)


def _capacity(frames, air_frames, goal=None):
    """Estimated full-rate frames of warp a walk of ``frames`` (``air_frames``
    of them with a foot in the air) holds, after retiming to ``goal``."""
    frames = np.asarray(frames, dtype=np.float64)
    air = np.asarray(air_frames, dtype=np.float64)
    if goal:
        air = air * goal / np.maximum(frames, 1.0)
        frames = np.full_like(frames, float(goal))
    steps = np.maximum(frames - 1.0, 0.0)
    peak = pl.AIR_FLOOR + pl.AIR_CAP
    return np.maximum((steps * pl.AIR_FLOOR + air) / peak - pl.RAMP_FRAMES, 0.0)


def _tree(n, root, pred, per_node, forward):
    """Sums along shortest-path tree paths by pointer doubling.  ``pred``: the
    tree's next node toward ``root`` (-1 unreached), ``per_node`` (n, 4 + m):
    each node's link (floor transform (3,), additive values); forward trees
    compose root->node, backward trees node->root."""
    acc = per_node.copy()
    anc = np.where(pred >= 0, pred, -1)
    anc[root] = -1
    while np.any(anc >= 0):
        m = np.flatnonzero(anc >= 0)
        up = anc[m]
        new = acc.copy()
        if forward:
            new[m, :3] = pl.compose(acc[up, :3], acc[m, :3])
        else:
            new[m, :3] = pl.compose(acc[m, :3], acc[up, :3])
        new[m, 3:] = acc[m, 3:] + acc[up, 3:]
        acc = new
        anc[m] = anc[up]
    return acc


def _tree_values(graph, q, keep, keys, root, pred, forward, air):
    n = graph.n_nodes
    node = np.arange(n)
    reached = (pred >= 0)
    src_nodes = np.where(reached, np.where(forward, pred, node), -1)
    dst_nodes = np.where(reached, np.where(forward, node, pred), -1)
    vals = np.zeros((n, 7))
    ids = np.full(n, -1, dtype=np.int64)
    if reached.any():
        pair = src_nodes[reached].astype(np.int64) * n + dst_nodes[reached]
        e = keep[np.searchsorted(keys, pair)]
        ids[reached] = e
        vals[reached, :3] = graph.edge_align[e]
        vals[reached, 3] = graph.edge_length[e]
        vals[reached, 4] = q.count[e]
        vals[reached, 5] = q.weight[e]
        vals[reached, 6] = air[e]
    return _tree(n, root, pred, vals, forward), ids


def _tree_path(ids, pred, root, node, graph, forward):
    """Edges of the tree path between ``root`` and ``node``, in play order."""
    out = []
    v = node
    while v != root:
        e = int(ids[v])
        out.append(e)
        v = int(graph.edge_src[e]) if forward else int(graph.edge_dst[e])
    return out[::-1] if forward else out


def placed_path(graph, db, start, end, target, *, start_transform=None, avoid_unspecified=True, frames=None,
                transition_cost=None, max_step=pl.MAX_STEP_M, max_turn=np.radians(pl.MAX_TURN_DEG)):
    """``find_path`` whose walk ends closest to ``target`` (core.placement.Target)
    once placed by ``start_transform`` (floor transform, default identity).
    Returns (PathResult, info dict: candidates, predicted error)."""
    # Over 80 lines: one vectorised scoring of all detour candidates, with the rules' filters beside it.
    base = find_path(graph, db, start, end, avoid_unspecified=avoid_unspecified, frames=frames,
                     transition_cost=transition_cost)
    if target is None or target.empty:
        return base, {"candidates": 1}
    T0 = pl.IDENTITY if start_transform is None else np.asarray(start_transform, dtype=np.float64)
    end_src = pl.key_pose_floor_pose(db, base.end)
    goal = base.target_frames

    air, air_rows = edge_air(graph, db)
    off = db.clip_offsets

    def rows_air(piece):
        c, r0, r1 = piece
        return float(air_rows[off[c] + r0:off[c] + r1].sum())

    start_xy = pl.apply(T0, pl.key_pose_floor_pose(db, base.start))[1:]

    def score(G, length, air_frames):
        """(frames of warp needed, how far beyond reach: > 0 unreachable); the shift's
        capacity counts the frames with a foot in the air, the turn's every frame."""
        end = pl.apply(pl.compose(T0, G), end_src)
        steps = np.maximum((goal if goal else np.asarray(length, dtype=np.float64)) - 1.0, 0.0)
        cap_turn = np.maximum(steps - pl.RAMP_FRAMES, 0.0)
        _, a = pl.end_error(end, target)
        turned = np.clip(a, -cap_turn * max_turn, cap_turn * max_turn)
        # the warp turns every step with the body: on a straight, even path the end swings
        # to start + R(turn / 2) sinc(turn / 2) (end - start)
        chord = np.zeros(end.shape)
        chord[..., 1:] = end[..., 1:] - start_xy
        swung = end.copy()
        swung[..., 1:] = start_xy + np.sinc(turned / (2.0 * np.pi))[..., None] * pl.apply(
            np.stack([turned / 2.0, np.zeros_like(turned), np.zeros_like(turned)], axis=-1), chord)[..., 1:]
        d, _ = pl.end_error(swung, target)
        over = np.maximum(d / max_step - _capacity(length, air_frames, goal), np.abs(a) / max_turn - cap_turn)
        return pl.needed_frames(d, a, max_step, max_turn), over

    base_G = np.zeros(3)
    base_air = 0.0
    for sg in base.segments:
        if sg.kind == "transition":
            base_G = pl.compose(base_G, np.asarray(sg.align))
            base_air += float(air[sg.edge])
        else:
            base_air += rows_air((sg.clip, sg.start, sg.end))
    base_need, base_over = score(base_G, base.frames, base_air)
    info = {"candidates": 1, "predicted_need_frames": float(base_need), "beyond_reach_frames": float(base_over)}
    if base.frames <= 1:
        return base, info
    q = Query(graph, db, base.start, base.end, bool(avoid_unspecified), base.info["transition_cost"])
    if not q.walkable:
        return base, info
    if q.avoid:
        q.restrict(set(base.unspecified_types))
    mat, keys, keep = dedup(graph, q.weight, q.allowed)
    _, pred_f = csgraph.dijkstra(mat, directed=True, indices=q.src, return_predecessors=True)
    _, pred_b = csgraph.dijkstra(mat.T.tocsr(), directed=True, indices=q.dst, return_predecessors=True)
    fwd, ids_f = _tree_values(graph, q, keep, keys, q.src, pred_f, True, air)
    bwd, ids_b = _tree_values(graph, q, keep, keys, q.dst, pred_b, False, air)
    reach_f = (pred_f >= 0) | (np.arange(graph.n_nodes) == q.src)
    reach_b = (pred_b >= 0) | (np.arange(graph.n_nodes) == q.dst)
    e = np.flatnonzero(q.allowed)
    u, w = graph.edge_src[e], graph.edge_dst[e]
    ok = reach_f[u] & reach_b[w]
    e, u, w = e[ok], u[ok], w[ok]
    G = pl.compose(pl.compose(fwd[u, :3], graph.edge_align[e]), bwd[w, :3])
    ends = q.ends_length()
    length = fwd[u, 3] + graph.edge_length[e] + bwd[w, 3] + ends
    count = fwd[u, 4] + q.count[e] + bwd[w, 4] + q.head_count + q.tail_count
    weight = fwd[u, 5] + q.weight[e] + bwd[w, 5]
    air_frames = fwd[u, 6] + air[e] + bwd[w, 6] + rows_air(q.head) + rows_air(q.tail)
    limit = MAX_ROUTE_FACTOR * base.frames + MAX_ROUTE_EXTRA_S * float(db.clips[0].fps)
    keep_c = (count <= base.unspecified_key_poses + 0.5) & (length <= limit)
    if goal:
        slack = max(abs(base.frames - goal), TIMED_SLACK * goal)
        keep_c &= np.abs(length - goal) <= slack
    e, u, w, G, length, weight, air_frames = (x[keep_c] for x in (e, u, w, G, length, weight, air_frames))
    info["candidates"] = int(len(e)) + 1
    if not len(e):
        return base, info
    need, over = score(G, length, air_frames)
    # The prediction above ignores how the warp's turn swings the rest of the path round
    # and where exactly the feet are planted: the best few by it are re-scored on their
    # root tracks (placement.bend, as the warp will run).
    pick = np.unique(np.concatenate([np.argsort(need, kind="stable")[:RESCORED],
                                     np.argsort(over, kind="stable")[:RESCORED]]))

    def walk_of(i):
        return (_tree_path(ids_f, pred_f, q.src, int(u[i]), graph, True) + [int(e[i])]
                + _tree_path(ids_b, pred_b, q.dst, int(w[i]), graph, False))

    def simulated(track_feet_slide):
        track, feet, slide = track_feet_slide
        left, turn_left, used = simulated_warp(track, feet, track[-1, 0], target, max_step, max_turn,
                                               pl.air_margin(db))
        missing = max(left / max_step, turn_left / max_turn)
        if missing > 1e-6:
            return (True, np.floor(missing / USED_BIN), slide)
        return (False, -1.0 if used < 0.5 else np.floor(used / USED_BIN), slide)

    # reachable first, then the least correction (none at all first; then in bins of
    # USED_BIN frames: a few frames of warp matter less than the feet), then the path whose
    # feet slide least; ties keep the rules' own path
    best_key, best = simulated(root_track(graph, db, base.segments, T0, goal)), None
    for i in pick:
        key = simulated(_walk_track(graph, db, q, walk_of(int(i)), T0, goal))
        if key < best_key:
            best_key, best = key, int(i)
    info.update(simulated=int(len(pick)) + 1, simulated_unreachable=bool(best_key[0]))
    if best is None:
        return base, info
    res = _make_result(graph, db, q, walk_of(best), False, base.target_frames)
    info.update(predicted_need_frames=float(need[best]), beyond_reach_frames=float(over[best]))
    res.info["placement_search"] = info
    return res, info


def placed_sequence(graph, db, key_poses, placement, *, avoid_unspecified=True, frames=None,
                    transition_cost=None):
    """``plan_sequence`` with a core.placement.Placement: each targeted segment
    searched by ``placed_path``; the next segment starts where this one is
    predicted to end once warped (on the target, as far as the bound reaches)."""
    seq = list(key_poses)
    n_seg = len(seq) - 1
    per = frames if isinstance(frames, (list, tuple)) else [frames] * max(n_seg, 0)
    if n_seg < 1 or len(per) != n_seg:
        return plan_sequence(graph, db, seq, avoid_unspecified=avoid_unspecified, frames=frames,
                             transition_cost=transition_cost)
    T = np.asarray(placement.start, dtype=np.float64)
    paths = []
    for i in range(n_seg):
        target = placement.target(i)
        res, _ = placed_path(graph, db, seq[i], seq[i + 1], target, start_transform=T,
                             avoid_unspecified=avoid_unspecified, frames=per[i], transition_cost=transition_cost,
                             max_step=placement.max_step, max_turn=placement.max_turn)
        G = np.zeros(3)
        for sg in res.segments:
            if sg.kind == "transition":
                G = pl.compose(G, np.asarray(sg.align))
        T = pl.compose(T, G)
        if target is not None:
            end_src = pl.key_pose_floor_pose(db, res.end)
            T = pl.compose(_predicted_correction(pl.apply(T, end_src), target, res.output_frames - 1,
                                                 placement), T)
        paths.append(res)
    return paths


def _predicted_correction(end_pose, target, steps, placement):
    """Floor transform that moves ``end_pose`` towards ``target`` as far as the warp's bound allows."""
    cap = pl.capacity(steps)
    d, a = pl.end_error(end_pose, target)
    a = float(np.clip(a, -cap * placement.max_turn, cap * placement.max_turn))
    goal = np.array(end_pose[1:], dtype=np.float64)
    if target.position is not None:
        miss = np.asarray(target.position) - goal
        dist = float(np.linalg.norm(miss))
        goal = goal + miss * (min(1.0, cap * placement.max_step / dist) if dist > 0 else 0.0)
    return pl.transform_to(end_pose, np.array([end_pose[0] + a, *goal]))


def placed_motion(db, graph, key_poses, placement, *, frames=None, avoid_unspecified=True, transition_cost=None,
                  blend=None, blend_mode=None, foot_lock=True, timings=None):
    """Search and synthesise with a placement: the one path of the generator
    and of the viewport preview (which plays it without foot locking: the
    lock keeps the key poses and moves the pelvis only vertically).
    ``timings`` (dict): gets the seconds of "search" and "synthesis".  Returns (paths, motion)."""
    timings = {} if timings is None else timings
    t = time.perf_counter()
    seq = [int(k) for k in key_poses]
    placement.start_pose = pl.apply(placement.start, pl.key_pose_floor_pose(db, seq[0])) if seq else None
    paths = placed_sequence(graph, db, seq, placement, avoid_unspecified=avoid_unspecified, frames=frames,
                            transition_cost=transition_cost)
    timings["search"] = time.perf_counter() - t
    t = time.perf_counter()
    motion = synthesize(db, graph, paths, blend=blend, blend_mode=blend_mode, foot_lock=foot_lock,
                        placement=placement)
    timings["synthesis"] = time.perf_counter() - t
    return paths, motion
