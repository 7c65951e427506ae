"""Property-based tests (hypothesis) of the core on small random synthetic
databases: alignment invariances, motion-graph invariants, valid walks, and
synthesis frame counts / endpoint poses.

Written for hypothesis 6.67 (Debian 12) as well as the newest: only
``given``/``settings``/``st.integers``/``st.floats``/``st.sampled_from``/
``st.lists``/``assume``, ``deadline=None``, modest ``max_examples``.
Random arrays come from numpy generators seeded by hypothesis integers, so
every failure prints a reproducible seed.
"""
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.sparse import csgraph
from scipy.spatial.transform import Rotation

from keypose_addon.core.alignment import apply_floor_transform, pairwise_posture_distance, posture_distance
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton, forward_kinematics
from keypose_addon.core.graph import CLIP_EDGE, TRANSITION_EDGE, GraphError, build_motion_graph
from keypose_addon.core.search import PathError, find_path
from tests.core.graph_checks import assert_key_poses_mapped
from keypose_addon.core.synthesis import synthesize

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
GRAPHS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])

seeds = st.integers(min_value=0, max_value=2**31 - 1)
ups = st.sampled_from([0, 1, 2])
angles = st.floats(min_value=-np.pi, max_value=np.pi, allow_nan=False)
shifts = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)


# ---------------------------------------------------------------------------
# alignment
# ---------------------------------------------------------------------------
def cloud(rng, n):
    return rng.normal(scale=0.5, size=(n, 3))


@FAST
@given(seed=seeds, up=ups, theta=angles, x0=shifts, z0=shifts, n=st.integers(2, 12))
def test_distance_is_invariant_to_floor_transforms_of_either_cloud(seed, up, theta, x0, z0, n):
    rng = np.random.default_rng(seed)
    p, q = cloud(rng, n), cloud(rng, n)
    w = rng.uniform(0.1, 2.0, n)
    d, *_ = posture_distance(p, q, w, up=up)
    d_q, *_ = posture_distance(p, apply_floor_transform(q, theta, x0, z0, up=up), w, up=up)
    d_p, *_ = posture_distance(apply_floor_transform(p, theta, x0, z0, up=up), q, w, up=up)
    tol = 1e-8 * (1 + d)
    assert abs(d_q - d) <= tol and abs(d_p - d) <= tol
    # symmetric, non-negative, zero on itself
    d_rev, *_ = posture_distance(q, p, w, up=up)
    assert abs(d_rev - d) <= tol and d >= 0
    assert posture_distance(p, p, w, up=up)[0] <= 1e-9


@FAST
@given(seed=seeds, up=ups, theta=angles, x0=shifts, z0=shifts, n=st.integers(2, 12))
def test_alignment_recovers_the_transform_and_is_optimal(seed, up, theta, x0, z0, n):
    rng = np.random.default_rng(seed)
    p = cloud(rng, n)
    w = rng.uniform(0.1, 2.0, n)
    # a posture moved on the floor is recognised as the same posture
    q = apply_floor_transform(p, theta, x0, z0, up=up)
    d, th, a, b = posture_distance(p, q, w, up=up)
    assert d <= 1e-8
    assert np.abs(apply_floor_transform(q, th, a, b, up=up) - p).max() <= 1e-6
    # for any other pair: D is the weighted sum at the returned transform, and no other transform is better
    q = cloud(rng, n)
    d, th, a, b = posture_distance(p, q, w, up=up)
    at = (w * ((p - apply_floor_transform(q, th, a, b, up=up)) ** 2).sum(axis=1)).sum()
    assert abs(at - d) <= 1e-8 * (1 + d)
    for _ in range(5):
        t2 = rng.uniform(-np.pi, np.pi), *rng.normal(scale=0.5, size=2)
        other = (w * ((p - apply_floor_transform(q, *t2, up=up)) ** 2).sum(axis=1)).sum()
        assert other >= d - 1e-9 * (1 + d)


@FAST
@given(seed=seeds, up=ups, m=st.integers(1, 5), k=st.integers(1, 5), n=st.integers(2, 8))
def test_pairwise_equals_single_distances(seed, up, m, k, n):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(m, n, 3))
    Q = rng.normal(size=(k, n, 3))
    w = rng.uniform(0.1, 2.0, n)
    D = pairwise_posture_distance(P, Q, w, up=up)
    single = np.array([[posture_distance(P[i], Q[j], w, up=up)[0] for j in range(k)] for i in range(m)])
    np.testing.assert_allclose(D, single, rtol=1e-7, atol=1e-7)


# ---------------------------------------------------------------------------
# small random databases
# ---------------------------------------------------------------------------
SKELETON = Skeleton(names=("Hips", "Thigh", "Shin", "Arm", "Hand"), parents=[-1, 0, 1, 0, 3],
                    offsets=[[0, 0, 1.0], [0.1, 0, 0], [0, 0, -0.5], [0, 0, 0.5], [0.3, 0, 0]])
TYPES = ("stance", "punch", "kick")


def random_db(seed, n_clips, frames, n_keys):
    """Swinging clips (random period, phase, amplitude, noise, heading) with
    random key poses of three types."""
    rng = np.random.default_rng(seed)
    clips = []
    for c in range(n_clips):
        n = int(frames + rng.integers(-10, 10))
        t = np.arange(n)
        period = rng.uniform(18, 40)
        amp = rng.uniform(0.4, 0.9)
        ang = amp * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
        rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, 5, 1))
        heading = rng.uniform(-np.pi, np.pi)
        rot[:, 0] = Rotation.from_rotvec(np.c_[0 * t, 0 * t, heading + 0.01 * t]).as_quat()
        rot[:, 1] = Rotation.from_rotvec(np.c_[ang, 0 * t, 0 * t]).as_quat()
        rot[:, 2] = Rotation.from_rotvec(np.c_[0.5 * np.abs(ang), 0 * t, 0 * t]).as_quat()
        rot[:, 3] = Rotation.from_rotvec(np.c_[0 * t, -ang, 0 * t]).as_quat()
        rot[:, 4] = Rotation.from_rotvec(rng.normal(scale=0.05, size=(n, 3))).as_quat()
        trans = np.zeros((n, 5, 3))
        trans[:, 0, :2] = rng.normal(size=2) + np.c_[0.02 * t, 0.005 * t]
        clips.append(Clip(f"clip{c}", rot, trans))
    key_poses = []
    for i in range(n_keys):
        c = int(rng.integers(n_clips))
        f = int(rng.integers(clips[c].n_frames))
        key_poses.append(KeyPose(c, f, TYPES[i % 3], f"{TYPES[i % 3]}.{i:03d}"))
    # one key pose per frame (the glue guarantees it)
    seen, unique = set(), []
    for kp in key_poses:
        if (kp.clip, kp.row) not in seen:
            seen.add((kp.clip, kp.row))
            unique.append(kp)
    return MotionDatabase(SKELETON, clips, unique)


db_args = dict(seed=seeds, n_clips=st.integers(1, 3), frames=st.integers(50, 110), n_keys=st.integers(2, 9),
               window=st.sampled_from([2, 4, 6, 8]))


def built(seed, n_clips, frames, n_keys, window, threshold=None):
    db = random_db(seed, n_clips, frames, n_keys)
    try:
        g = build_motion_graph(db, window=window, threshold=threshold)
    except GraphError as exc:
        # the documented failure: no loop of transitions; the message says what to change
        assert "threshold" in str(exc) and "window" in str(exc)
        assume(False)
    return db, g


def check_graph(db, g):
    n = g.n_nodes
    assert n > 0 and g.n_edges > 0
    assert np.all(g.edge_length > 0), "every edge has a positive length"
    assert np.all((g.edge_src >= 0) & (g.edge_src < n) & (g.edge_dst >= 0) & (g.edge_dst < n))
    assert set(np.unique(g.edge_kind)) <= {CLIP_EDGE, TRANSITION_EDGE}
    n_comp, _ = csgraph.connected_components(g.adjacency(), directed=True, connection="strong")
    assert n_comp == 1, "the kept graph is strongly connected"
    trans = g.edge_kind == TRANSITION_EDGE
    assert np.all(g.edge_length[trans] == g.window)
    clip_e = g.edge_kind == CLIP_EDGE
    assert np.array_equal(g.edge_length[clip_e], (g.edge_end - g.edge_start)[clip_e])
    lengths = np.array([c.n_frames for c in db.clips])
    assert np.all(g.edge_end <= lengths[g.edge_clip]) and np.all(g.edge_start >= 0)
    assert_key_poses_mapped(g, db)
    assert g.stats["key_poses_reachable"] == int(np.sum(g.key_pose_edge >= 0))
    assert np.isfinite(g.threshold) and g.threshold > 0


@GRAPHS
@given(**db_args)
def test_graph_invariants(seed, n_clips, frames, n_keys, window):
    db, g = built(seed, n_clips, frames, n_keys, window)
    check_graph(db, g)


@GRAPHS
@given(**db_args, scale=st.floats(min_value=0.5, max_value=20.0))
def test_graph_invariants_at_a_given_threshold(seed, n_clips, frames, n_keys, window, scale):
    db, g = built(seed, n_clips, frames, n_keys, window)
    db2, g2 = built(seed, n_clips, frames, n_keys, window, threshold=g.threshold * scale)
    check_graph(db2, g2)
    # the caps keep the graph linear in the data whatever the threshold:
    # at most max_per_segment transitions leave each run of `segment` rows
    st2 = g2.stats
    runs = sum(-(-c.n_frames // st2["segment"]) for c in db2.clips)
    assert st2["transitions"] <= st2["max_per_segment"] * runs


def check_walk(db, g, res):
    kpa, kpb = db.key_poses[res.start], db.key_poses[res.end]
    segs = res.segments
    assert segs and segs[0].clip == kpa.clip and segs[0].start == kpa.row
    assert segs[-1].clip == kpb.clip and segs[-1].end == kpb.row + 1
    for s, t in zip(segs[:-1], segs[1:]):
        nxt = (s.to_clip, s.to_end) if s.is_transition else (s.clip, s.end)
        assert (t.clip, t.start) == nxt, "every piece continues where the previous one left"
    inner = [e for e in res.edges if e >= 0]
    for e, f in zip(inner[:-1], inner[1:]):
        assert g.edge_dst[e] == g.edge_src[f], "consecutive edges share a node"
    for e in inner:
        assert 0 <= e < g.n_edges
    assert res.frames == sum(s.length for s in segs)
    assert res.transitions == sum(bool(s.is_transition) for s in segs)
    lengths = np.array([c.n_frames for c in db.clips])
    for s in segs:
        assert 0 <= s.start < s.end <= lengths[s.clip]


@GRAPHS
@given(**db_args, pick=st.lists(st.integers(0, 100), min_size=2, max_size=2), avoid=st.booleans(),
       timed=st.sampled_from([None, 0.7, 1.5]))
def test_found_paths_are_walks_and_synthesis_hits_the_endpoints(seed, n_clips, frames, n_keys, window, pick,
                                                              avoid, timed):
    db, g = built(seed, n_clips, frames, n_keys, window)
    a, b = (p % len(db.key_poses) for p in pick)
    try:
        res = find_path(g, db, a, b, avoid_unspecified=avoid)
    except PathError as exc:
        # only for key poses the graph lost, and the message names the key pose
        assert {a, b} & set(g.lost_key_poses)
        assert db.key_poses[a].label in str(exc) or db.key_poses[b].label in str(exc)
        return
    check_walk(db, g, res)
    if timed is not None:
        want = max(2, int(res.frames * timed))
        res = find_path(g, db, a, b, avoid_unspecified=avoid, frames=want)
        check_walk(db, g, res)
        assert res.output_frames == want
    m = synthesize(db, g, res)
    assert m.rotations.shape == (res.output_frames, SKELETON.n_joints, 4)
    assert m.translations.shape == (res.output_frames, SKELETON.n_joints, 3)
    assert np.all(np.isfinite(m.rotations)) and np.all(np.isfinite(m.translations))
    assert m.report["frames"] == res.output_frames
    pos = forward_kinematics(db.skeleton, m.rotations, m.translations)
    kpa, kpb = db.key_poses[a], db.key_poses[b]
    # the first frame is the start key pose in place; the last the end key pose up to a floor transform
    assert np.abs(pos[0] - db.positions(kpa.clip)[kpa.row]).max() <= 1e-3
    d, *_ = posture_distance(pos[-1], db.positions(kpb.clip)[kpb.row], np.ones(SKELETON.n_joints), up=db.up)
    assert d <= 1e-5


@pytest.mark.parametrize("seed", [0, 1])
def test_a_database_without_loops_fails_with_the_documented_error(seed):
    db = random_db(seed, 1, 12, 2)
    with pytest.raises(GraphError, match=r"no transitions under threshold .*window 8"):
        build_motion_graph(db, window=8)
