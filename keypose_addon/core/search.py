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

``transition_cost`` (COST, frames, default 2/3 s in frames of the clips'
rate, ``DEFAULT_TRANSITION_COST`` = 20 at 30 fps; 0 is the paper's shortest time): every transition counts as that many extra
frames, so the search prefers longer runs of original motion to chains of
short blends (fewer frames that are mixtures of two takes) at the price of a
longer motion.  The default is measured on the fight set's 56 type pairs
(``tools/bench_quality.py``): 20 frames puts 34% of the frames inside
blends (56% at 0) for motions 9% longer than the shortest (67.3 frames
against 61.5).  Reported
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

import numpy as np

from .graph import CLIP_EDGE
from .paths import PathError, PathResult, Segment
from .timebase import DEFAULT_TRANSITION_COST_S, transition_cost_frames
from .walks import EdgeIndex, Query, best_walk, edge_index, timed_walk, walk_stats

# frames each transition counts in the search by default at 30 fps (see the
# module docstring); at other rates the same time, timebase.DEFAULT_TRANSITION_COST_S
DEFAULT_TRANSITION_COST = 20.0


def default_transition_cost(db) -> float:
    """The default transition cost in frames of ``db``'s rate (2/3 s)."""
    return transition_cost_frames(DEFAULT_TRANSITION_COST_S, float(db.clips[0].fps))

__all__ = ["PathError", "PathResult", "Segment", "find_path", "plan_sequence"]


def _resolve(db, key, what="key pose") -> int:
    n = len(db.key_poses)
    if isinstance(key, str):
        try:
            return db.key_pose_index(key)
        except KeyError:
            known = ", ".join(sorted({kp.label or kp.type for kp in db.key_poses})[:12])
            raise PathError(f"unknown {what} {key!r}; mark it on the timeline first "
                            f"(known key poses: {known}{', ...' if n > 12 else ''})") from None
    try:
        i = int(key)
    except (TypeError, ValueError):
        raise PathError(f"{what} must be a key-pose index or name, not {key!r}") from None
    if i != key and not isinstance(key, (np.integer,)):
        raise PathError(f"{what} must be a key-pose index or name, not {key!r}")
    try:
        return db.key_pose_index(i)
    except IndexError:
        raise PathError(f"unknown {what}: index {i} is out of range (the database has {n} key poses"
                        f"{'' if n else '; mark key poses with timeline markers first'})") from None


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
                                        abs(db.key_poses[i].row - kp.row)))
        hints.append(f"e.g. {db.key_poses[best].label or db.key_poses[best].type!r}, same type")
    idx = edge_index(graph, db)
    if role == "end" and idx.next_node(kp.clip, kp.row) is not None:
        hints.append("it can only start a motion: no transition reaches the frames before it")
    elif role == "start" and idx.prev_node(kp.clip, kp.row) is not None:
        hints.append("it can only end a motion: no transition leaves the frames after it")
    hint = f" ({'; '.join(hints)})" if hints else ""
    structural = _structural_reason(graph, db, kp)
    if structural:
        raise PathError(f"key pose {label!r} is not on the graph: {structural}; a higher threshold cannot "
                        f"help{hint}")
    raise PathError(f"key pose {label!r} is not on the graph after pruning; raise the threshold "
                    f"or pick another{hint}")


def _structural_reason(graph, db, kp):
    """Why no threshold can bring key pose ``kp`` onto the graph, if that is
    the case: none of its clip is on the graph and the clip is too short
    for a transition window in and out."""
    if np.any(np.asarray(graph.node_clip) == kp.clip):
        return ""        # part of its clip is on the graph: a threshold may bring the rest
    clip = db.clips[kp.clip]
    window = int(graph.window)
    if clip.n_frames < 2 * window:
        return (f"its clip {clip.name!r} has {clip.n_frames} frames, too few for transitions of {window} "
                f"frames in and out (lower the window or lengthen the clip)")
    return ""


def _segments_for(graph, q: Query, walk_edges, direct):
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


def _passed(idx: EdgeIndex, segments):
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


def _make_result(graph, db, q: Query, walk_edges, direct, target):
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
              transition_cost: float = None) -> PathResult:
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
    cost = checked_transition_cost(default_transition_cost(db) if transition_cost is None else transition_cost)
    q = Query(graph, db, a, b, bool(avoid_unspecified), cost)
    walk, allowed_types = best_walk(q)
    ends = q.ends_length()
    candidates = []   # (kind, edges, frames, unspecified key poses, unspecified types, weighted frames)
    if walk is not None:
        candidates.append(("walk",) + walk_stats(q, walk))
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
            edges, wl = timed_walk(q, target - ends, walk, candidates[0][2] - ends)
            candidates[0] = ("walk",) + walk_stats(q, edges)
        best = min(candidates, key=lambda c: score(c, target))
    kind, edges = best[0], best[1]
    return _make_result(graph, db, q, edges if kind == "walk" else [], kind == "direct", target)


def plan_sequence(graph, db, key_poses, *, avoid_unspecified=True, frames=None,
                  transition_cost: float = None) -> list:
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
