"""Motion graph: transitions, pruning, key poses, on the real fight set and
on small synthetic databases."""
import numpy as np
import pytest
from scipy.sparse import csgraph
from scipy.spatial.transform import Rotation

from keypose_addon.core.alignment import posture_distance
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton
from keypose_addon.core.graph import CLIP_EDGE, TRANSITION_EDGE, GraphError, build_motion_graph
from keypose_addon.core.threshold import structurally_reachable
from keypose_addon.core.transitions import best_first
from tests.core.graph_checks import assert_key_poses_mapped


# ---------------------------------------------------------------------------
# synthetic databases
SKELETON = Skeleton(names=("Hips", "Thigh", "Shin", "Arm", "Hand"),
                    parents=[-1, 0, 1, 0, 3],
                    offsets=[[0, 0, 1.0], [0.1, 0, 0], [0, 0, -0.5], [0, 0, 0.5], [0.3, 0, 0]])


def swing_clip(name, frames, period, phase=0.0, amplitude=0.8, speed=0.02):
    """Legs and arm swinging with ``period`` frames while the hips move forward."""
    t = np.arange(frames)
    ang = amplitude * np.sin(2 * np.pi * t / period + phase)
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (frames, 5, 1))
    rot[:, 1] = Rotation.from_rotvec(np.c_[ang, 0 * t, 0 * t]).as_quat()
    rot[:, 2] = Rotation.from_rotvec(np.c_[0.5 * np.abs(ang), 0 * t, 0 * t]).as_quat()
    rot[:, 3] = Rotation.from_rotvec(np.c_[0 * t, -ang, 0 * t]).as_quat()
    trans = np.zeros((frames, 5, 3))
    trans[:, 0, 1] = speed * t
    return Clip(name, rot, trans)


def synthetic_db(clips, key_poses=()):
    return MotionDatabase(SKELETON, clips, key_poses)


def check_structure(g, db):
    """Invariants every graph must satisfy."""
    k = g.window
    n = g.n_nodes
    assert n > 0 and g.n_edges > 0
    assert np.all((g.edge_src >= 0) & (g.edge_src < n) & (g.edge_dst >= 0) & (g.edge_dst < n))
    assert np.all(g.edge_length > 0)
    clip_e = g.edge_kind == CLIP_EDGE
    trans = g.edge_kind == TRANSITION_EDGE
    assert np.all(clip_e | trans)
    # clip edges join consecutive kept nodes of one clip and play start..end-1
    assert np.array_equal(g.node_clip[g.edge_src[clip_e]], g.edge_clip[clip_e])
    assert np.array_equal(g.node_clip[g.edge_dst[clip_e]], g.edge_clip[clip_e])
    assert np.array_equal(g.node_frame[g.edge_src[clip_e]], g.edge_start[clip_e])
    assert np.array_equal(g.node_frame[g.edge_dst[clip_e]], g.edge_end[clip_e])
    assert np.all(g.edge_length[clip_e] == g.edge_end[clip_e] - g.edge_start[clip_e])
    # transitions: (A, i) -> (B, j + 1), length k, windows inside their clips
    assert np.all(g.edge_length[trans] == k)
    assert np.array_equal(g.node_clip[g.edge_src[trans]], g.edge_clip[trans])
    assert np.array_equal(g.node_frame[g.edge_src[trans]], g.edge_start[trans])
    assert np.array_equal(g.node_clip[g.edge_dst[trans]], g.edge_to_clip[trans])
    assert np.array_equal(g.node_frame[g.edge_dst[trans]], g.edge_to_frame[trans] + 1)
    lengths = np.array([c.n_frames for c in db.clips])
    assert np.all(g.edge_end[trans] <= lengths[g.edge_clip[trans]])
    assert np.all(g.edge_to_frame[trans] - k + 1 >= 0)
    assert np.all(g.edge_to_frame[trans] < lengths[g.edge_to_clip[trans]])
    # no trivial self transitions
    same = g.edge_clip[trans] == g.edge_to_clip[trans]
    lag = np.abs(g.edge_start[trans] - (g.edge_to_frame[trans] - k + 1))
    assert np.all(lag[same] >= g.stats["gap"])
    # nodes are unique (clip, frame) pairs between frames
    key = g.node_clip * 100000 + g.node_frame
    assert len(np.unique(key)) == n
    # strongly connected
    n_comp, _ = csgraph.connected_components(g.adjacency(), directed=True, connection="strong")
    assert n_comp == 1
    assert_key_poses_mapped(g, db)
    s = g.stats
    assert s["nodes"] == n and s["edges"] == g.n_edges and s["transitions"] == int(trans.sum())
    assert s["window"] == k and s["threshold"] == g.threshold and s["key_poses"] == len(db.key_poses)
    assert s["key_poses_reachable"] == int(np.sum(g.key_pose_edge >= 0))
    assert s["frames"] == int(lengths.sum())
    assert s["frames_kept"] == int(g.edge_length[clip_e].sum()) <= s["frames"]


def test_periodic_clip_gets_self_transitions_one_period_apart():
    db = synthetic_db([swing_clip("walk", 200, period=40)],
                      [KeyPose(0, 50, "step"), KeyPose(0, 3, "start")])
    g = build_motion_graph(db, window=6)
    check_structure(g, db)
    trans = g.edge_kind == TRANSITION_EDGE
    lag = g.edge_start[trans] - (g.edge_to_frame[trans] - 5)
    # a swing repeats every 40 frames: the best matches are whole periods apart
    assert np.all(np.abs(lag) % 40 <= 1) or np.all(np.minimum(np.abs(lag) % 40, 40 - np.abs(lag) % 40) <= 1)
    # the walk keeps moving forward: the alignment undoes 40 frames of travel
    shift = g.edge_align[trans][:, 1:]
    assert np.allclose(np.abs(np.hypot(*shift.T)), 0.02 * np.abs(lag), atol=0.02)
    assert np.max(g.edge_distance[trans]) < 1e-6      # exact repeats
    assert g.key_pose_edge[0] >= 0                     # frame 50: reachable
    assert g.lost_key_poses == [1]                      # frame 3 < window: never reached


def test_two_different_rhythms_connect_when_they_share_poses():
    db = synthetic_db([swing_clip("slow", 160, period=40), swing_clip("slow2", 120, period=40, phase=1.0)])
    g = build_motion_graph(db, window=6)
    check_structure(g, db)
    trans = g.edge_kind == TRANSITION_EDGE
    assert set(zip(g.edge_clip[trans], g.edge_to_clip[trans])) >= {(0, 1), (1, 0)}
    assert g.stats["frames_kept"] > 0.8 * g.stats["frames"]


def test_unrelated_motions_raise_with_a_threshold_that_works():
    db = synthetic_db([swing_clip("a", 80, period=200, amplitude=0.2), swing_clip("b", 80, period=200,
                                                                                     amplitude=0.2, phase=3.0)])
    with pytest.raises(GraphError, match="threshold of") as err:
        build_motion_graph(db, window=5, threshold=1e-12)
    suggested = float(str(err.value).split("a threshold of ")[1].split()[0])
    g = build_motion_graph(db, window=5, threshold=suggested)
    check_structure(g, db)
    assert g.stats["transitions"] >= 1


def test_too_short_clips_raise():
    db = synthetic_db([swing_clip("a", 4, period=10)])
    with pytest.raises(GraphError, match="window"):
        build_motion_graph(db, window=10)


def test_caps_bound_the_graph():
    db = synthetic_db([swing_clip("walk", 300, period=30)])
    loose = build_motion_graph(db, window=5, threshold=10.0, segment=10, max_per_segment=1, max_per_pair=7)
    check_structure(loose, db)
    assert loose.stats["transitions"] <= 7
    assert loose.stats["capped"] > 0 and loose.stats["candidates"] > 7
    trans = loose.edge_kind == TRANSITION_EDGE
    assert len(np.unique(loose.edge_start[trans])) == trans.sum()       # one per source window


def test_static_root_ancestor_does_not_count():
    skel = Skeleton(names=("Root", "Hips", "Leg", "Arm"), parents=[-1, 0, 1, 1],
                    offsets=[[0, 0, 0], [0, 0, 1], [0, 0, -1], [0, 0, 0.5]])
    db = MotionDatabase(skel, [Clip("c", np.tile([0, 0, 0, 1.0], (5, 4, 1)))])
    assert db.root == 1
    w = db.joint_weights
    assert w[0] == 0 and np.all(w[1:] == db.joint_weights[1:])


# ---------------------------------------------------------------------------
# the real fight set (11 clips, 114 key poses in 8 types)
@pytest.fixture(scope="module")
def fight_graph(fight_db):
    calls = []
    g = build_motion_graph(fight_db, progress=calls.append)
    return g, calls


def test_fight_graph_is_sane(fight_db, fight_graph):
    g, calls = fight_graph
    check_structure(g, fight_db)
    s = g.stats
    print({key: s[key] for key in ("frames", "frames_kept", "nodes", "edges", "transitions", "key_poses",
                                   "key_poses_reachable", "threshold", "window", "candidates", "capped",
                                   "seconds")})
    assert s["window"] == 6 and s["threshold_rule"].startswith("auto")
    # the quality target of the path search: >= 95% of the 114 key poses
    assert s["key_poses_reachable"] >= 0.95 * len(fight_db.key_poses)
    assert 50 <= s["nodes"] <= 1000 and s["transitions"] >= 50
    assert s["frames_kept"] >= 0.85 * s["frames"]
    # all 8 types are there, and at least 10 of the 11 takes
    assert {fight_db.key_poses[q].type for q in np.flatnonzero(g.key_pose_edge >= 0)} == set(fight_db.types)
    assert len(set(g.edge_clip[g.edge_kind == CLIP_EDGE])) >= 10
    assert calls == sorted(calls) and calls[-1] == 1.0 and len(calls) >= 2


def test_fight_graph_transitions_are_exact(fight_db, fight_graph):
    g, _ = fight_graph
    k = g.window
    w = np.tile(fight_db.joint_weights, k)
    trans = np.flatnonzero(g.edge_kind == TRANSITION_EDGE)
    assert np.all(g.edge_distance[trans] <= g.threshold * (1 + 1e-4))
    for e in trans[:: max(1, len(trans) // 25)]:
        a = fight_db.positions(g.edge_clip[e])[g.edge_start[e]:g.edge_end[e]].reshape(-1, 3)
        j = g.edge_to_frame[e]
        b = fight_db.positions(g.edge_to_clip[e])[j - k + 1:j + 1].reshape(-1, 3)
        d, th, x0, z0 = posture_distance(a, b, w, fight_db.up)
        assert np.allclose(g.edge_align[e], [th, x0, z0])
        assert g.edge_distance[e] == pytest.approx(d / w.sum(), rel=1e-9)


def test_fight_graph_with_kovars_window_holds_what_it_can(fight_db):
    """13 of the 114 key poses lie within 10 frames of a clip end, where no
    window-10 transition can arrive or leave; of the others >= 95% are kept."""
    g = build_motion_graph(fight_db, window=10)
    check_structure(g, fight_db)
    possible = structurally_reachable(fight_db, 10)
    assert possible.sum() == 101
    assert g.stats["key_poses_reachable"] >= 0.95 * possible.sum()
    assert not np.any(g.key_pose_edge[~possible] >= 0)


def test_fight_graph_is_deterministic(fight_db, fight_graph):
    g, _ = fight_graph
    again = build_motion_graph(fight_db)
    for name in ("node_clip", "node_frame", "edge_src", "edge_dst", "edge_kind", "edge_length", "edge_clip",
                 "edge_start", "edge_end", "edge_to_clip", "edge_to_frame", "edge_align", "key_pose_edge",
                 "key_pose_offset"):
        assert np.array_equal(getattr(g, name), getattr(again, name)), name
    assert g.threshold == again.threshold and g.lost_key_poses == again.lost_key_poses


def test_fight_tiny_threshold_suggests_a_working_one(fight_db):
    with pytest.raises(GraphError) as err:
        build_motion_graph(fight_db, threshold=1e-9)
    msg = str(err.value)
    assert "m^2 per weighted point" in msg and "smallest local minimum" in msg
    assert "automatic threshold would be" in msg
    suggested = float(msg.split("a threshold of ")[1].split()[0])
    g = build_motion_graph(fight_db, threshold=suggested)
    assert g.stats["transitions"] >= 1
    check_structure(g, fight_db)


def test_explicit_threshold_is_kept(fight_db):
    g = build_motion_graph(fight_db, threshold=0.005)
    check_structure(g, fight_db)
    assert g.threshold == 0.005 and g.stats["threshold_rule"] == "given"


@pytest.mark.parametrize("radius", [1, 2, 3, 5, 7])
def test_window_minimum_matches_scipy(radius):
    from scipy import ndimage

    from keypose_addon.core.minima import window_min as _window_min

    x = np.random.default_rng(radius).random((41, 67)).astype(np.float32)
    x[7] = np.inf
    x[:, 30:33] = np.inf
    ref = ndimage.minimum_filter(x, size=2 * radius + 1, mode="constant", cval=np.inf)
    assert np.array_equal(_window_min(x, radius), ref)


def test_threads_and_blocks_do_not_change_the_graph(fight_db, fight_graph):
    g, _ = fight_graph
    calls = []
    other = build_motion_graph(fight_db, workers=1, block=64, col_tile=300, progress=calls.append)
    for name in ("node_clip", "node_frame", "edge_src", "edge_dst", "edge_kind", "edge_start", "edge_end",
                 "edge_to_clip", "edge_to_frame", "edge_align", "key_pose_edge"):
        assert np.array_equal(getattr(g, name), getattr(other, name)), name
    assert len(calls) > 5 and calls == sorted(calls) and calls[-1] == 1.0


def test_full_resolution_graph_is_sane(fight_db):
    g = build_motion_graph(fight_db, stride=1)
    check_structure(g, fight_db)
    assert g.stats["stride"] == 1
    assert g.stats["key_poses_reachable"] >= 0.95 * len(fight_db.key_poses)


def test_minima_memory_bound_keeps_the_smallest(fight_db):
    from keypose_addon.core.minima import scan_minima as _scan_minima
    from keypose_addon.core.windowed import WindowedDistance

    eng = WindowedDistance([fight_db.positions(c) for c in range(len(fight_db.clips))],
                           fight_db.joint_weights, 6, up=fight_db.up, stride=3)
    kw = dict(radius=1, gap=12, ceiling=np.inf, block=64, col_tile=256, progress=None)
    ga, gb, d, smallest, dropped = _scan_minima(eng, **kw)
    ga2, gb2, d2, smallest2, dropped2 = _scan_minima(eng, max_minima=300, **kw)
    assert dropped == 0 and dropped2 > 0 and len(d2) + dropped2 == len(d)
    assert smallest2 == smallest == d.min()
    assert len(d2) <= 2 * 300 + 10 and d2.max() <= np.sort(d)[len(d2) - 1] + 1e-9
    # the minima are symmetric: (i, s) and (s, i) both present
    pairs = set(zip(ga.tolist(), gb.tolist()))
    assert all((b, a) in pairs for a, b in list(pairs)[:500])


def test_best_first_breaks_ties_by_key():
    rng = np.random.default_rng(0)
    key = rng.permutation(1000)
    d = rng.integers(0, 50, 1000).astype(np.float32).astype(float) * 0.37    # float32 values: integer path
    assert np.array_equal(best_first(d, key), np.lexsort((key, d)))
    d = rng.random(1000)                                                      # general floats
    d[::7] = d[0]
    assert np.array_equal(best_first(d, key), np.lexsort((key, d)))


def test_float32_grid_gives_the_float64_graph(fight_db, fight_graph):
    """The float32 GEMMs change distances by ~1e-7 of the window energy:
    the graph (threshold, nodes, transitions) is the float64 one."""
    g, _ = fight_graph
    g64 = build_motion_graph(fight_db, dtype=np.float64)
    assert g64.threshold == pytest.approx(g.threshold, rel=1e-4)
    for name in ("node_clip", "node_frame"):
        assert np.array_equal(getattr(g, name), getattr(g64, name)), name

    def edges(graph):      # transitions are listed best first: the order may differ in the last digit
        return sorted(zip(graph.edge_src.tolist(), graph.edge_dst.tolist(), graph.edge_kind.tolist(),
                          graph.edge_start.tolist(), graph.edge_to_frame.tolist()))
    assert edges(g) == edges(g64)
