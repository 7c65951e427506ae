"""Placement: the motion starts where asked, ends on a target, the root warp stays in its bound."""
import numpy as np
import pytest

from keypose_addon.core import placement as pl
from keypose_addon.core.database import forward_kinematics
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.placement_search import placed_motion, placed_path, placed_sequence, root_track
from keypose_addon.core.search import find_path
from keypose_addon.core.synthesis import synthesize


def test_floor_transforms_compose_and_invert():
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        pose = rng.normal(size=3)
        assert np.allclose(pl.apply(pl.compose(a, b), pose), pl.apply(a, pl.apply(b, pose)))
        T = pl.transform_to(a, b)
        assert np.allclose(pl.apply(T, a), b)


def test_ramp_and_bound_bookkeeping():
    for n in (1, 2, 5, 12, 60, 300):
        w = pl.ramp(n)
        assert np.isclose(w.sum(), 1.0) and np.all(w > 0)
        assert np.isclose(pl.capacity(n), 1.0 / w.max())
    # the rate rises at the start and falls at the end: no jolt at a key pose
    w = pl.ramp(60)
    assert w[0] < w[10] and w[-1] < w[30]


def test_target_make_keeps_the_requested_parts():
    t = pl.Target.make((1.0, 2.0), 90.0, use="POSITION")
    assert t.position == (1.0, 2.0) and t.heading is None
    t = pl.Target.make((1.0, 2.0), 90.0, use="FACING")
    assert t.position is None and np.isclose(t.heading, np.pi / 2)
    with pytest.raises(ValueError):
        pl.Target.make((np.nan, 0.0), 0.0)


@pytest.fixture(scope="module")
def fight(fight_db):
    return fight_db, build_motion_graph(fight_db)


def _end_floor_pose(db, motion, frame=-1):
    pos = forward_kinematics(db.skeleton, motion.rotations[frame][None], motion.translations[frame][None])
    return pl.floor_poses(db, pos)[0]


def _root_floor_and_heading(db, motion):
    pos = forward_kinematics(db.skeleton, motion.rotations, motion.translations)
    return pl.floor_poses(db, pos)


def _random_targets(db, n, seed=0):
    rng = np.random.default_rng(seed)
    first = {}
    for i, kp in enumerate(db.key_poses):
        first.setdefault(kp.type, i)
    keys = sorted(first.values())
    out = []
    for _ in range(n):
        a, b = (int(x) for x in rng.choice(keys, 2, replace=False))
        start = pl.key_pose_floor_pose(db, a)
        r, ang = rng.uniform(0.0, 3.0), rng.uniform(-np.pi, np.pi)
        pos = start[1:] + r * np.array([np.cos(ang), np.sin(ang)])
        out.append((a, b, pl.Target.make(pos, rng.uniform(-180.0, 180.0))))
    return out


def test_fight_set_fifty_random_targets(fight):
    """50 random targets within 3 m, any facing: the end key pose's root within
    5 cm and 5 degrees unless flagged unreachable; the warp measured on the
    output never exceeds the stated bound; foot skate (with foot locking) at
    most +20% of the untargeted motions'; no unrequested types."""
    db, g = fight
    skate_plain, skate_placed, flagged, foreseen = [], [], 0, 0
    bound_m, bound_deg = pl.MAX_STEP_M, pl.MAX_TURN_DEG
    for a, b, target in _random_targets(db, 50):
        path, info = placed_path(g, db, a, b, target)
        placed = synthesize(db, g, [path], placement=pl.Placement(targets=[target]))
        plain = synthesize(db, g, [find_path(g, db, a, b)])
        rep = placed.report["placement"]
        assert placed.report["unspecified_types"] == []
        assert rep["bound"] == {"step_cm_per_frame": 100 * bound_m, "turn_deg_per_frame": bound_deg}
        end = _end_floor_pose(db, placed)
        dist, turn = pl.end_error(end, target)
        foreseen += info.get("simulated_unreachable") == bool(rep["unreachable"])
        # what the report says is left of the miss is what the motion shows
        assert abs(rep["missed"]["distance_cm"] - 100.0 * dist) < 1.0, (rep["missed"], dist)
        assert abs(abs(rep["missed"]["turn_deg"]) - abs(np.degrees(turn))) < 1.0, (rep["missed"], turn)
        if rep["unreachable"]:
            flagged += 1
            assert rep["segments"][0]["reachable"] is False
        else:
            assert dist < 0.05 and abs(np.degrees(turn)) < 5.0, (a, b, target, dist, np.degrees(turn))
        # the warp as the output shows it: against the same path played unwarped
        unwarped = synthesize(db, g, [path], placement=pl.Placement())
        p1, p0 = _root_floor_and_heading(db, placed), _root_floor_and_heading(db, unwarped)
        phi = np.unwrap(p1[:, 0]) - np.unwrap(p0[:, 0])
        assert abs(phi[0]) < 1e-6 and np.allclose(p1[0, 1:], p0[0, 1:], atol=1e-6)   # the start never moves
        turn_steps = np.degrees(np.abs(np.diff(phi)))
        c, s = np.cos(phi[1:]), np.sin(phi[1:])
        d0 = np.diff(p0[:, 1:], axis=0)
        turned = np.column_stack([c * d0[:, 0] - s * d0[:, 1], s * d0[:, 0] + c * d0[:, 1]])
        step = np.linalg.norm(np.diff(p1[:, 1:], axis=0) - turned, axis=1)
        assert turn_steps.max() <= bound_deg + 1e-3
        assert step.max() <= bound_m + 1e-4
        assert step.max() <= rep["correction"]["largest_step_cm"] / 100 + 1e-4
        assert turn_steps.max() <= rep["correction"]["largest_turn_deg"] + 1e-3
        skate_plain.append(plain.report["foot_skate_m_s"])
        skate_placed.append(placed.report["foot_skate_m_s"])
    print(f"\n50 targets: {flagged} flagged unreachable; foot skate {np.mean(skate_plain):.3f} m/s untargeted, "
          f"{np.mean(skate_placed):.3f} m/s placed")
    assert flagged <= 20        # measured: 17 (the search re-scores its best candidates on their root tracks)
    assert foreseen >= 48       # the search's simulated warp says what the real one will do (measured: 50)
    assert np.mean(skate_placed) <= 1.2 * np.mean(skate_plain)


def test_reachable_target_is_hit_exactly_and_the_search_beats_the_plain_path(fight):
    """A target a little off the plain path's end is reached; a target on a
    detour's natural end is found by the search with no correction left."""
    db, g = fight
    a, b = 0, 60
    plain = find_path(g, db, a, b)
    natural = _end_floor_pose(db, synthesize(db, g, [plain], placement=pl.Placement()))
    target = pl.Target.make(natural[1:] + [0.2, -0.1], np.degrees(natural[0]) + 20.0)
    path, info = placed_path(g, db, a, b, target)
    m = synthesize(db, g, [path], placement=pl.Placement(targets=[target]))
    assert m.report["placement"]["unreachable"] == []
    d, t = pl.end_error(_end_floor_pose(db, m), target)
    assert d < 0.01 and abs(np.degrees(t)) < 0.5
    # a target exactly where the plain path ends: that path, nothing to correct
    same = pl.Target.make(natural[1:], np.degrees(natural[0]))
    path2, _ = placed_path(g, db, a, b, same)
    m2 = synthesize(db, g, [path2], placement=pl.Placement(targets=[same]))
    assert m2.report["placement"]["correction"]["distance_cm"] < 1.0
    assert abs(m2.report["placement"]["correction"]["turn_deg"]) < 1.0


def test_start_here_puts_the_start_key_pose_on_the_given_floor_pose(fight):
    db, g = fight
    here = np.array([np.radians(135.0), 2.0, -1.5])
    T = pl.start_placement(db, 3, "here", here)
    m = synthesize(db, g, [find_path(g, db, 3, 40)], placement=pl.Placement(start=T, start_mode="here"))
    assert np.allclose(_end_floor_pose(db, m, 0), here, atol=1e-6)
    # 'source' keeps today's behaviour: the same motion as without a placement
    m0 = synthesize(db, g, [find_path(g, db, 3, 40)])
    ms = synthesize(db, g, [find_path(g, db, 3, 40)], placement=pl.Placement())
    assert np.array_equal(m0.rotations, ms.rotations) and np.array_equal(m0.translations, ms.translations)
    assert ms.report["placement"]["travel"] is None and ms.report["placement"]["unreachable"] == []


def test_sequence_via_targets(fight):
    """Each key pose of a sequence may have its own target; one without a target continues rigidly."""
    db, g = fight
    keys = [0, 40, 80]
    plain = synthesize(db, g, [find_path(g, db, 0, 40)], placement=pl.Placement())
    mid = _end_floor_pose(db, plain)
    t_mid = pl.Target.make(mid[1:] + [0.15, 0.1], np.degrees(mid[0]) - 15.0)
    P = pl.Placement(targets=[t_mid, None])
    paths = placed_sequence(g, db, keys, P)
    m = synthesize(db, g, paths, placement=P)
    rep = m.report["placement"]
    assert len(rep["segments"]) == 2 and rep["segments"][1]["target"] is None
    k = m.key_pose_frames[1]
    d, t = pl.end_error(_end_floor_pose(db, m, k), t_mid)
    assert rep["unreachable"] == [] and d < 0.05 and abs(np.degrees(t)) < 5.0
    # the untargeted last segment keeps its shape: a rigid move of the same paths played unwarped
    placed = _root_floor_and_heading(db, m)[k:]
    unwarped = _root_floor_and_heading(db, synthesize(db, g, paths, placement=pl.Placement()))[k:]
    moved = pl.apply(pl.transform_to(unwarped[0], placed[0]), unwarped)
    assert np.allclose(moved[:, 1:], placed[:, 1:], atol=1e-4)
    assert np.allclose(pl.wrap(moved[:, 0] - placed[:, 0]), 0.0, atol=1e-4)


def test_placed_motion_reports_travel_and_route_matches_the_motion(fight):
    db, g = fight
    target = pl.Target.make(None, 90.0, use="FACING")
    P = pl.Placement(targets=[target])
    paths, m = placed_motion(db, g, [0, 60], P)
    rep = m.report["placement"]
    track, ghost, dist, turn = pl.route(db, m)
    assert len(track) == m.n_frames
    assert np.isclose(dist, rep["travel"]["distance_m"], atol=1e-3)
    assert np.isclose(turn, rep["travel"]["turn_deg"], atol=0.02)
    if not rep["unreachable"]:
        assert abs(rep["end"]["heading_deg"] - 90.0) < 0.01


def test_root_track_follows_the_synthesised_root(fight):
    """The search's laid-out root track (no synthesis) stays within a few cm of
    the played motion's root on the floor, frame for frame, transitions included."""
    db, g = fight
    worst = 0.0
    for a, b, target in _random_targets(db, 8):
        path, _ = placed_path(g, db, a, b, target)
        assert path.transitions >= 1
        track, feet, _ = root_track(g, db, path.segments, pl.IDENTITY, path.target_frames)
        played = synthesize(db, g, [path], placement=pl.Placement())
        floor = pl.floor_poses(db, forward_kinematics(db.skeleton, played.rotations, played.translations))
        assert len(track) == len(floor) and feet.shape[0] == len(floor)
        worst = max(worst, float(np.abs(floor[:, 1:] - track[:, 1:]).max()))
    assert worst < 0.08, worst
