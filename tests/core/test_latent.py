"""Latent map of key poses and the detail queries, on the real fight set."""
from collections import Counter
import warnings

import numpy as np
import pytest

from keypose_addon.core import latent, postures
from keypose_addon.core.alignment import pairwise_posture_distance
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton
from keypose_addon.core.graph import MotionGraph


def knn_vote(points_or_dist, labels, k=5, precomputed=False):
    """Leave-one-out k-NN type vote: fraction of points whose k nearest others
    (majority, ties to the nearest) share their label."""
    labels = np.asarray(labels)
    if precomputed:
        d = np.array(points_or_dist, dtype=float)
    else:
        x = np.asarray(points_or_dist, dtype=float)
        d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    nn = np.argsort(d, axis=1, kind="stable")[:, :k]
    pred = [Counter(labels[row]).most_common(1)[0][0] for row in nn]
    return float(np.mean(np.asarray(pred) == labels))


@pytest.fixture(scope="module")
def fight_map(fight_db):
    return latent.build_latent_map(fight_db)


def test_map_covers_all_key_poses_in_unit_square(fight_db, fight_map):
    m = fight_map
    assert m.coords.shape == (len(fight_db.key_poses), 2)
    assert list(m.key_poses) == list(range(len(fight_db.key_poses)))
    assert m.types == [kp.type for kp in fight_db.key_poses]
    assert np.all(m.coords >= m.margin - 1e-9) and np.all(m.coords <= 1 - m.margin + 1e-9)
    # the configuration fills the square along its wider axis
    extent = m.coords.max(axis=0) - m.coords.min(axis=0)
    assert extent.max() == pytest.approx(1 - 2 * m.margin)


def test_map_neighbours_share_the_type(fight_db, fight_map):
    types = [kp.type for kp in fight_db.key_poses]
    acc = knn_vote(fight_map.coords, types)
    assert acc >= 0.80, f"5-NN type vote on the map only {acc:.2f}"
    # the 2D map keeps most of what the full posture distance knows
    full = knn_vote(fight_map.distances, types, precomputed=True)
    assert acc >= full - 0.10


def test_static_root_ancestor_does_not_count(fight_db):
    # joint_Root sits at the origin while Hips travel: two copies of one pose
    # in different places must be at distance 0.
    w = fight_db.joint_weights
    assert w[0] == 0.0 and np.all(w[1:] == fight_db.joint_weights[1:])


def test_stress_is_reported_and_sane(fight_map):
    assert 0.02 < fight_map.stress < 0.35
    # it is Kruskal stress-1 of the unnormalised embedding
    x = (fight_map.coords - 0.5) * fight_map.scale
    assert latent.kruskal_stress(fight_map.distances, x) == pytest.approx(fight_map.stress, rel=1e-6)


def test_sqrt_distance_is_what_mds_fits(fight_db, fight_map):
    d = latent.key_pose_distances(fight_db)
    assert np.allclose(fight_map.distances, np.sqrt(d))
    assert np.allclose(d, d.T) and np.all(np.diag(d) == 0)


def test_sqrt_distance_is_a_metric(fight_map):
    # why MDS runs on sqrt(D): it obeys the triangle inequality
    s = fight_map.distances
    # s[i, j] <= s[i, k] + s[k, j] for all i, j, k
    worst = (s[:, None, :] - (s[:, :, None] + s[None, :, :])).max()
    assert worst < 1e-6
    # ... which D itself does not
    d = s ** 2
    assert (d[:, None, :] - (d[:, :, None] + d[None, :, :])).max() > 0.5


def test_map_is_deterministic(fight_db, fight_map):
    again = latent.build_latent_map(fight_db)
    assert np.array_equal(again.coords, fight_map.coords)
    assert again.stress == fight_map.stress


def test_no_future_warnings_from_sklearn(fight_db):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        latent.build_latent_map(fight_db, types=["punch", "kick"])


def test_per_type_maps(fight_db):
    for t in fight_db.types:
        m = latent.build_latent_map(fight_db, types=t)
        n = sum(kp.type == t for kp in fight_db.key_poses)
        assert len(m) == n and set(m.types) == {t}
        assert all(fight_db.key_poses[k].type == t for k in m.key_poses)
        assert np.all((m.coords >= 0) & (m.coords <= 1))
        assert 0 <= m.stress < 0.4
    with pytest.raises(ValueError, match="no key poses of type 'jump'"):
        latent.build_latent_map(fight_db, types=["jump"])


def test_nearest_matches_brute_force(fight_map):
    rng = np.random.default_rng(1)
    queries = rng.uniform(0, 1, size=(300, 2))
    for u, v in queries:
        d = np.hypot(fight_map.coords[:, 0] - u, fight_map.coords[:, 1] - v)
        k, dist = fight_map.nearest(u, v, return_distance=True)
        assert k == fight_map.key_poses[np.argmin(d)]
        assert dist == pytest.approx(d.min())
    u, v = fight_map.coords[7]
    assert fight_map.nearest(u, v) == fight_map.key_poses[7]
    # nothing within the pick radius -> -1
    assert fight_map.nearest(-5.0, -5.0, max_distance=0.01) == -1
    idx, dist = fight_map.nearest_k(0.5, 0.5, 5)
    d = np.hypot(fight_map.coords[:, 0] - 0.5, fight_map.coords[:, 1] - 0.5)
    assert list(idx) == list(fight_map.key_poses[np.argsort(d)[:5]])
    assert np.all(np.diff(dist) >= 0)


def test_nearby_postures_respects_neighbourhood(fight_db):
    offsets = fight_db.clip_offsets
    for k in (0, 5, 30, 60, 100):
        res = postures.nearby_postures(fight_db, k, count=8, neighbourhood=15)
        assert len(res) == 8
        kp = fight_db.key_poses[k]
        dists = [r.distance for r in res]
        assert dists == sorted(dists)
        for a in range(len(res)):
            assert res[a].global_frame == offsets[res[a].clip] + res[a].row
            # not the key pose itself (nor its neighbourhood)
            assert not (res[a].clip == kp.clip and abs(res[a].row - kp.row) < 15)
            for b in range(a):
                if res[a].clip == res[b].clip:
                    assert abs(res[a].row - res[b].row) >= 15
        # truly the nearest: brute force over the allowed frames
        w = fight_db.joint_weights
        all_pos = fight_db.all_positions()
        d = np.sqrt(pairwise_posture_distance(fight_db.positions(kp.clip)[kp.row][None], all_pos, w,
                                              up=fight_db.up)[0])
        assert res[0].distance == pytest.approx(
            d[np.array([not (c == kp.clip and abs(f - kp.row) < 15)
                        for c in range(len(fight_db.clips))
                        for f in range(fight_db.clips[c].n_frames)])].min())


def test_nearby_postures_include_self(fight_db):
    res = postures.nearby_postures(fight_db, 42, count=3, include_self=True)
    kp = fight_db.key_poses[42]
    assert (res[0].clip, res[0].row, res[0].key_pose) == (kp.clip, kp.row, 42)
    assert res[0].distance == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="does not exist"):
        postures.nearby_postures(fight_db, 10_000)


def test_nearby_postures_finds_same_type_from_other_clips(fight_db):
    # the nearest postures of a punch are punches: punch frames of either punch clip
    punches = [k for k, kp in enumerate(fight_db.key_poses) if kp.type == "punch"]
    res = postures.nearby_postures(fight_db, punches[0], count=4)
    names = {fight_db.clips[r.clip].name for r in res}
    assert all("punch" in n for n in names)


def _graph_over(db, spans):
    """A MotionGraph whose kept clip edges are the given (clip, start, end)."""
    n = len(spans)
    arr = lambda v, dt=np.int64: np.asarray(v, dtype=dt)
    return MotionGraph(
        window=10, threshold=1.0, node_clip=arr([c for c, _, _ in spans] * 2),
        node_frame=arr([s for _, s, _ in spans] + [e for _, _, e in spans]),
        edge_src=arr(range(n)), edge_dst=arr(range(n, 2 * n)), edge_kind=arr([0] * n),
        edge_length=arr([e - s for _, s, e in spans]), edge_clip=arr([c for c, _, _ in spans]),
        edge_start=arr([s for _, s, _ in spans]), edge_end=arr([e for _, _, e in spans]),
        edge_to_clip=arr([-1] * n), edge_to_frame=arr([-1] * n), edge_align=np.zeros((n, 3)),
        key_pose_edge=arr([-1] * len(db.key_poses)), key_pose_offset=arr([-1] * len(db.key_poses)))


def test_nearby_postures_on_graph_edges_only(fight_db):
    spans = [(1, 10, 120), (2, 30, 200), (5, 0, 100)]
    g = _graph_over(fight_db, spans)
    res = postures.nearby_postures(fight_db, 3, count=6, graph=g)
    assert res
    for r in res:
        assert any(c == r.clip and s <= r.row < e for c, s, e in spans)
    frames = postures.graph_frames(g, fight_db)
    assert len(frames) == sum(e - s for _, s, e in spans)


def test_target_forward_hand_ranks_punch_above_stance(fight_db):
    n = len(fight_db.key_poses)

    def mean_rank(target, t):
        res = postures.postures_for_target(fight_db, "Hand_R", target, count=n)
        ranks = [r.rank for r in res if fight_db.key_poses[r.key_pose].type in ("punch", "stance")]
        kinds = [fight_db.key_poses[r.key_pose].type for r in res
                 if fight_db.key_poses[r.key_pose].type in ("punch", "stance")]
        # rank among punches and stances only
        pos = {kind: [i for i, kk in enumerate(kinds) if kk == kind] for kind in ("punch", "stance")}
        return np.mean(pos[t]), res

    near_p, _ = mean_rank((0.15, -0.05, 1.15), "punch")
    far_p, res = mean_rank((0.55, -0.10, 1.22), "punch")
    far_s, _ = mean_rank((0.55, -0.10, 1.22), "stance")
    assert far_p < far_s, "a forward hand target must rank punches above stances"
    assert far_p < near_p, "moving the target forward must move punches up"
    # results: sorted, distinct colours, consistent geometry
    assert [r.rank for r in res] == list(range(n))
    assert all(res[i].error <= res[i + 1].error for i in range(n - 1))
    assert len({r.colour for r in res[:8]}) == 8
    top = res[0]
    assert top.distance == pytest.approx(np.linalg.norm(np.subtract(top.position, (0.55, -0.10, 1.22))))


def test_character_frame_forward_is_walking_direction(fight_db):
    # walking forward, the pelvis heading points along the travel
    c = [i for i, clip in enumerate(fight_db.clips) if clip.name.endswith("walk_normal_001")][0]
    pos = fight_db.positions(c)
    origin, forward, left, up = postures.character_frames(fight_db, pos)
    travel = origin[-1] - origin[0]
    travel /= np.linalg.norm(travel)
    assert np.mean(forward, axis=0) @ travel > 0.9
    assert np.allclose(origin[:, fight_db.up], 0)
    assert np.allclose(np.einsum("ij,ij->i", forward, left), 0)
    # walking backward: heading opposite to the travel
    c = [i for i, clip in enumerate(fight_db.clips) if clip.name.endswith("walk-back_normal_001")][0]
    origin, forward, _, _ = postures.character_frames(fight_db, fight_db.positions(c))
    travel = origin[-1] - origin[0]
    assert np.mean(forward, axis=0) @ (travel / np.linalg.norm(travel)) < -0.9


def test_target_facing_and_frames(fight_db):
    # asking the upper body to face sideways changes the ranking, and the
    # reported facing error is that of the returned posture
    res = postures.postures_for_target(fight_db, "Hand_R", (0.4, 0.0, 1.2), facing=90.0, count=5)
    res0 = postures.postures_for_target(fight_db, "Hand_R", (0.4, 0.0, 1.2), facing=0.0, count=5)
    assert np.mean([r.facing_error for r in res]) > np.mean([r.facing_error for r in res0])
    allf = postures.postures_for_target(fight_db, 13, (0.4, 0.0, 1.2), count=3, frames="all")
    assert allf[0].distance <= res0[0].distance + 1e-12    # more candidates, never worse
    with pytest.raises(KeyError):
        postures.postures_for_target(fight_db, "Hand_X", (0.4, 0.0, 1.2))


def _tiny_db(n_kp):
    sk = Skeleton(names=("root", "a", "b"), parents=[-1, 0, 1], offsets=[[0, 0, 1], [0, 0.5, 0], [0, 0.5, 0]])
    rng = np.random.default_rng(0)
    rot = rng.normal(size=(40, 3, 4))
    clip = Clip("c", rot)
    kps = [KeyPose(0, 5 * i, "t" if i % 2 else "u") for i in range(n_kp)]
    return MotionDatabase(sk, [clip], kps)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_small_maps(n):
    db = _tiny_db(n)
    m = latent.build_latent_map(db)
    assert m.coords.shape == (n, 2)
    assert np.all((m.coords >= 0) & (m.coords <= 1))
    assert m.nearest(*m.coords[-1]) == n - 1


def test_empty_database_message():
    db = _tiny_db(0)
    with pytest.raises(ValueError, match="mark key poses"):
        latent.build_latent_map(db)


def test_map_view_zoom_keeps_the_point_under_the_cursor():
    from keypose_addon.core.latent import MapView
    whole = MapView()
    assert whole.zoom == 1.0 and whole.to_map(0.3, 0.7) == (0.3, 0.7)
    v = whole.zoomed(4.0, 0.3, 0.7)
    assert v.zoom == pytest.approx(4.0)
    assert v.to_map(0.3, 0.7) == pytest.approx((0.3, 0.7))          # the map point under (0.3, 0.7) stays
    x, y = v.to_image(*v.to_map(0.9, 0.1))
    assert (float(x), float(y)) == pytest.approx((0.9, 0.1))
    # at the map's edge the view stops at the border instead of showing outside
    edge = whole.zoomed(8.0, 0.0, 0.0)
    assert (edge.u0, edge.v0) == (0.0, 0.0) and edge.size == pytest.approx(1 / 8)
    # zooming out past the whole map is the whole map; in is capped
    assert v.zoomed(0.01).zoom == 1.0 and (v.zoomed(0.01).u0, v.zoomed(0.01).v0) == (0.0, 0.0)
    assert whole.zoomed(1000.0).zoom == MapView.MAX_ZOOM
    c = MapView.around((0.62, 0.41), 2.5)
    assert c.centre == pytest.approx((0.62, 0.41)) and c.zoom == pytest.approx(2.5)
