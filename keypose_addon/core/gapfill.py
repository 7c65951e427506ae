"""Continue from any pose, end at any pose: motion-graph in-betweening.

A request gives the frames up to a start pose that need not be in the graph
(the armature's pose at the playhead, a frame of any clip) and an end: a key
pose of the database, or a target pose of its own (a frame of any action).
The answer is a Motion of the frames after the start pose up to and
including the end pose; ``frames=N`` asks for exactly N frames between the
two (the motion then has N + 1 frames).

Entries.  The last ``window`` frames before the start are compared, as one
point cloud, with every window of every clip (the windowed posture distance
of Kovar et al., ``core.windowed``: matrix products in column blocks).  The
local minima of that row are the candidate entries: a window ending at row
f of clip c means "play on from row f+1", aligned onto the start by the
window's 2D transform (``windowed.window_alignment``).

Exits.  For a key-pose end the exit is the key pose's own row (the motion
ends exactly on it, wherever it is on the floor).  For a target pose, every
row of every clip is scored by the windowed distance of the target (and the
frames after it, when given) to the rows from there on: the motion leaves
the graph at a row that looks like the target.

Search.  From the first graph node after an entry, ``walks.length_table``
gives the cheapest walk to every node for every played length (cost: key
poses of other types than the end's, when avoiding them, then the number of
transitions).  A walk to node v followed by t rows of v's clip ends on an
exit row; with ``frames=N`` the lengths must add up to N + 1 rows, without
it a small cost per frame picks the length.  The best few (entry, walk,
exit) candidates are played and, for a target pose, re-scored by how far
the played motion ends from the target on the floor.  A target pose with
``frames=N`` instead ranks the walks, and every run of exactly N + 1 rows of
any clip (no transition), by how the fill will look once its ends are
corrected (``core.gapfill_shape``): the best one that does not pop is played.

Blending.  The played rows are offset so that they start on the start pose
and end on the end pose (joint rotations, local translations, the root's
world transform).  To a target pose both differences are spread linearly
over the whole gap (the fill is the straight blend of the two poses plus
the played rows' own detail around their straight line); to a key pose,
reached as played, the start difference is faded out with a smoothstep over
the transition window.  Last, the fill moves off the start pose the way
the frames before it were moving (``gapfill_frames.carry_velocity``: their
last step and half its change; the difference from the fill's first step
decays to zero over ``CARRY_S``), unless that would step further than the
source ever does: a straight blend or a mean of candidates otherwise stops
a flying fist dead at the start.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from .alignment import apply_floor_transform, pairwise_posture_distance, posture_distance
from .database import forward_kinematics
from .gapfill_frames import (BLOCK, PoseFrames, _end_row, _fade, _interpolated, _placed_onto, _play,  # noqa: F401
                             _pose_run, _root_local_cloud, _row, carry_velocity, clip_pose, smoothstep,
                             window_row)
from .gapfill_consensus import CONSENSUS
from .gapfill_consensus import consensus as mixed_consensus
from .gapfill_shape import contiguous_candidates, played_positions, walk_scores
from .graph import TRANSITION_EDGE
from .quality import frame_jumps, motion_quality, source_stats
from .paths import PathError, Segment
from .search import _resolve, checked_transition_cost, edge_segments, merge_segments, whole_frames
from .walks import MAX_TIMING_CELLS, UNREACHED, exit_tails, length_table, walk_back
from .walks import edge_index as _index
from .walks import unspecified_mask as _unspecified_mask
from .synthesis import Motion, _blend, _continuous, _Frames, _Placement, _retime, _Rig, blend_weights
from .windowed import window_alignment

# entries tried per request, candidates played per request
ENTRIES = 6
CANDIDATES = 32
# natural length: cost of one frame, in m^2 per weighted point (30 frames ~ 7.7 cm RMS of pose mismatch)
FRAME_COST = 2e-4
# placement re-score: m^2 per weighted point per m^2 of root distance from the target on the floor
PLACEMENT_COST = 0.05
# and per radian^2 of the root's turn from the target
TURN_COST = 0.005
# frames of context compared for an entry (at least the graph's window)
ENTRY_WINDOW = 0
# detail re-score: m^2 per weighted point per m^2 of mean joint deviation from the straight blend
DETAIL_COST = 1.0
DETAIL_CANDIDATES = 4
# exact-length fills to a target: candidates realised, best score first, until one does not pop
SHAPED_TRIES = 8
# shares of the played motion tried, largest first, when a fill would pop (the rest: the straight blend)
SHARES = (0.75, 0.5, 0.25, 0.0)
# the start pose's own velocity is carried into the fill, the difference decaying over this long
# (fight set, leave one clip out, L2P gain over interpolation at 5 / 15 / 30 / 45 frames: see README)
CARRY_S = 0.4
# and its acceleration, this share of the last change of step (1.0: 49 / 31 / 18 / 13%, 0: 44 / 28 / 17 / 12%)
CARRY_ACCELERATION = 0.5
# ends fitting better than this (m^2 per weighted point, ~30 um RMS) are the gap's own take
EXACT_FIT = 1e-9
# the foreign key-pose count weighs more than any exit distance (lexicographic)
FOREIGN = 1e6
# the transition count sits below this in the walk cost (foreign count above it)
_TRANSITION_UNIT = 1024


def _local_minima(cost, radius: int) -> np.ndarray:
    """Rows where ``cost`` is finite and the smallest within +-radius."""
    filled = np.where(np.isfinite(cost), cost, np.finfo(np.float64).max)
    low = ndimage.minimum_filter1d(filled, size=2 * radius + 1, mode="nearest")
    return np.flatnonzero(np.isfinite(cost) & (cost <= low))


@dataclass
class _Entry:
    clip: int
    row: int              # last row of the matched window: play from row + 1
    cost: float
    place: _Placement
    src: int | None       # first graph node after the row, or None
    head: int             # rows played before that node


@dataclass
class _Candidate:
    score: float
    entry: _Entry
    walk: list            # graph edges
    tail: tuple           # (clip, first row, end row) played after the walk
    foreign: int
    transitions: int


def _entries(db, graph, idx, start_pos, window, count):
    """The ``count`` best entries for the context clouds ``start_pos``."""
    row = window_row(db, start_pos[-window:], window)
    offsets = db.clip_offsets
    clip_of = np.searchsorted(offsets, np.arange(len(row)), side="right") - 1
    last = np.arange(len(row)) - offsets[clip_of] + window - 1          # last row of each window
    row[last + 1 >= offsets[clip_of + 1] - offsets[clip_of]] = np.inf   # nothing to play after it
    cand = _local_minima(row, int(graph.window))
    cand = cand[np.argsort(row[cand], kind="stable")][:count]
    if len(cand) == 0:
        raise PathError("no clip has a window to continue from: the database clips are shorter than the window")
    out = []
    for g in cand:
        c, s = int(clip_of[g]), int(g - offsets[clip_of[g]])
        _, th, x0, z0 = window_alignment(start_pos[-window:], db.positions(c), [0], [s], db.joint_weights,
                                         window, up=db.up)
        f = s + window - 1
        nxt = idx.next_node(c, f)
        out.append(_Entry(c, f, float(row[g]), _Placement.from_align(db.up, float(th[0]), float(x0[0]),
                                                                     float(z0[0])),
                          None if nxt is None else nxt[0], 0 if nxt is None else nxt[1] - f - 1))
    return out


def _walk_candidates(db, graph, e: _Entry, key, exit_cost, total, frame_cost, tail_best, keep):
    """Best (score, L, v, t) states of one entry's length table."""
    offsets = db.clip_offsets
    lengths = np.asarray([c.n_frames for c in db.clips], dtype=np.int64)
    reach = key < UNREACHED
    cnt = np.where(reach, key // (graph.n_edges + 1), 0)
    foreign, n_tr = cnt // _TRANSITION_UNIT, cnt % _TRANSITION_UNIT
    L = np.arange(key.shape[0])[:, None]
    if total is not None:
        t = total - e.head - L                                      # (nL, 1)
        g = graph.node_frame[None, :] + t - 1
        ok = reach & (t >= 1) & (g < lengths[graph.node_clip][None, :])
        glob = offsets[graph.node_clip][None, :] + np.where(ok, g, 0)
        exit_v = np.where(ok, exit_cost[glob], np.inf)
        tt = np.broadcast_to(t, key.shape)
    else:
        exit_v = np.where(reach, tail_best[0][None, :], np.inf) + frame_cost * (e.head + L)
        tt = np.broadcast_to(tail_best[1][None, :], key.shape)
    score = exit_v + e.cost + FOREIGN * foreign + 1e-6 * n_tr
    flat = np.flatnonzero(np.isfinite(score.ravel()))
    if len(flat) == 0:
        return []
    pick = flat[np.argsort(score.ravel()[flat], kind="stable")[:keep]]
    out = []
    for p in pick:
        li, v = divmod(int(p), graph.n_nodes)
        out.append((float(score.ravel()[p]), li, v, int(tt[li, v]), int(foreign[li, v]), int(n_tr[li, v])))
    return out


def _segments(graph, e: _Entry, walk, tail):
    if e.src is None:
        return [Segment("clip", e.clip, e.row + 1, tail[2])]
    segs = []
    if e.head > 0:
        segs.append(Segment("clip", e.clip, e.row + 1, e.row + 1 + e.head))
    segs += edge_segments(graph, walk)
    segs.append(Segment("clip", tail[0], tail[1], tail[2]))
    return merge_segments(segs)


def fill_gap(db, graph, start: PoseFrames, end, *, frames=None, avoid_unspecified=True,
             transition_cost: float = 0.0, entries: int = ENTRIES, candidates: int = CANDIDATES,
             max_frames: int | None = None, place_end: bool = True, consensus: int = CONSENSUS) -> Motion:
    """Motion from the last frame of ``start`` to ``end`` (a key-pose index or
    label, or PoseFrames whose first frame is the target pose), through the
    motion graph.  ``frames``: exactly that many frames between the two poses
    (the result has frames + 1: the in-betweens, then the end pose); None
    picks the length.  ``avoid_unspecified``: for a key-pose end, walks that
    play key poses of other types cost more (as in ``search.find_path``);
    ``transition_cost``: extra frames per transition when the length is free.
    ``place_end``: for an end pose, True reaches it where it stands (filling a
    gap of one animation); False reaches the posture wherever the motion
    arrives on the floor (a pose of another take: rotated about the vertical
    and moved on the floor onto the played last row).  ``consensus``: a gap
    of exact length to a target reached where it stands is filled with the
    agreed motion of that many of the best candidates
    (``core.gapfill_consensus``); 1 plays the single best one.
    Raises PathError with a user-facing message."""
    # Over 80 lines: entry search, timed walk, exit and placement share one set of candidate
    # arrays and the rig; split further, each part would take and return most of them.
    if not isinstance(start, PoseFrames):
        raise PathError("the start must be a pose (frames up to the start pose)")
    J = db.skeleton.n_joints
    if start.rotations.shape[1] != J:
        raise PathError(f"the start pose has {start.rotations.shape[1]} joints, the database skeleton {J}")
    target = None
    end_kp = None
    if isinstance(end, PoseFrames):
        if end.rotations.shape[1] != J:
            raise PathError(f"the end pose has {end.rotations.shape[1]} joints, the database skeleton {J}")
        target = end
    else:
        end_kp = _resolve(db, end, "end key pose")
        if len(graph.key_pose_edge) != len(db.key_poses):
            raise PathError("the motion graph was built for different key poses; rebuild the graph")
    total = None if frames is None else whole_frames(frames, 1, "the frames between the two poses") + 1
    cost_tr = checked_transition_cost(transition_cost)
    if graph.n_nodes == 0:
        raise PathError("the motion graph is empty; rebuild it with a higher threshold")

    k = int(graph.window)
    rig = _Rig(db)
    idx = _index(graph, db)
    offsets = db.clip_offsets
    start_run = _pose_run(rig, start)
    start_pos = forward_kinematics(db.skeleton, start.rotations, start.translations)
    w_in = min(max(k, int(ENTRY_WINDOW)), len(start))
    ents = _entries(db, graph, idx, start_pos, w_in, int(entries))

    # exits: cost of leaving at each global row
    if target is None:
        kp = db.key_poses[end_kp]
        exit_cost = np.full(int(offsets[-1]), np.inf)
        exit_cost[offsets[kp.clip] + kp.row] = 0.0
        types = {kp.type}
    else:
        w_out = min(k, len(target))
        tpos = forward_kinematics(db.skeleton, target.rotations[:w_out], target.translations[:w_out])
        exit_cost = window_row(db, tpos, w_out)
        types = set()
    # walk cost per edge: foreign key poses (avoiding), then transitions
    is_tr = graph.edge_kind == TRANSITION_EDGE
    foreign = np.zeros(graph.n_edges, dtype=np.int64)
    if avoid_unspecified and types and idx.n_kp:
        mask = _unspecified_mask(idx, types)
        foreign = np.rint(idx.incidence @ mask[: idx.incidence.shape[1]]).astype(np.int64)
    count = foreign * _TRANSITION_UNIT + is_tr.astype(np.int64)
    allowed = np.ones(graph.n_edges, dtype=bool)
    fc = FRAME_COST
    n_max = int(max_frames) if max_frames else int(8 * float(db.clips[0].fps))

    def search(total):
        lmax = total - 1 if total is not None else n_max
        lmax = max(0, min(lmax, MAX_TIMING_CELLS // max(graph.n_nodes, 1) - 1))
        tail_best = exit_tails(db, graph, exit_cost, fc) if total is None else None
        cands = []
        for e in ents:
            if e.src is None:        # no graph after this entry: its clip plays on
                c, n_c = e.clip, db.clips[e.clip].n_frames
                rows = np.arange(e.row + 1, n_c) if total is None else np.arange(e.row + total, n_c)[:1]
                sc = exit_cost[offsets[c] + rows] + e.cost + (fc * (rows - e.row) if total is None else 0.0)
                for i in np.argsort(sc, kind="stable")[: int(candidates)]:
                    if np.isfinite(sc[i]):
                        cands.append(_Candidate(float(sc[i]), e, [], (c, e.row + 1, int(rows[i]) + 1), 0, 0))
                continue
            key = length_table(graph, e.src, count, allowed, max(0, lmax - e.head))
            for sc, L, v, t, nf, ntr in _walk_candidates(db, graph, e, key, exit_cost, total, fc, tail_best,
                                                          int(candidates)):
                sc += fc * cost_tr * ntr if total is None else 0.0
                c, r = int(graph.node_clip[v]), int(graph.node_frame[v])
                cands.append(_Candidate(sc, e, walk_back(graph, key, L, v), (c, r, r + t), nf, ntr))
        cands.sort(key=lambda c: c.score)
        return cands[: int(candidates)]

    cands = search(total)
    # a gap of exact length to a target: every run of that many rows of any clip is a candidate too,
    # and all are ranked by how the fill will look once its ends are corrected (core.gapfill_shape)
    shaped = target is not None and total is not None
    runs = set()          # ids of the contiguous runs: already scored as they will look
    cd_fit = {}           # and how well their ends fit (the score without the detail)
    if shaped:
        tpos0 = forward_kinematics(db.skeleton, target.rotations[:1], target.translations[:1])[0]
        for sc, fit, c, r, ent, th, x0, z0 in contiguous_candidates(db, start_pos[-w_in:], tpos0, total,
                                                                    int(candidates), same=place_end):
            ent_c = _Entry(c, r, ent, _Placement.from_align(db.up, th, x0, z0), None, 0)
            cands.append(_Candidate(sc, ent_c, [], (c, r + 1, r + 1 + total), 0, 0))
            runs.add(id(cands[-1]))
            cd_fit[id(cands[-1])] = fit
    retime = False
    if not cands and total is not None:
        # no walk of exactly that length: the best free-length one, time-warped
        cands, retime, shaped = search(None), True, False
    if not cands:
        to = (db.key_poses[end_kp].label or db.key_poses[end_kp].type) if target is None else "the end pose"
        raise PathError(f"the motion graph has no way from the start pose to {to}; "
                        f"raise the threshold or pick another end")

    # for a target pose, re-score by where the candidates end on the floor
    end_run = _pose_run(rig, target) if target is not None else None
    cd_score = {id(cd): cd.score for cd in cands}
    if end_run is not None and place_end and len(cands) > 1 and not shaped:
        a, b = db.floor
        for cd in cands:
            row = _end_row(rig, db, _segments(graph, cd.entry, cd.walk, cd.tail), cd.entry.place)
            d = end_run.root_pos[0] - row.root_pos[0]
            turn = (Rotation.from_quat(end_run.root_rot[0]) * Rotation.from_quat(row.root_rot[0]).inv()).magnitude()
            cd_score[id(cd)] += PLACEMENT_COST * float(d[a] ** 2 + d[b] ** 2) + TURN_COST * float(turn) ** 2
    if shaped:
        for cd in cands:
            if id(cd) not in runs:       # a graph walk: score it as it will play
                e = cd.entry
                placed = played_positions(db, k, [Segment("clip", e.clip, e.row - w_in + 1, e.row + 1)] +
                                          _segments(graph, e, cd.walk, cd.tail), e.place)
                sc, fit = walk_scores(db, start_pos[-w_in:], tpos0, placed[None], same=place_end)
                cd_score[id(cd)], cd_fit[id(cd)] = float(sc[0]), float(fit[0])
    ranked = sorted(cands, key=lambda cd: cd_score[id(cd)])
    cand = ranked[0]
    start_row = _row(start_run, len(start) - 1)
    end_row = _row(end_run, 0) if end_run is not None else None

    body = np.ones(J, dtype=bool)
    body[rig.ancestors] = False        # written at rest: where the take was shot, not the pose
    # the largest step of the source: the graph's clips and the frames given before the start
    src_max = source_stats(db)["source_jump_max_m"]
    if len(start_pos) > 1:
        src_max = max(src_max, float(frame_jumps(start_pos[:, body]).max()))

    def steps_over(cloud):
        """Whether a fill (joint positions) steps further somewhere than the
        source ever does, the step from the start pose into it included."""
        return frame_jumps(np.concatenate([start_pos[-1:, body], cloud[:, body]])).max() > src_max

    def realise(cd):
        """Play a candidate and blend it onto the start (and end) pose."""
        segs = _segments(graph, cd.entry, cd.walk, cd.tail)
        run, mask, _ = _play(rig, db, graph, segs, cd.entry.place)
        end_at = end_row
        if end_row is not None and not place_end:
            end_at = _placed_onto(rig, db, end_row, _row(run, len(run) - 1))
        natural = len(run)
        if retime and natural != total:
            run, times = _retime(run, total)
            lo = np.minimum(np.floor(times).astype(int), natural - 1)
            mask = mask[lo] | mask[np.minimum(lo + 1, natural - 1)]
        e = cd.entry
        entry_row = e.place.apply(rig.clip_frames(e.clip, e.row, e.row + 1))
        return (segs, natural) + _fade(run, mask, entry_row, start_row, end_at, k) + (end_at,)

    agreed = None
    if shaped and place_end and int(consensus) > 1:
        # a take of the database that holds the gap itself (its ends fit to
        # the micrometre) is the answer: nothing to guess, nothing to average
        exact = [cd for cd in ranked if cd_fit.get(id(cd), np.inf) < EXACT_FIT]
        pool = exact[:1] or ranked[:int(consensus)]
        got = [realise(cd) for cd in pool]
        segs, natural, _, blend_mask, end_row = got[0]
        cand = pool[0]                   # the report's segments: the best-scored candidate's
        lin = _interpolated(start_row, end_row, len(got[0][2]))
        run, agreed = mixed_consensus([g[2] for g in got], np.stack([_root_local_cloud(rig, g[2]) for g in got]),
                                      lin, _root_local_cloud(rig, lin), [cd_fit.get(id(cd), np.inf) for cd in pool])
        pops = steps_over(_root_local_cloud(rig, run))
    elif shaped:
        # the best-scored candidate whose fill keeps every step within the source's
        best = None
        for cd in ranked[:SHAPED_TRIES]:
            got = realise(cd)
            cloud = _root_local_cloud(rig, got[2])
            pops = steps_over(cloud)
            if best is None or not pops:
                best = (pops, cd, got)
            if not pops:
                break
        pops, cand, (segs, natural, run, blend_mask, end_row) = best
    elif end_row is not None and DETAIL_COST > 0 and len(ranked) > 1:
        # among the best few, the one that needs the least motion of its own
        # beyond the straight blend of the two poses: the least surprising fill
        best, lin = None, None
        for cd in ranked[:DETAIL_CANDIDATES]:
            got = realise(cd)
            n = len(got[2])
            if lin is None or not place_end or len(lin) != n:
                lin = _root_local_cloud(rig, _interpolated(start_row, got[4], n))
            cloud = _root_local_cloud(rig, got[2])
            dev = cloud - lin
            sc = cd_score[id(cd)] + DETAIL_COST * float(np.mean(np.sum(dev * dev, axis=-1)))
            # a fill that steps further than the source ever does comes last
            pops = steps_over(cloud)
            if best is None or (pops, sc) < best[0]:
                best = ((pops, sc), cd, got)
        (pops, _), cand, (segs, natural, run, blend_mask, end_row) = best
    else:
        segs, natural, run, blend_mask, end_row = realise(cand)
        pops = False
    n = len(run)
    share = 1.0
    if pops:
        # Every candidate steps further somewhere than the source ever does
        # (a poor match corrected over few frames): mix in the straight blend
        # of the two poses, as little as keeps every step within the source's.
        lin = _interpolated(start_row, end_row, n)
        for share in SHARES:
            mixed = _blend(lin, run, np.full(n, 1.0 - share))   # alpha weighs the straight blend
            cloud = _root_local_cloud(rig, mixed)
            if not steps_over(cloud):
                break
        run = mixed
    e = cand.entry
    fps = float(db.clips[e.clip].fps)
    if len(start) > 1 and CARRY_S > 0 and not cd_fit.get(id(cand), np.inf) < EXACT_FIT:
        # leave the start as the motion before it was moving (a take holding the gap itself already
        # does); not where that steps past the source
        carried = carry_velocity(run, start_run, int(round(CARRY_S * fps)), CARRY_ACCELERATION)
        if not steps_over(_root_local_cloud(rig, carried)):
            run = carried
    rotations, translations = rig.solve_root(run)
    rotations = _continuous(rotations)
    positions = forward_kinematics(db.skeleton, rotations, translations)

    # report: what was played, continuity at both ends
    jumps = frame_jumps(np.concatenate([start_pos[-1:, body], positions[:, body]]))
    if target is not None:
        end_rot, end_trans = rig.solve_root(end_row)
        tgt = forward_kinematics(db.skeleton, end_rot, end_trans)[0] if not place_end else \
            forward_kinematics(db.skeleton, target.rotations[:1], target.translations[:1])[0]
        end_error = float(np.linalg.norm(positions[-1, body] - tgt[body], axis=-1).max())
        to_label = target.label or "target pose"
    else:
        kp = db.key_poses[end_kp]
        # the key pose is reached wherever the walk ends on the floor: compare after the 2D alignment
        ref = db.positions(kp.clip)[kp.row]
        _, th, x0, z0 = posture_distance(positions[-1, body], ref[body], np.ones(int(body.sum())), up=db.up)
        end_error = float(np.linalg.norm(positions[-1, body] - apply_floor_transform(ref[body], th, x0, z0,
                                                                                     up=db.up), axis=-1).max())
        to_label = kp.label or kp.type
    seg_report = []
    for sg in segs:
        item = {"clip": db.clips[sg.clip].name, "start": sg.start, "end": sg.end, "transition": sg.is_transition}
        if sg.is_transition:
            item.update(to_clip=db.clips[sg.to_clip].name, to_start=sg.to_start, to_end=sg.to_end)
        seg_report.append(item)
    passed = []
    for sg in segs:
        passed += idx.key_poses_in_rows(sg.clip, sg.start, sg.end)
    passed_types = [db.key_poses[i].type for i in passed]
    report = {
        "from": start.label or "start pose",
        "to": to_label,
        "via": [],
        "frames": int(n),
        "gap_frames": int(n - 1),
        "fps": fps,
        "segments": seg_report,
        "key_poses_passed": [{"index": int(i), "label": db.key_poses[i].label or db.key_poses[i].type,
                              "type": t} for i, t in zip(passed, passed_types)],
        "unspecified_types": sorted({t for t in passed_types if types and t not in types}),
        "transitions": int(sum(1 for sg in segs if sg.is_transition)),
        "avoid_unspecified": bool(avoid_unspecified),
        "entry": {"clip": db.clips[e.clip].name, "frame": int(e.row), "distance": e.cost},
        "exit": {"clip": db.clips[cand.tail[0]].name, "frame": int(cand.tail[2] - 1),
                 "distance": float(exit_cost[offsets[cand.tail[0]] + cand.tail[2] - 1])},
        "natural_frames": int(natural),
        "graph_share": float(share if agreed is None else share * agreed["share"]),
        "consensus": agreed,
        "time_scale": float((natural - 1) / max(n - 1, 1)),
        "start_jump_m": float(jumps[0]),
        "end_error_m": end_error,
        "requested_types": sorted(types),
    }
    report.update(motion_quality(db, positions, blend_mask, fps))
    report["max_joint_jump_m"] = float(max(report["max_joint_jump_m"], jumps[0]))
    report.setdefault("source_jump_p99_m", source_stats(db)["source_jump_p99_m"])
    return Motion(rotations=rotations, translations=translations, fps=fps, report=report,
                  transition_frames=blend_mask, key_pose_frames=[n - 1] if end_kp is not None else [])
