"""Synthesis: endpoint poses, blends (slerp, ease), root alignment, ancestors
at rest, timing, sequences; and the fight set's 56 pairs end to end."""
import itertools
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core import graph as graph_module
from keypose_addon.core import synthesis as synthesis_module
from keypose_addon.core.alignment import apply_floor_transform, floor_axes, posture_distance
from keypose_addon.core.bvh import Y_UP_TO_Z_UP
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton, forward_kinematics
from keypose_addon.core.quality import detect_pops, frame_jumps, source_stats
from keypose_addon.core.search import find_path, plan_sequence
from keypose_addon.core.synthesis import Motion, ease, slerp, synthesize

from tests.core.test_search import make_graph

NAMES = ["joint_Root", "Hips", "Spine", "Head", "UpperLeg_L", "Foot_L", "UpperLeg_R", "Foot_R",
         "UpperArm_L", "Hand_L"]
PARENTS = [-1, 0, 1, 2, 1, 4, 1, 6, 2, 8]
# BVH-like: Y-up offsets, the Y-up -> Z-up conversion in the world matrix
OFFSETS = [[0, 0, 0], [0, 0.9, 0], [0, 0.2, 0], [0, 0.4, 0], [0.1, -0.05, 0], [0, -0.8, 0],
           [-0.1, -0.05, 0], [0, -0.8, 0], [0.2, 0.3, 0], [0.5, 0, 0]]


def skeleton():
    w = np.eye(4)
    w[:3, :3] = Y_UP_TO_Z_UP
    return Skeleton(names=NAMES, parents=PARENTS, offsets=OFFSETS, world_matrix=w)


def walking_clip(name, n, phase, heading, turn, speed=0.03, root_rot_deg=25.0, root_loc=(0.3, 0, -0.2)):
    """Smooth motion: limbs swing sinusoidally, the hips travel along a curve
    (Y-up file space), a constant non-rest joint_Root above them."""
    t = np.arange(n)
    J = len(NAMES)
    euler = np.zeros((n, J, 3))
    swing = np.sin(0.2 * t + phase)
    euler[:, 4, 0] = 30 * swing
    euler[:, 6, 0] = -30 * swing
    euler[:, 5, 0] = 10 * np.cos(0.2 * t + phase)
    euler[:, 8, 2] = 40 + 20 * np.sin(0.15 * t + 2 * phase)
    euler[:, 2, 1] = 10 * np.sin(0.1 * t + phase)
    yaw = heading + turn * t
    euler[:, 1, 1] = np.degrees(yaw)
    euler[:, 0, 1] = root_rot_deg
    rot = Rotation.from_euler("XYZ", euler.reshape(-1, 3), degrees=True).as_quat().reshape(n, J, 4)
    trans = np.zeros((n, J, 3))
    step = speed * np.stack([np.sin(yaw), np.zeros(n), np.cos(yaw)], axis=1)
    trans[:, 1] = np.cumsum(step, axis=0)
    trans[:, 1, 1] = 0.02 * np.sin(0.4 * t)
    trans[:, 0] = root_loc
    return Clip(name, rot, trans, fps=30.0)


@pytest.fixture(scope="module")
def synth():
    clips = [walking_clip("walk_a", 60, 0.0, 0.0, 0.01),
             walking_clip("walk_b", 50, 1.3, 2.0, -0.02, root_loc=(-1.0, 0, 2.0)),
             walking_clip("walk_c", 45, 2.5, -1.0, 0.015, root_rot_deg=-60.0)]
    kps = [KeyPose(0, 5, "stance", "stance"), KeyPose(0, 40, "step", "step"),
           KeyPose(1, 30, "punch", "punch"), KeyPose(2, 25, "kick", "kick"),
           KeyPose(1, 3, "guard", "guard")]
    db = MotionDatabase(skeleton(), clips, kps)
    assert NAMES[db.root] == "Hips"
    # A_20 -> B_12, B_40 -> C_15, C_30 -> A_3: a ring, window 8
    g = make_graph(db, [(0, 20, 1, 12), (1, 40, 2, 15), (2, 30, 0, 8), (0, 50, 1, 9)], window=8)
    return db, g


def fk(db, motion):
    """World positions of the output; the root's ancestors (written at rest,
    their motion baked into the root) are left out, as in ``body``."""
    return body(db, forward_kinematics(db.skeleton, motion.rotations, motion.translations))


def body(db, positions):
    """Joints from the root down (drops the root's ancestors)."""
    return positions[..., db.root:, :]


def src_pos(db, clip):
    return body(db, db.positions(clip))


def aligned_error(p, q, w, up):
    """Max joint distance after the best 2D rigid alignment of q onto p."""
    _, th, x0, z0 = posture_distance(p, q, w, up)
    return float(np.linalg.norm(p - apply_floor_transform(q, th, x0, z0, up), axis=-1).max())


def test_endpoints_and_ancestors_at_rest(synth):
    db, g = synth
    res = find_path(g, db, 0, 3)        # stance (clip a) -> kick (clip c) via b
    assert res.transitions == 2
    m = synthesize(db, g, res)
    assert isinstance(m, Motion)
    assert m.rotations.shape == (res.frames, len(NAMES), 4) and m.translations.shape == (res.frames, len(NAMES), 3)
    pos = fk(db, m)
    a, b = db.key_poses[0], db.key_poses[3]
    # first frame: key pose A where it stands in the source
    assert np.abs(pos[0] - src_pos(db, a.clip)[a.row]).max() <= 1e-3
    # last frame: key pose B after the root alignment
    assert aligned_error(pos[-1], src_pos(db, b.clip)[b.row], db.joint_weights[db.root:], db.up) <= 1e-3
    # joint_Root (ancestor of Hips) at rest although the source rotates and moves it
    np.testing.assert_allclose(m.rotations[:, 0], np.tile([0, 0, 0, 1.0], (res.frames, 1)), atol=1e-12)
    np.testing.assert_allclose(m.translations[:, 0], 0.0, atol=1e-12)
    assert m.report["frames"] == res.frames
    assert m.report["from"] == "stance" and m.report["to"] == "kick"
    assert [s["clip"] for s in m.report["segments"] if not s["transition"]] == ["walk_a", "walk_b", "walk_c"]
    import json
    json.dumps(m.report)


def test_clip_pieces_replay_source_rigidly(synth):
    """Between transitions every frame is the source frame moved by one 2D transform."""
    db, g = synth
    res = find_path(g, db, 0, 3)
    m = synthesize(db, g, res)
    pos = fk(db, m)
    row = 0
    for sg in res.segments:
        if not sg.is_transition:
            src = src_pos(db, sg.clip)[sg.start:sg.end].reshape(-1, 3)
            out = pos[row:row + sg.length].reshape(-1, 3)
            w = np.tile(db.joint_weights[db.root:], sg.length)
            assert aligned_error(out, src, w, db.up) <= 1e-6
        row += sg.length


def test_root_trajectory_continuous_in_position_and_heading(synth):
    db, g = synth
    m = synthesize(db, g, find_path(g, db, 0, 3))
    pos = fk(db, m)
    hips = pos[:, 0]
    step = np.linalg.norm(np.diff(hips, axis=0), axis=1)
    src_step = max(np.linalg.norm(np.diff(src_pos(db, c)[:, 0], axis=0), axis=1).max()
                   for c in range(len(db.clips)))
    assert step.max() <= 1.5 * src_step
    # heading: the world rotation of the hips about the vertical axis changes smoothly
    r = Rotation.from_quat(m.rotations[:, 1])      # ancestors at rest: local = world up to a constant
    rel = (r[:-1].inv() * r[1:]).magnitude()
    assert np.degrees(rel).max() < 5.0


def large_angle_db():
    """Two still clips whose spine differs by 160 degrees."""
    n = 30
    J = len(NAMES)
    rot_a = np.tile([0, 0, 0, 1.0], (n, J, 1))
    rot_b = rot_a.copy()
    rot_b[:, 2] = Rotation.from_euler("z", 160, degrees=True).as_quat()
    trans = np.zeros((n, J, 3))
    clips = [Clip("still_a", rot_a, trans), Clip("still_b", rot_b, trans)]
    kps = [KeyPose(0, 2, "a", "a"), KeyPose(1, 25, "b", "b")]
    db = MotionDatabase(skeleton(), clips, kps)
    return db, make_graph(db, [(0, 10, 1, 15)], window=10)


def test_large_angle_blend_is_slerp_with_kovar_ease():
    db, g = large_angle_db()
    res = find_path(g, db, 0, 1)
    assert res.transitions == 1
    m = synthesize(db, g, res, blend_mode="crossfade")
    start = next(i for i, s in enumerate(res.segments) if s.is_transition)
    row = sum(s.length for s in res.segments[:start])
    k = g.window
    spine = Rotation.from_quat(m.rotations[row:row + k, 2])
    angle = np.degrees(spine.magnitude())
    alpha = 2 * ((np.arange(k) + 1) / k) ** 3 - 3 * ((np.arange(k) + 1) / k) ** 2 + 1
    np.testing.assert_allclose(alpha, ease(k))
    # slerp: the angle from the outgoing pose grows exactly with (1 - alpha)
    np.testing.assert_allclose(angle, 160 * (1 - alpha), atol=0.05)
    assert m.transition_frames[row:row + k - 1].all()


def test_per_component_lerp_would_fail_the_large_angle_test(monkeypatch):
    """The check above is sharp: normalised per-component lerp breaks it."""
    def nlerp(qa, qb, t, **kw):
        qa, qb = np.broadcast_arrays(np.asarray(qa, float), np.asarray(qb, float))
        q = qa + (qb - qa) * np.asarray(t, float)[..., None]
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    monkeypatch.setattr(synthesis_module, "slerp", nlerp)
    db, g = large_angle_db()
    res = find_path(g, db, 0, 1)
    m = synthesize(db, g, res, blend_mode="crossfade")
    start = next(i for i, s in enumerate(res.segments) if s.is_transition)
    row = sum(s.length for s in res.segments[:start])
    k = g.window
    angle = np.degrees(Rotation.from_quat(m.rotations[row:row + k, 2]).magnitude())
    assert np.abs(angle - 160 * (1 - ease(k))).max() > 2.0


def test_slerp_helper():
    qa = Rotation.from_euler("x", 10, degrees=True).as_quat()
    qb = Rotation.from_euler("x", 170, degrees=True).as_quat()
    out = slerp(qa, -qb, np.array([0.0, 0.25, 1.0]))     # sign of qb must not matter
    ang = np.degrees(Rotation.from_quat(out).as_euler("xyz")[:, 0])
    np.testing.assert_allclose(ang, [10, 50, 170], atol=1e-9)


def test_blend_removes_pop_and_hard_cut_is_detected(synth):
    db, g = synth
    res = find_path(g, db, 0, 3)
    src = source_stats(db)
    smooth = synthesize(db, g, res)
    cut = synthesize(db, g, res, blend=1)
    limit = src["source_jump_max_m"] * 1.5
    assert len(detect_pops(fk(db, smooth), limit)) == 0
    pops = detect_pops(fk(db, cut), limit)
    assert len(pops) >= 1
    # the pops sit at the transitions
    assert all(cut.transition_frames[p] or cut.transition_frames[p + 1] for p in pops)
    assert smooth.report["transition_jump_max_m"] < cut.report["transition_jump_max_m"]


def test_injected_discontinuity_is_caught(synth):
    db, g = synth
    res = find_path(g, db, 0, 3)
    m = synthesize(db, g, res)
    limit = source_stats(db)["source_jump_max_m"] * 1.5
    pos = fk(db, m)
    assert len(detect_pops(pos, limit)) == 0
    t = int(np.flatnonzero(m.transition_frames)[3])
    bad = m.translations.copy()
    bad[t:, db.root, 0] += 0.15        # the root jumps 15 cm inside the transition
    pops = detect_pops(body(db, forward_kinematics(db.skeleton, m.rotations, bad)), limit)
    assert list(pops) == [t - 1]


def test_timed_segment_has_exact_length_and_endpoints(synth):
    db, g = synth
    for n in (25, 90, 200):
        res = find_path(g, db, 0, 3, frames=n)
        m = synthesize(db, g, res)
        assert m.n_frames == n and m.report["frames"] == n
        pos = fk(db, m)
        a, b = db.key_poses[0], db.key_poses[3]
        assert np.abs(pos[0] - src_pos(db, a.clip)[a.row]).max() <= 1e-3
        assert aligned_error(pos[-1], src_pos(db, b.clip)[b.row], db.joint_weights[db.root:], db.up) <= 1e-3
        # monotone retiming: no frame jumps more than the natural motion scaled by the rate
        rate = res.frames / n
        natural = synthesize(db, g, find_path(g, db, 0, 3))
        assert frame_jumps(pos).max() <= max(rate, 1.0) * frame_jumps(fk(db, natural)).max() * 1.2 + 1e-6


def test_sequence_continues_where_previous_segment_left(synth):
    db, g = synth
    paths = plan_sequence(g, db, [0, 2, 3, 1], frames=[40, None, 70])
    m = synthesize(db, g, paths)
    n = [p.output_frames for p in paths]
    assert m.n_frames == sum(n) - 2
    assert m.key_pose_frames == [0, n[0] - 1, n[0] + n[1] - 2, sum(n) - 3]
    pos = fk(db, m)
    for f, k in zip(m.key_pose_frames, [0, 2, 3, 1]):
        kp = db.key_poses[k]
        assert aligned_error(pos[f], src_pos(db, kp.clip)[kp.row], db.joint_weights[db.root:], db.up) <= 1e-3
    src = source_stats(db)
    assert frame_jumps(pos).max() <= src["source_jump_max_m"] * 3
    assert m.report["via"] == ["punch", "kick"]
    assert m.report["key_poses_passed"][0]["label"] == "stance"
    # quaternion sign continuity for Blender's per-component F-curve interpolation
    dots = np.einsum("fjc,fjc->fj", m.rotations[1:], m.rotations[:-1])
    assert dots.min() > 0


def test_direct_path_is_the_source_verbatim(synth):
    db, g = synth
    res = find_path(g, db, 0, 1)     # stance at a[5], step at a[40], same edge? maybe not
    m = synthesize(db, g, res)
    if res.transitions == 0:
        pos = fk(db, m)
        np.testing.assert_allclose(pos, src_pos(db, 0)[5:41], atol=1e-9)


def test_chaining_errors(synth):
    db, g = synth
    p1 = find_path(g, db, 0, 2)
    p2 = find_path(g, db, 3, 1)
    with pytest.raises(ValueError, match="do not chain"):
        synthesize(db, g, [p1, p2])
    with pytest.raises(ValueError, match="nothing"):
        synthesize(db, g, [])


# ---------------------------------------------------------------------------
# the real fight set
@pytest.fixture(scope="module")
def fight_graph(fight_db):
    if not hasattr(graph_module, "build_motion_graph"):
        pytest.skip("graph.build_motion_graph is not available yet")
    return graph_module.build_motion_graph(fight_db)


def fight_pairs(db, g, kept_only):
    first = {}
    for i, kp in enumerate(db.key_poses):
        if not kept_only or g.key_pose_edge[i] >= 0:
            first.setdefault(kp.type, i)
    return [(first[ta], first[tb]) for ta, tb in itertools.permutations(sorted(first), 2)]


def check_fight_motions(db, g, pairs):
    """Synthesize every pair in both modes; endpoint and continuity checks;
    print the quality numbers.  Returns the reports of the avoiding mode.

    Nowhere more than the source's maximum per-frame joint displacement, and
    at transition steps at most its 99th percentile (the acceptance
    criterion as written, no slack)."""
    src = source_stats(db)
    reports = {}
    for avoid in (True, False):
        rows, t_search, t_synth = [], 0.0, 0.0
        for a, b in pairs:
            t0 = time.perf_counter()
            res = find_path(g, db, a, b, avoid_unspecified=avoid)
            t1 = time.perf_counter()
            m = synthesize(db, g, res)
            t2 = time.perf_counter()
            t_search += t1 - t0
            t_synth += t2 - t1
            pos = fk(db, m)
            ka, kb = db.key_poses[a], db.key_poses[b]
            assert np.abs(pos[0] - src_pos(db, ka.clip)[ka.row]).max() <= 1e-3
            assert aligned_error(pos[-1], src_pos(db, kb.clip)[kb.row], db.joint_weights[db.root:], db.up) <= 1e-3
            where = (m.report["from"], m.report["to"])
            jumps = frame_jumps(pos)
            steps = np.flatnonzero(np.isfinite(m.reference_steps))
            assert m.report["max_joint_jump_m"] <= src["source_jump_max_m"], where
            assert np.all(jumps[steps] <= src["source_jump_p99_m"]), where
            rows.append(m.report)
        reports[avoid] = rows
        un = np.array([len(r["unspecified_types"]) for r in rows])
        tr = [r for r in rows if r["transitions"]]
        over = sum(r["transition_jump_max_m"] > src["source_jump_p99_m"] for r in rows)
        print(f"\n{len(rows)} pairs, avoid_unspecified={avoid}: mean unspecified types {un.mean():.3f}, zero for "
              f"{100 * (un == 0).mean():.1f}%, mean frames {np.mean([r['frames'] for r in rows]):.1f}, "
              f"mean transitions {np.mean([r['transitions'] for r in rows]):.2f}")
        print(f"  transition jump mean {1000 * np.mean([r['transition_jump_mean_m'] for r in tr]):.1f} mm, "
              f"max {1000 * max(r['transition_jump_max_m'] for r in rows):.1f} mm "
              f"(source p99 {1000 * src['source_jump_p99_m']:.1f} mm, max {1000 * src['source_jump_max_m']:.1f} mm; "
              f"{over} motions above p99 at a transition), blend excess over the sources' own motion max "
              f"{1000 * max(r['transition_excess_max_m'] for r in rows):.1f} mm; "
              f"foot skate mean {np.mean([r['foot_skate_m_s'] for r in rows]):.3f} m/s "
              f"(source {src['source_foot_skate_m_s']:.3f}); per query: search {1000 * t_search / len(rows):.1f} ms, "
              f"synthesis {1000 * t_synth / len(rows):.1f} ms")
    return reports[True]


def test_fight_set_56_pairs_motions(fight_db, fight_graph):
    """The brief's pairs: first key pose of each type, all 56 ordered pairs."""
    db, g = fight_db, fight_graph
    pairs = fight_pairs(db, g, kept_only=False)
    assert len(pairs) == 56
    rows = check_fight_motions(db, g, pairs)
    un = np.array([len(r["unspecified_types"]) for r in rows])
    assert un.mean() <= 0.1
    assert (un == 0).mean() >= 0.9


def test_fight_set_motions_between_kept_key_poses(fight_db, fight_graph):
    """Endpoints and blends on the first key pose of each type the graph kept."""
    db, g = fight_db, fight_graph
    check_fight_motions(db, g, fight_pairs(db, g, kept_only=True))


def test_fight_set_timed_sequence(fight_db, fight_graph):
    db, g = fight_db, fight_graph
    pairs = fight_pairs(db, g, kept_only=True)
    a, b = pairs[0]
    c = next(y for x, y in pairs if x == b and y != a)
    paths = plan_sequence(g, db, [a, b, c], frames=[45, 80])
    m = synthesize(db, g, paths)
    assert m.n_frames == 45 + 80 - 1
    pos = fk(db, m)
    for f, k in zip(m.key_pose_frames, [a, b, c]):
        kp = db.key_poses[k]
        assert aligned_error(pos[f], src_pos(db, kp.clip)[kp.row], db.joint_weights[db.root:], db.up) <= 1e-3
    assert m.report["max_joint_jump_m"] <= source_stats(db)["source_jump_max_m"] * 1.5
