"""Key poses stay on the graph, and the ones that cannot are named with a fix.

Real fight data: bridges join families of motion the caps keep apart; a
single long take keeps its key poses; a lost key pose gets a reason and a
window or threshold that, applied, keeps it.
"""
import numpy as np
import pytest

from keypose_addon.core.bridges import graph_use
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase
from keypose_addon.core.graph import GraphOptions, _layout, _rank_candidates, build_motion_graph
from keypose_addon.core.lost import CLIP_END, best_fix, coverage_warnings
from keypose_addon.core.minima import scan_minima
from keypose_addon.core.pruning import coverage, prune
from keypose_addon.core.windowed import WindowedDistance


def _candidates(db):
    """The graph's ranked candidates (as ``build_motion_graph`` makes them)."""
    options = GraphOptions()
    lay = _layout(options)
    positions = [db.positions(c) for c in range(len(db.clips))]
    engine = WindowedDistance(positions, db.joint_weights, lay.window, up=db.up, stride=lay.stride,
                              separation=lay.lattice_radius)
    ga, gb, d, _, _ = scan_minima(engine, radius=lay.lattice_radius, gap=lay.gap, ceiling=np.inf,
                                  block=512, col_tile=1024, progress=None)
    return lay, _rank_candidates(db, options, lay, engine, [ga, gb, d / engine.total_weight, d], None)


def test_bridges_join_families_the_caps_keep_apart(fight_db):
    """Strikes and walks as two families: with every capped transition
    between them removed the largest component keeps one family; bridges
    (candidates the caps dropped, best few per pair of families) put both
    back on one graph."""
    lay, found = _candidates(fight_db)
    ca, ti, cb, ts = found.rows
    walk = np.array(["walk" in c.name for c in fight_db.clips])
    apart = found.uncapped & (walk[ca] == walk[cb])
    below = found.distance <= 0.02
    lonely = prune(fight_db, lay.window, found.rows, below & apart)
    kept_alone, _ = coverage(fight_db, lay.window, lonely)
    use = graph_use(fight_db, lay.window, found.rows, below, apart, lay.segment)
    bridges = use & ~apart
    joined = prune(fight_db, lay.window, found.rows, use)
    kept_joined, _ = coverage(fight_db, lay.window, joined)
    print(f"key poses: {kept_alone} (one family) -> {kept_joined} with {int(bridges.sum())} bridges")
    assert bridges.any() and np.all(walk[ca[bridges]] != walk[cb[bridges]])
    assert kept_joined >= 0.95 * len(fight_db.key_poses) > kept_alone
    families = {bool(walk[c]) for c in np.unique(joined["node_clip"][joined["in_scc"]])}
    assert families == {True, False}


def test_bridges_leave_a_joined_graph_alone(fight_db):
    """The fight set's capped graph is one piece: no bridge is added."""
    g = build_motion_graph(fight_db)
    assert g.stats["bridges"] == 0 and g.stats["coverage_goal_met"]


def _one_long_take(db, join=6):
    """The fight takes as one clip: each take starts where the last ended
    (its root moved on the floor), joined by a ``join``-frame cross-fade."""
    up = db.up
    floor = np.ones(3)
    floor[up] = 0
    rots, trans, key_poses = [], [], []
    for c, clip in enumerate(db.clips):
        r, t = clip.rotations.copy(), clip.translations.copy()
        base = 0                     # output index of the take's row 0
        if rots:
            t[:, db.root] += (trans[-1][-1, db.root] - t[0, db.root]) * floor
            w = np.linspace(0.0, 1.0, join + 2)[1:-1][:, None, None]
            qa, qb = rots[-1][-join:], r[:join]
            qb = qb * np.where(np.sum(qa * qb, axis=-1, keepdims=True) < 0, -1.0, 1.0)
            q = (1 - w) * qa + w * qb
            blend_t = (1 - w) * trans[-1][-join:] + w * t[:join]
            rots[-1], trans[-1] = rots[-1][:-join], trans[-1][:-join]
            base = sum(len(x) for x in rots)
            rots.append(q / np.linalg.norm(q, axis=-1, keepdims=True))
            trans.append(blend_t)
            r, t = r[join:], t[join:]
        key_poses += [(base + kp.row, kp.type) for kp in db.key_poses if kp.clip == c]
        rots.append(r)
        trans.append(t)
    clip = Clip("long_take", np.concatenate(rots), np.concatenate(trans), fps=db.clips[0].fps)
    kps = [KeyPose(0, row, kind, f"{kind}.{n:03d}") for n, (row, kind) in enumerate(key_poses)]
    return MotionDatabase(db.skeleton, [clip], kps, up_axis="Z", root=db.root)


def test_one_long_take_keeps_its_key_poses(fight_db):
    """The 11 fight takes as a single 88-second clip: transitions within the
    take, and >= 95% of the key poses on the graph (the goal of the
    multi-clip set)."""
    join = 6
    long_db = _one_long_take(fight_db, join)
    assert len(long_db.clips) == 1 and len(long_db.key_poses) == len(fight_db.key_poses)
    # the key poses sit on the same postures as in the separate takes (the
    # joints under the root: a static joint above it stays where it was)
    above = set()
    j = int(fight_db.skeleton.parents[fight_db.root])
    while j >= 0:
        above.add(j)
        j = int(fight_db.skeleton.parents[j])
    body = [j for j in range(len(fight_db.skeleton.names)) if j not in above]
    for kp_long, kp in zip(long_db.key_poses[::10], fight_db.key_poses[::10]):
        a = long_db.positions(0)[kp_long.row] - long_db.positions(0)[kp_long.row][long_db.root]
        b = fight_db.positions(kp.clip)[kp.row] - fight_db.positions(kp.clip)[kp.row][fight_db.root]
        assert np.abs(a[body] - b[body]).max() < 1e-6 or kp.row < join
    g = build_motion_graph(long_db)
    held = int(np.sum(g.key_pose_edge >= 0))
    print(f"long take: {held}/{len(long_db.key_poses)} key poses, {g.stats['frames_kept']}/{long_db.n_frames} "
          f"frames, {g.stats['transitions']} transitions")
    assert held >= 0.95 * len(long_db.key_poses)
    assert g.stats["coverage_goal_met"]


def test_lost_key_pose_near_a_take_end_names_the_window_that_keeps_it(fight_db):
    g = build_motion_graph(fight_db, window=10)
    lost = g.stats["lost"]
    assert lost and not g.stats["coverage_goal_met"]
    ends = [e for e in lost if e["reason"] == CLIP_END]
    assert ends and all(e["window"] is not None and e["window"] < 10 for e in ends)
    lines = coverage_warnings(fight_db, g)
    assert lines[0].startswith(f"The graph holds {len(fight_db.key_poses) - len(lost)} of 114 key poses")
    assert any(ends[0]["label"] in line and f"window of {ends[0]['window']} frames" in line for line in lines)
    e = min(ends, key=lambda e: e["window"])
    again = build_motion_graph(fight_db, window=e["window"])
    assert again.key_pose_edge[e["key_pose"]] >= 0


def test_lost_key_poses_get_a_threshold_that_keeps_them(fight_db):
    """A given threshold far too strict for the data: the warning names each
    lost key pose with a threshold, and building at that threshold keeps it."""
    g = build_motion_graph(fight_db, threshold=0.005)
    lost = g.stats["lost"]
    assert len(lost) == len(g.lost_key_poses) > 0.05 * len(fight_db.key_poses)
    assert {e["reason"] for e in lost} <= {CLIP_END, "no transition", "pruned"}
    fixable = [e for e in lost if e["threshold"] is not None]
    assert len(fixable) >= 0.9 * len(lost)
    lines = coverage_warnings(fight_db, g)
    assert sum(1 for line in lines if line.startswith("Key pose ")) == len(lost)
    kind, value = best_fix(g)
    assert kind == "threshold" and value > 0.005
    again = build_motion_graph(fight_db, threshold=value)
    kept = [e["label"] for e in fixable if e["threshold"] <= value and again.key_pose_edge[e["key_pose"]] >= 0]
    assert len(kept) == sum(1 for e in fixable if e["threshold"] <= value)


@pytest.mark.parametrize("threshold", [None, 0.02])
def test_graph_without_key_poses_builds(fight_db, threshold):
    """``build`` with no key poses: a graph of the frames, nothing lost."""
    bare = MotionDatabase(fight_db.skeleton, fight_db.clips, [], up_axis="Z", root=fight_db.root)
    g = build_motion_graph(bare, threshold=threshold)
    assert g.stats["frames_kept"] > 0.5 * bare.n_frames and g.stats["lost"] == []
    assert coverage_warnings(bare, g) == []


def test_type_spans_answer_like_a_scan_of_the_key_poses(fight_db):
    """The running-count lookup the threshold's type connectivity uses gives,
    for random spans (empty, reversed, past the clip's ends included), the
    same types as checking every key pose."""
    from keypose_addon.core.type_spans import TypeSpans

    spans = TypeSpans(fight_db)
    rng = np.random.default_rng(3)
    n = 4000
    clip = rng.integers(0, len(fight_db.clips), n)
    lengths = np.array([c.n_frames for c in fight_db.clips])
    start = rng.integers(-20, lengths[clip] + 20)
    end = start + rng.integers(-5, 400, n)
    got = spans.within(clip, start, end, block=777)          # several blocks
    kp_c, kp_r = spans.kp_clip, spans.kp_row
    inside = (kp_c[None, :] == clip[:, None]) & (kp_r[None, :] >= start[:, None]) & (kp_r[None, :] < end[:, None])
    want = np.bitwise_or.reduce(np.where(inside, spans.bits[spans.kp_type][None, :], 0), axis=1)
    assert np.array_equal(got, want)
    assert (got != 0).mean() > 0.3 and len(set(got.tolist())) > 10      # the spans hold types, and many mixes
