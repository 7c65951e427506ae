"""Key-pose path search: brute force on small random graphs, timing, errors,
and the 56 type pairs of the real fight set."""
import functools
import itertools
import time

import numpy as np
import pytest

from keypose_addon.core import graph as graph_module
from keypose_addon.core.alignment import posture_distance
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton
from keypose_addon.core.graph import CLIP_EDGE, TRANSITION_EDGE, MotionGraph
from keypose_addon.core import search as search_module
from keypose_addon.core.search import DEFAULT_TRANSITION_COST, PathError

# These tests check the shortest-time search and the avoidance order, so
# transitions cost nothing extra here unless a test says otherwise; the
# default cost is measured in test_default_transition_cost_on_the_fight_set.
find_path = functools.partial(search_module.find_path, transition_cost=0.0)
plan_sequence = functools.partial(search_module.plan_sequence, transition_cost=0.0)


# ---------------------------------------------------------------------------
# a small MotionGraph assembled by hand (nodes, clip edges, transition edges)
def make_graph(db, transitions, window=2, drop_nodes=()):
    """MotionGraph over ``db`` with the given transitions ``(clip_a, i, clip_b, j)``
    (blend A[i..i+k-1] with B[j-k+1..j]).  ``drop_nodes``: (clip, frame)
    nodes removed with their edges, the way pruning removes them; key poses
    whose clip edge goes with them are lost."""
    k = window
    cuts = {c: {0, clip.n_frames} for c, clip in enumerate(db.clips)}
    for a, i, b, j in transitions:
        assert i + k <= db.clips[a].n_frames and j - k + 1 >= 0
        cuts[a].add(i)
        cuts[b].add(j + 1)
    node_clip, node_frame, node_id = [], [], {}
    for c in range(len(db.clips)):
        for f in sorted(cuts[c]):
            node_id[(c, f)] = len(node_clip)
            node_clip.append(c)
            node_frame.append(f)
    rows = []   # src, dst, kind, length, clip, start, end, to_clip, to_frame, theta, x0, z0
    for c in range(len(db.clips)):
        fs = sorted(cuts[c])
        for s, e in zip(fs[:-1], fs[1:]):
            rows.append((node_id[(c, s)], node_id[(c, e)], CLIP_EDGE, e - s, c, s, e, -1, -1, 0, 0, 0))
    w = np.tile(db.joint_weights, k)
    for a, i, b, j in transitions:
        pa = db.positions(a)[i:i + k].reshape(-1, 3)
        pb = db.positions(b)[j - k + 1:j + 1].reshape(-1, 3)
        _, th, x0, z0 = posture_distance(pa, pb, w, db.up)
        rows.append((node_id[(a, i)], node_id[(b, j + 1)], TRANSITION_EDGE, k, a, i, i + k, b, j,
                     float(th), float(x0), float(z0)))
    gone = {node_id[n] for n in drop_nodes if n in node_id}
    rows = [row for row in rows if row[0] not in gone and row[1] not in gone]
    keep = [n for n in range(len(node_clip)) if n not in gone]
    remap = {old: new for new, old in enumerate(keep)}
    rows = [(remap[row[0]], remap[row[1]]) + row[2:] for row in rows]
    node_clip = [node_clip[n] for n in keep]
    node_frame = [node_frame[n] for n in keep]
    r = list(zip(*rows))
    arr = lambda i, dt=np.int64: np.asarray(r[i], dtype=dt)
    kp_edge, kp_off = [], []
    for n, kp in enumerate(db.key_poses):
        e = next((e for e, row in enumerate(rows)
                  if row[2] == CLIP_EDGE and row[4] == kp.clip and row[5] <= kp.row < row[6]), -1)
        kp_edge.append(e)
        kp_off.append(kp.row - rows[e][5] if e >= 0 else 0)
    lost = [n for n, e in enumerate(kp_edge) if e < 0]
    return MotionGraph(window=k, threshold=1.0, node_clip=np.asarray(node_clip), node_frame=np.asarray(node_frame),
                       edge_src=arr(0), edge_dst=arr(1), edge_kind=arr(2), edge_length=arr(3),
                       edge_clip=arr(4), edge_start=arr(5), edge_end=arr(6), edge_to_clip=arr(7),
                       edge_to_frame=arr(8), edge_align=np.stack([arr(9, float), arr(10, float),
                                                                  arr(11, float)], axis=1),
                       key_pose_edge=np.asarray(kp_edge), key_pose_offset=np.asarray(kp_off),
                       lost_key_poses=lost, stats={})


def tiny_skeleton():
    return Skeleton(names=["Hips", "Foot_L"], parents=[-1, 0], offsets=[[0, 0, 1.0], [0.1, 0, -0.9]])


def random_db(rng, n_clips=3, types=("a", "b", "c", "d")):
    clips = []
    for c in range(n_clips):
        n = int(rng.integers(6, 12))
        rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, 2, 1))
        trans = np.zeros((n, 2, 3))
        trans[:, 0, 0] = np.linspace(0, 0.1 * n, n) + rng.normal(0, 0.01, n)
        clips.append(Clip(f"clip{c}", rot, trans))
    kps = []
    for c, clip in enumerate(clips):
        for f in sorted(rng.choice(clip.n_frames, size=int(rng.integers(1, 5)), replace=False)):
            kps.append(KeyPose(c, int(f), str(rng.choice(types))))
    labelled, seen = [], {}
    for kp in kps:
        n = seen.get(kp.type, 0)
        seen[kp.type] = n + 1
        labelled.append(KeyPose(kp.clip, kp.row, kp.type, kp.type if n == 0 else f"{kp.type}.{n:03d}"))
    return MotionDatabase(tiny_skeleton(), clips, labelled)


def random_graph(rng, db, n_trans, k=2):
    trans = set()
    # a ring through the clips (last rows -> early rows of the next) keeps most
    # pairs reachable; random extra transitions make alternatives
    C = len(db.clips)
    for c in range(C):
        d = (c + 1) % C
        trans.add((c, db.clips[c].n_frames - k, d, int(rng.integers(k - 1, k + 2))))
    n_trans += C
    for _ in range(n_trans * 4):
        a, b = rng.integers(0, len(db.clips), size=2)
        i = int(rng.integers(0, db.clips[a].n_frames - k + 1))
        j = int(rng.integers(k - 1, db.clips[b].n_frames))
        trans.add((int(a), i, int(b), j))
        if len(trans) >= n_trans:
            break
    return make_graph(db, sorted(trans), window=k)


# ---------------------------------------------------------------------------
# independent reference: counts from the database, walks enumerated
def rows_unspecified(db, clip, start, end, allowed):
    return sum(1 for kp in db.key_poses if kp.clip == clip and start <= kp.row < end
               and kp.type not in allowed)


def edge_unspecified(db, g, e, allowed):
    c, s, t = int(g.edge_clip[e]), int(g.edge_start[e]), int(g.edge_end[e])
    if g.edge_kind[e] == CLIP_EDGE:
        return rows_unspecified(db, c, s, t, allowed)
    b, j, k = int(g.edge_to_clip[e]), int(g.edge_to_frame[e]), int(g.window)
    hits = {n for n, kp in enumerate(db.key_poses) if kp.type not in allowed and (
        (kp.clip == c and s <= kp.row < s + k) or (kp.clip == b and j - k + 1 <= kp.row <= j))}
    return len(hits)


def rows_types(db, clip, start, end, allowed):
    return {kp.type for kp in db.key_poses if kp.clip == clip and start <= kp.row < end
            and kp.type not in allowed}


def edge_types(db, g, e, allowed):
    c, s, t = int(g.edge_clip[e]), int(g.edge_start[e]), int(g.edge_end[e])
    if g.edge_kind[e] == CLIP_EDGE:
        return rows_types(db, c, s, t, allowed)
    b, j, k = int(g.edge_to_clip[e]), int(g.edge_to_frame[e]), int(g.window)
    return rows_types(db, c, s, s + k, allowed) | rows_types(db, b, j - k + 1, j + 1, allowed)


def reference_candidates(db, g, a, b, avoid, max_len=None, simple=True):
    """All routes A -> B as (unspecified count, frames, edges, unspecified types).  ``simple``:
    simple paths only (enough for shortest); otherwise every walk with at
    most ``max_len`` frames."""
    kpa, kpb = db.key_poses[a], db.key_poses[b]
    allowed = {kpa.type, kpb.type}
    ea, eb = int(g.key_pose_edge[a]), int(g.key_pose_edge[b])
    head = int(g.edge_end[ea]) - kpa.row
    tail = kpb.row - int(g.edge_start[eb]) + 1
    hc = rows_unspecified(db, kpa.clip, kpa.row, int(g.edge_end[ea]), allowed)
    tc = rows_unspecified(db, kpb.clip, int(g.edge_start[eb]), kpb.row + 1, allowed)
    out = []
    if kpa.clip == kpb.clip and kpa.row <= kpb.row:
        out.append((rows_unspecified(db, kpa.clip, kpa.row, kpb.row + 1, allowed),
                    kpb.row - kpa.row + 1, "direct",
                    len(rows_types(db, kpa.clip, kpa.row, kpb.row + 1, allowed))))
    cnt = [edge_unspecified(db, g, e, allowed) for e in range(g.n_edges)]
    typ = [edge_types(db, g, e, allowed) for e in range(g.n_edges)]
    ends_t = (rows_types(db, kpa.clip, kpa.row, int(g.edge_end[ea]), allowed)
              | rows_types(db, kpb.clip, int(g.edge_start[eb]), kpb.row + 1, allowed))
    src, dst = int(g.edge_dst[ea]), int(g.edge_src[eb])
    out_edges = {}
    for e in range(g.n_edges):
        out_edges.setdefault(int(g.edge_src[e]), []).append(e)

    def walk(v, length, count, path, visited):
        if v == dst:
            types = set(ends_t).union(*[typ[e] for e in path])
            out.append((count + hc + tc, length + head + tail, list(path), len(types)))
            if simple:
                return
        for e in out_edges.get(v, []):
            w = int(g.edge_dst[e])
            nl = length + int(g.edge_length[e])
            if simple and w in visited:
                continue
            if max_len is not None and nl + head + tail > max_len:
                continue
            path.append(e)
            visited.add(w)
            walk(w, nl, count + cnt[e], path, visited)
            path.pop()
            if simple:
                visited.discard(w)

    walk(src, 0, 0, [], {src})
    return out


def check_valid_walk(db, g, res):
    """The result is a walk of the graph from A's edge to B's edge whose
    played rows start at A and end at B."""
    kpa, kpb = db.key_poses[res.start], db.key_poses[res.end]
    if not res.info["direct"]:
        assert res.edges[0] == g.key_pose_edge[res.start]
        assert res.edges[-1] == g.key_pose_edge[res.end]
        inner = [e for e in res.edges if e >= 0]
        for e, f in zip(inner[:-1], inner[1:]):
            assert g.edge_dst[e] == g.edge_src[f], "consecutive edges must share a node"
    else:
        assert kpa.clip == kpb.clip and kpa.row <= kpb.row
    segs = res.segments
    assert segs[0].clip == kpa.clip and segs[0].start == kpa.row
    assert segs[-1].clip == kpb.clip and segs[-1].end == kpb.row + 1
    for s, t in zip(segs[:-1], segs[1:]):
        nxt_clip, nxt_row = (s.to_clip, s.to_end) if s.is_transition else (s.clip, s.end)
        assert (t.clip, t.start) == (nxt_clip, nxt_row), "pieces must continue where the last one left"
    assert res.frames == sum(s.length for s in segs)
    assert res.transitions == sum(s.is_transition for s in segs)


@pytest.mark.parametrize("seed", range(12))
def test_shortest_paths_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    db = random_db(rng)
    g = random_graph(rng, db, n_trans=int(rng.integers(4, 11)))
    K = len(db.key_poses)
    for a, b in itertools.product(range(K), repeat=2):
        for avoid in (False, True):
            ref = reference_candidates(db, g, a, b, avoid)
            if not ref:
                with pytest.raises(PathError, match="cannot be reached"):
                    find_path(g, db, a, b, avoid_unspecified=avoid)
                continue
            res = find_path(g, db, a, b, avoid_unspecified=avoid)
            check_valid_walk(db, g, res)
            key = (lambda r: (r[3], r[0], r[1])) if avoid else (lambda r: r[1])
            best = min(ref, key=key)
            got = (len(res.unspecified_types), res.unspecified_key_poses, res.frames)
            if avoid:
                assert got == (best[3], best[0], best[1]), (a, b)
            else:
                assert res.frames == best[1], (a, b)
            # reported key poses and types agree with the played rows
            allowed = {db.key_poses[a].type, db.key_poses[b].type}
            assert res.unspecified_types == sorted({t for _, t in res.key_poses_passed} - allowed)
            assert res.key_poses_passed[0][0] == a and res.key_poses_passed[-1][0] == b


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("cost", [2.5, 7.0])
def test_transition_cost_matches_brute_force(seed, cost):
    """Each transition counts ``cost`` extra frames: the result minimises
    frames + cost * transitions (after the unspecified types and key poses
    when avoiding), over every simple route."""
    rng = np.random.default_rng(100 + seed)
    db = random_db(rng, n_clips=4)
    g = random_graph(rng, db, n_trans=int(rng.integers(8, 14)))      # enough alternatives for the cost to matter
    K = len(db.key_poses)

    def transitions(route):
        return 0 if route[2] == "direct" else sum(int(g.edge_kind[e] == TRANSITION_EDGE) for e in route[2])

    for a, b in itertools.product(range(K), repeat=2):
        for avoid in (False, True):
            ref = reference_candidates(db, g, a, b, avoid)
            if not ref:
                continue
            res = find_path(g, db, a, b, avoid_unspecified=avoid, transition_cost=cost)
            check_valid_walk(db, g, res)
            weighted = [(r[3], r[0], r[1] + cost * transitions(r)) if avoid else (r[1] + cost * transitions(r),)
                        for r in ref]
            got = ((len(res.unspecified_types), res.unspecified_key_poses) if avoid else ()) + \
                (res.frames + cost * res.transitions,)
            assert got == pytest.approx(min(weighted)), (a, b, avoid)
            assert res.cost == pytest.approx(res.frames + cost * res.transitions
                                             + res.penalty * res.unspecified_key_poses)


def test_transition_cost_is_checked():
    rng = np.random.default_rng(5)
    db = random_db(rng)
    g = random_graph(rng, db, n_trans=6)
    for bad in (-1.0, float("nan"), "many"):
        with pytest.raises(PathError, match="transition cost must be"):
            find_path(g, db, 0, 1, transition_cost=bad)


def reference_timed(db, g, a, b, avoid, max_len, types=None):
    """Every achievable (unspecified count, frames) of walks A -> B up to
    ``max_len`` frames, by plain relaxation over (node, length) in Python;
    ``types``: only walks whose unspecified types are among them."""
    kpa, kpb = db.key_poses[a], db.key_poses[b]
    allowed = {kpa.type, kpb.type}
    usable = [types is None or edge_types(db, g, e, allowed) <= set(types) for e in range(g.n_edges)]
    ea, eb = int(g.key_pose_edge[a]), int(g.key_pose_edge[b])
    head = int(g.edge_end[ea]) - kpa.row
    tail = kpb.row - int(g.edge_start[eb]) + 1
    hc = rows_unspecified(db, kpa.clip, kpa.row, int(g.edge_end[ea]), allowed)
    tc = rows_unspecified(db, kpb.clip, int(g.edge_start[eb]), kpb.row + 1, allowed)
    cnt = [edge_unspecified(db, g, e, allowed) for e in range(g.n_edges)]
    src, dst = int(g.edge_dst[ea]), int(g.edge_src[eb])
    best = {(src, 0): 0}
    for length in range(max_len + 1):
        for e in range(g.n_edges):
            v, l = int(g.edge_src[e]), length - int(g.edge_length[e])
            if usable[e] and l >= 0 and (v, l) in best:
                key = (int(g.edge_dst[e]), length)
                c = best[(v, l)] + cnt[e]
                if c < best.get(key, 1 << 30):
                    best[key] = c
    out = [(c + hc + tc, l + head + tail) for (v, l), c in best.items() if v == dst]
    if kpa.clip == kpb.clip and kpa.row <= kpb.row and (
            types is None or rows_types(db, kpa.clip, kpa.row, kpb.row + 1, allowed) <= set(types)):
        out.append((rows_unspecified(db, kpa.clip, kpa.row, kpb.row + 1, allowed),
                    kpb.row - kpa.row + 1))
    return out


@pytest.mark.parametrize("seed", range(8))
def test_timed_paths_closest_length(seed):
    rng = np.random.default_rng(100 + seed)
    db = random_db(rng)
    g = random_graph(rng, db, n_trans=int(rng.integers(6, 12)))
    K = len(db.key_poses)
    pairs = [(a, b) for a, b in itertools.product(range(K), repeat=2)][:12]
    checked = 0
    for a, b in pairs:
        for avoid in (False, True):
            if not reference_candidates(db, g, a, b, avoid):
                continue
            for n in (2, 9, 17, 26, 41):
                res = find_path(g, db, a, b, avoid_unspecified=avoid, frames=n)
                check_valid_walk(db, g, res)
                assert res.target_frames == n and res.output_frames == n
                # with avoidance: never more foreign types than the untimed optimum,
                # and the closest length among walks through those types
                untimed = find_path(g, db, a, b, avoid_unspecified=avoid)
                types = set(res.unspecified_types) if avoid else None
                if avoid:
                    assert len(res.unspecified_types) <= len(untimed.unspecified_types)
                    types = set(untimed.unspecified_types)
                    assert set(res.unspecified_types) <= types
                ref = reference_timed(db, g, a, b, avoid, max_len=3 * n + 40, types=types)

                def score(r):
                    return (r[0] if avoid else 0, abs(r[1] - n))
                mine = (res.unspecified_key_poses if avoid else 0, abs(res.frames - n))
                assert mine == min(map(score, ref)), (a, b, n, avoid)
                checked += 1
    assert checked >= 10


def test_same_edge_is_direct_and_reverse_goes_around():
    rng = np.random.default_rng(7)
    clips = [Clip("loop", np.tile([0, 0, 0, 1.0], (20, 2, 1)))]
    kps = [KeyPose(0, 3, "a", "a"), KeyPose(0, 6, "x", "x"), KeyPose(0, 12, "b", "b")]
    db = MotionDatabase(tiny_skeleton(), clips, kps)
    g = make_graph(db, [(0, 16, 0, 1)], window=2)   # back from row 16 to row 2
    res = find_path(g, db, 0, 2, avoid_unspecified=False)
    assert res.info["direct"] and res.frames == 10 and res.transitions == 0
    assert res.segments[0].start == 3 and res.segments[0].end == 13
    # the unspecified "x" between them cannot be avoided: the direct piece is the only sane answer
    res = find_path(g, db, 0, 2)
    assert res.info["direct"] and res.unspecified_types == ["x"]
    back = find_path(g, db, 2, 0)
    assert back.transitions == 1
    assert back.frames == (16 - 12) + 2 + (3 - 2 + 1)
    del rng


def test_avoidance_takes_longer_route_without_foreign_key_poses():
    """Two routes: short through a 'kick', long without one."""
    n = 30
    clips = [Clip("main", np.tile([0, 0, 0, 1.0], (n, 2, 1))),
             Clip("detour", np.tile([0, 0, 0, 1.0], (n, 2, 1)))]
    kps = [KeyPose(0, 2, "stance", "stance"), KeyPose(0, 10, "kick", "kick"),
           KeyPose(0, 20, "punch", "punch")]
    db = MotionDatabase(tiny_skeleton(), clips, kps)
    # main 5 -> detour 0 .. detour 27 -> main 16: skips row 10 (kick), costs more frames
    g = make_graph(db, [(0, 5, 1, 1), (1, 26, 0, 15)], window=2)
    plain = find_path(g, db, 0, 2, avoid_unspecified=False)
    assert plain.unspecified_types == ["kick"] and plain.transitions == 0
    avoid = find_path(g, db, 0, 2)
    assert avoid.unspecified_types == [] and avoid.transitions == 2
    assert avoid.frames > plain.frames
    assert [i for i, _ in avoid.key_poses_passed] == [0, 2]
    assert avoid.penalty == pytest.approx(float(g.edge_length.sum()) + 1)


def test_errors_are_actionable():
    rng = np.random.default_rng(3)
    db = random_db(rng)
    g = random_graph(rng, db, 5)
    # all of key pose 0's clip pruned away
    c0 = db.key_poses[0].clip
    g_lost = make_graph(db, [], drop_nodes=[(c0, f) for f in range(db.clips[c0].n_frames + 1)])
    with pytest.raises(PathError, match="out of range"):
        find_path(g, db, 0, len(db.key_poses))
    with pytest.raises(PathError, match="unknown start key pose 'nope'"):
        find_path(g, db, "nope", 0)
    label = db.key_poses[0].label
    with pytest.raises(PathError, match=f"key pose '{label}' is not on the graph after pruning; "
                                        "raise the threshold or pick another"):
        find_path(g_lost, db, 0, next(i for i, kp in enumerate(db.key_poses) if kp.clip != c0))
    with pytest.raises(PathError, match="empty"):
        plan_sequence(g, db, [])
    with pytest.raises(PathError, match="at least two"):
        plan_sequence(g, db, [0])
    with pytest.raises(PathError, match="frames"):
        find_path(g, db, 0, 1, frames=1)
    with pytest.raises(PathError, match="segments"):
        plan_sequence(g, db, [0, 1, 2], frames=[10])
    # disconnected: no transitions at all, two different clips
    g0 = make_graph(db, [])
    a = next(i for i, kp in enumerate(db.key_poses) if kp.clip == 0)
    b = next(i for i, kp in enumerate(db.key_poses) if kp.clip == 1)
    with pytest.raises(PathError, match="cannot be reached .* raise the threshold"):
        find_path(g0, db, a, b)
    # names work like indices
    assert find_path(g, db, db.key_poses[a].label, db.key_poses[a].label).start == a


def test_key_pose_before_first_kept_node_can_start_but_not_end():
    """Kovar's layout: nothing arrives before row k of a clip, so pruning
    drops the clip's first rows; a key pose there may still start a motion."""
    n = 30
    clips = [Clip("a", np.tile([0, 0, 0, 1.0], (n, 2, 1))), Clip("b", np.tile([0, 0, 0, 1.0], (n, 2, 1)))]
    kps = [KeyPose(0, 1, "first", "first"), KeyPose(0, 20, "mid", "mid"), KeyPose(1, 15, "other", "other"),
           KeyPose(0, 3, "first", "first.001"), KeyPose(0, 8, "first", "first.002")]
    db = MotionDatabase(tiny_skeleton(), clips, kps)
    g = make_graph(db, [(0, 24, 1, 5), (1, 24, 0, 6)], window=2, drop_nodes=[(0, 0), (1, 0)])
    assert g.key_pose_edge[0] == -1 and g.key_pose_edge[3] == -1 and g.key_pose_edge[4] >= 0
    res = find_path(g, db, 0, 2)
    check_valid_walk(db, g, res)
    assert res.segments[0].start == 1 and res.segments[0].clip == 0
    assert res.frames == (24 - 1) + 2 + (15 - 6 + 1)
    direct = find_path(g, db, 0, 1)          # same clip, A before B: the source rows
    assert direct.info["direct"] and direct.frames == 20
    with pytest.raises(PathError, match="key pose 'first' is not on the graph after pruning; raise the "
                                        "threshold or pick another .*'first.002', same type.*can only start"):
        find_path(g, db, 2, 0)


def test_plan_sequence_chains_segments():
    rng = np.random.default_rng(11)
    db = random_db(rng)
    g = random_graph(rng, db, 8)
    K = len(db.key_poses)
    seq = None
    for cand in itertools.permutations(range(K), 3):
        try:
            plan_sequence(g, db, cand)
            seq = cand
            break
        except PathError:
            continue
    assert seq is not None
    res = plan_sequence(g, db, seq, frames=[12, 20])
    assert [r.start for r in res] == list(seq[:-1]) and [r.end for r in res] == list(seq[1:])
    assert [r.output_frames for r in res] == [12, 20]
    assert [r.frames for r in plan_sequence(g, db, seq)] == [find_path(g, db, seq[0], seq[1]).frames,
                                                           find_path(g, db, seq[1], seq[2]).frames]


# ---------------------------------------------------------------------------
# the real fight set
@pytest.fixture(scope="module")
def fight_graph(fight_db):
    if not hasattr(graph_module, "build_motion_graph"):
        pytest.skip("graph.build_motion_graph is not available yet")
    return graph_module.build_motion_graph(fight_db)


def first_of_types(db):
    first = {}
    for i, kp in enumerate(db.key_poses):
        first.setdefault(kp.type, i)
    return first


def run_pairs(db, g, avoid):
    first = first_of_types(db)
    out = []
    for ta, tb in itertools.permutations(sorted(first), 2):
        a, b = first[ta], first[tb]
        t0 = time.perf_counter()
        res = find_path(g, db, a, b, avoid_unspecified=avoid)
        out.append((ta, tb, res, time.perf_counter() - t0))
    return out


def pair_summary(db, g, first):
    """Both modes over all ordered type pairs; failures listed, not raised."""
    out = {}
    for avoid in (True, False):
        rows, failed = [], []
        for ta, tb in itertools.permutations(sorted(first), 2):
            t0 = time.perf_counter()
            try:
                res = find_path(g, db, first[ta], first[tb], avoid_unspecified=avoid)
            except PathError as exc:
                failed.append(f"{ta}->{tb}: {exc}")
                continue
            rows.append((ta, tb, res, time.perf_counter() - t0))
        n = np.array([len(r.unspecified_types) for _, _, r, _ in rows])
        out[avoid] = dict(rows=rows, failed=failed, mean=n.mean() if len(n) else np.nan,
                          zero=(n == 0).mean() if len(n) else np.nan,
                          frames=np.mean([r.frames for _, _, r, _ in rows]) if rows else np.nan,
                          slowest=max([t for *_, t in rows], default=0.0))
        print(f"\n{len(rows)} pairs, avoid_unspecified={avoid}: mean unspecified types {out[avoid]['mean']:.3f}, "
              f"zero for {100 * out[avoid]['zero']:.1f}%, mean frames {out[avoid]['frames']:.1f}, "
              f"slowest query {1000 * out[avoid]['slowest']:.1f} ms, {len(failed)} pairs without a path")
    for (ta, tb, ra, _), (_, _, rp, _) in zip(out[True]["rows"], out[False]["rows"]):
        check_valid_walk(db, g, ra)
        check_valid_walk(db, g, rp)
        # avoidance never passes more foreign key poses than the plain search, which is never slower
        assert ra.unspecified_key_poses <= rp.unspecified_key_poses, (ta, tb)
        assert rp.frames <= ra.frames, (ta, tb)
    return out


def test_fight_set_all_56_pairs(fight_db, fight_graph):
    """The brief's benchmark: start = first key pose of type A, end = first of
    type B (order of db.key_poses), all 56 ordered pairs of the 8 types."""
    db, g = fight_db, fight_graph
    first = first_of_types(db)
    assert len(first) == 8
    out = pair_summary(db, g, first)
    assert not out[True]["failed"], "no motion for:\n" + "\n".join(out[True]["failed"])
    assert out[True]["mean"] <= 0.1
    assert out[True]["zero"] >= 0.9


def test_fight_set_pairs_of_key_poses_on_the_graph(fight_db, fight_graph):
    """Same comparison on the first key pose of each type that the graph kept
    (so the search is measured even where pruning lost a type's first pose)."""
    db, g = fight_db, fight_graph
    first = {}
    for i, kp in enumerate(db.key_poses):
        if g.key_pose_edge[i] >= 0:
            first.setdefault(kp.type, i)
    out = pair_summary(db, g, first)
    assert not out[True]["failed"] and not out[False]["failed"]
    assert out[True]["mean"] <= out[False]["mean"]
    assert out[True]["zero"] >= out[False]["zero"]


def test_fight_set_timed_and_sequence(fight_db, fight_graph):
    db, g = fight_db, fight_graph
    first = first_of_types(db)
    a, b, c = first["stance"], first["punch"], first["kick"]
    base = find_path(g, db, a, b)
    for n in (base.frames // 2 + 2, base.frames + 37, 2 * base.frames + 90):
        res = find_path(g, db, a, b, frames=n)
        check_valid_walk(db, g, res)
        assert res.output_frames == n
        assert res.unspecified_key_poses <= base.unspecified_key_poses
        if n >= base.frames:
            assert abs(res.frames - n) <= g.edge_length.max()
    seq = plan_sequence(g, db, [a, b, c])
    assert [r.start for r in seq] == [a, b] and [r.end for r in seq] == [b, c]


def test_default_transition_cost_on_the_fight_set(fight_db, fight_graph):
    """The default transition cost keeps at most 35% of the frames inside
    blends on the 56 type pairs, for motions at most 10% longer than the
    shortest ones, with no unrequested types; 0 still gives the shortest."""
    db, g = fight_db, fight_graph
    first = first_of_types(db)
    shortest, default = [], []
    for ta, tb in itertools.permutations(sorted(first), 2):
        shortest.append(search_module.find_path(g, db, first[ta], first[tb], transition_cost=0))
        default.append(search_module.find_path(g, db, first[ta], first[tb]))
    assert all(r.info["transition_cost"] == DEFAULT_TRANSITION_COST > 0 for r in default)
    blends = np.mean([r.transitions * g.window / r.frames for r in default])
    mean_frames = np.mean([r.frames for r in default])
    mean_shortest = np.mean([r.frames for r in shortest])
    assert blends <= 0.35
    assert mean_frames <= 1.10 * mean_shortest
    assert sum(len(r.unspecified_types) for r in default) == 0
    assert all(r.frames <= d.frames for r, d in zip(shortest, default))
