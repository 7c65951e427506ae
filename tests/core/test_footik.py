"""Two-bone IK, writing legs back as local rotations, lock offsets, and the
foot-locked synthesis on the fight set's 56 type pairs (the acceptance)."""
import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core import footik, lockplan
from keypose_addon.core.contacts import foot_contacts
from keypose_addon.core.database import forward_kinematics
from keypose_addon.core.footik import key_weights, solve_legs, two_bone_ik
from keypose_addon.core.lockplan import plan_lock
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.quality import frame_accelerations, frame_jumps, source_stats
from keypose_addon.core.search import find_path
from keypose_addon.core.synthesis import synthesize

from tests.core.test_contacts import stepping_db
from tests.core.test_synthesis import aligned_error, body, src_pos


def random_legs(rng, n):
    """Bent legs: hip at the origin, thigh 0.4-0.5 m, shin 0.35-0.5 m."""
    hip = rng.normal(scale=0.2, size=(n, 3))
    l1 = rng.uniform(0.4, 0.5, n)
    l2 = rng.uniform(0.35, 0.5, n)
    d1 = Rotation.random(n, random_state=rng.integers(1 << 30)).apply([0, 0, -1.0])
    knee = hip + l1[:, None] * d1
    bend = Rotation.from_rotvec(Rotation.random(n, random_state=rng.integers(1 << 30)).as_rotvec() * 0.4)
    ankle = knee + l2[:, None] * bend.apply(d1)
    return hip, knee, ankle, l1, l2


def test_reachable_target_is_hit_with_bone_lengths_kept():
    rng = np.random.default_rng(0)
    hip, knee, ankle, l1, l2 = random_legs(rng, 500)
    # targets inside the reachable shell
    direction = Rotation.random(500, random_state=5).apply([1.0, 0, 0])
    reach = np.abs(l1 - l2) + 0.02 + rng.uniform(0, 1, 500) * (l1 + l2 - np.abs(l1 - l2) - 0.04)
    target = hip + reach[:, None] * direction
    new_knee, new_ankle = two_bone_ik(hip, knee, ankle, target)
    assert np.linalg.norm(new_ankle - target, axis=1).max() <= 1e-3
    np.testing.assert_allclose(np.linalg.norm(new_knee - hip, axis=1), l1, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(new_ankle - new_knee, axis=1), l2, atol=1e-9)


def test_knee_keeps_the_pose_side():
    """A small move of the target keeps the knee bent the way the pose bends it."""
    rng = np.random.default_rng(1)
    hip, knee, ankle, l1, l2 = random_legs(rng, 300)
    target = ankle + rng.normal(scale=0.03, size=ankle.shape)
    new_knee, _ = two_bone_ik(hip, knee, ankle, target)
    bend_before = footik.knee_bend(hip, knee, ankle)
    bend_after = footik.knee_bend(hip, new_knee, target)
    ok = np.linalg.norm(bend_before, axis=1) > 0.02
    cos = np.sum(bend_before * bend_after, axis=1) / np.maximum(
        np.linalg.norm(bend_before, axis=1) * np.linalg.norm(bend_after, axis=1), 1e-12)
    assert np.all(cos[ok] > 0.9)


def test_unreachable_target_straightens_without_flipping_the_knee():
    hip = np.zeros((1, 3))
    knee = np.array([[0.0, 0.1, -0.44]])        # knee forward (+y), slightly bent
    ankle = np.array([[0.0, 0.0, -0.88]])
    l1 = np.linalg.norm(knee - hip)
    l2 = np.linalg.norm(ankle - knee)
    far = np.linspace(0.85, 1.4, 60)            # straight down, further and further
    targets = np.stack([np.zeros(60), np.zeros(60), -far], axis=1)
    new_knee, new_ankle = two_bone_ik(np.repeat(hip, 60, 0), np.repeat(knee, 60, 0), np.repeat(ankle, 60, 0),
                                      targets)
    # the ankle goes toward the target, at most the leg's length away
    dist = np.linalg.norm(new_ankle - hip, axis=1)
    np.testing.assert_allclose(dist, np.minimum(far, l1 + l2), atol=1e-6)
    np.testing.assert_allclose(new_ankle[:, :2], 0.0, atol=1e-9)
    # the knee never goes behind the hip-ankle line and straightens monotonically
    assert np.all(new_knee[:, 1] >= -1e-9)
    assert np.all(np.diff(new_knee[:, 1]) <= 1e-9)
    assert new_knee[-1, 1] <= 1e-4


def test_solve_legs_writes_local_rotations_the_model_plays():
    db = stepping_db()
    sk = db.skeleton
    clip = db.clips[0]
    pos = forward_kinematics(sk, clip.rotations, clip.translations)
    fc = foot_contacts(db)
    rng = np.random.default_rng(2)
    # moves of a few cm, up a little so the straight planted legs can reach
    targets = [pos[:, leg.ankle] + rng.normal(scale=0.03, size=(len(pos), 3)) * [1, 1, 0] + [0, 0, 0.04]
               for leg in fc.legs]
    rot = solve_legs(sk, clip.rotations, clip.translations, fc.legs, targets)
    new = forward_kinematics(sk, rot, clip.translations)
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-12)
    for leg, target in zip(fc.legs, targets):
        assert np.linalg.norm(new[:, leg.ankle] - target, axis=1).max() <= 1e-3
        # the foot keeps its world orientation: the toe moves rigidly with the ankle
        np.testing.assert_allclose(new[:, leg.toe] - new[:, leg.ankle], pos[:, leg.toe] - pos[:, leg.ankle],
                                   atol=1e-9)
    np.testing.assert_allclose(new[:, :3], pos[:, :3], atol=1e-12)          # root, hips, spine untouched


def test_lock_holds_the_planted_point_and_eases_smoothly():
    n = 60
    t = np.arange(n, dtype=float)
    point = np.stack([0.004 * t, np.zeros(n)], axis=1)[:, None, :]   # slides 4 mm per frame (0.12 m/s)
    pivots = np.where((t >= 10) & (t < 30), 0, -1)
    off, held = plan_lock(point, pivots)
    foot = point[:, 0] + off
    assert held.tolist() == ((t >= 10) & (t < 30)).tolist()          # the whole contact is held
    np.testing.assert_allclose(foot[10:30], np.broadcast_to(foot[10], (20, 2)), atol=1e-12)
    np.testing.assert_allclose(foot[10], point[10, 0], atol=1e-12)   # locked where the pose shows it
    # eased in before landing: the foot slows down onto the spot, never past it
    assert np.abs(off[:10 - lockplan.EASE_MIN]).max() == 0.0
    assert np.all(np.diff(foot[:11, 0]) >= 0) and foot[:10, 0].max() <= foot[10, 0]
    assert np.abs(off[30 + lockplan.EASE_MAX:]).max() == 0.0         # released in the air
    # no velocity step: the foot slows into the lock and leaves it at rest, then catches up
    # (per-frame velocity changes below twice the pose's own speed of 4 mm per frame)
    vel = np.diff(foot[:, 0])
    assert np.abs(np.diff(vel)).max() <= 0.0075
    assert abs(vel[28]) < 1e-12 and vel[29] < 0.004 and abs(vel[-1] - 0.004) < 1e-12


def test_two_key_poses_in_one_contact_split_it_with_a_slide():
    n = 50
    t = np.arange(n, dtype=float)
    point = np.stack([0.003 * t, np.zeros(n)], axis=1)[:, None, :]
    pivots = np.zeros(n, dtype=int)                                   # planted throughout
    off, held = plan_lock(point, pivots, key_frames=[0, 49])
    assert np.abs(off[0]).max() == 0.0 and np.abs(off[49]).max() == 0.0      # key poses keep their pose
    foot = point[:, 0] + off
    runs = np.flatnonzero(np.diff(np.concatenate([[0], held.astype(int), [0]])))
    assert len(runs) == 4                                             # two plants
    for s, e in zip(runs[::2], runs[1::2]):
        np.testing.assert_allclose(foot[s:e], np.broadcast_to(foot[s], (e - s, 2)), atol=1e-12)
    slide = np.flatnonzero(~held)
    assert 4 <= len(slide) <= lockplan.EASE_MAX
    assert np.linalg.norm(np.diff(foot, axis=0), axis=1).max() <= 0.05


def test_a_plant_the_pose_walks_away_from_replants():
    n = 80
    t = np.arange(n, dtype=float)
    point = np.stack([0.01 * t, np.zeros(n)], axis=1)[:, None, :]    # 0.3 m/s: 0.79 m over the contact
    off, held = plan_lock(point, np.zeros(n, dtype=int), limit=0.2)
    assert np.linalg.norm(off[held], axis=1).max() <= 0.2 + 1e-9       # plants hold at most the limit
    assert np.linalg.norm(off, axis=1).max() <= 0.2 + 0.01 * lockplan.EASE_MAX   # slides drift on a little
    assert held.mean() >= 0.45 and not held.all()
    foot = point[:, 0] + off
    for s, e, on in lockplan.runs(held):
        if on:
            np.testing.assert_allclose(foot[s:e], np.broadcast_to(foot[s], (e - s, 2)), atol=1e-12)
    w = key_weights(20, [0, 19])
    assert w[0] == 0 and w[19] == 0 and w[10] == 1.0


def test_a_quick_step_lands_without_rushing_the_offset():
    """Two contacts three frames apart, the pose's foot dragged 9 cm during the
    first: the second lands with what is left of the first offset instead of
    dropping it in three frames; both are held exactly, no offset step is large."""
    n = 60
    t = np.arange(n, dtype=float)
    x = np.where(t < 30, 0.003 * t, 0.09 + 0.02 * np.minimum(t - 30, 3))   # drags 3 mm/frame, steps 6 cm
    point = np.stack([x, np.zeros(n)], axis=1)[:, None, :]
    pivots = np.where((t < 30) | (t >= 33), 0, -1)
    off, held = plan_lock(point, pivots, key_frames=[0])
    foot = point[:, 0] + off
    for s, e, on in lockplan.runs(held):
        if on:
            np.testing.assert_allclose(foot[s:e], np.broadcast_to(foot[s], (e - s, 2)), atol=1e-12)
    assert held[:30].all() and held[33:].all()
    assert np.linalg.norm(np.diff(off, axis=0), axis=1).max() <= 0.02     # dropped in 4 frames: 0.03


def test_window_lookups_stay_inside():
    w = lockplan.Window(5, np.arange(10.0)[:, None])
    assert w[5][0] == 0.0 and w[14][0] == 9.0 and w[6:8][:, 0].tolist() == [1.0, 2.0]
    for bad in (4, 15, slice(3, 7), np.array([5, 20])):
        with pytest.raises(IndexError):
            w[bad]


# ---------------------------------------------------------------------------
# the real fight set, all 56 ordered type pairs, defaults
@pytest.fixture(scope="module")
def fight_motions(fight_db):
    db = fight_db
    g = build_motion_graph(db)
    first = {}
    for i, kp in enumerate(db.key_poses):
        first.setdefault(kp.type, i)
    out = []
    for ta, tb in itertools.permutations(sorted(first), 2):
        res = find_path(g, db, first[ta], first[tb])
        out.append((res, synthesize(db, g, res), synthesize(db, g, res, foot_lock=False)))
    return db, out


def test_fight_set_acceptance(fight_motions):
    db, motions = fight_motions
    src = source_stats(db)
    assert len(motions) == 56
    skate = np.mean([m.report["foot_skate_m_s"] for _, m, _ in motions])
    skate_off = np.mean([m.report["foot_skate_m_s"] for _, _, m in motions])
    print(f"\nfoot skate, report's measure: locked {skate:.3f} m/s, unlocked {skate_off:.3f}, "
          f"source {src['source_foot_skate_m_s']:.3f}")
    assert skate <= src["source_foot_skate_m_s"]
    assert skate <= 0.325 / 2
    toe = np.mean([m.report["toe_skate_m_s"] for _, m, _ in motions])
    assert toe <= src["source_toe_skate_m_s"] * 1.05
    for res, m, plain in motions:
        where = (m.report["from"], m.report["to"])
        assert m.report["foot_lock"] is True and m.report["unspecified_types"] == [], where
        pos = body(db, forward_kinematics(db.skeleton, m.rotations, m.translations))
        ka, kb = db.key_poses[res.start], db.key_poses[res.end]
        assert np.abs(pos[0] - src_pos(db, ka.clip)[ka.row]).max() <= 1e-3, where
        assert aligned_error(pos[-1], src_pos(db, kb.clip)[kb.row], db.joint_weights[db.root:], db.up) <= 1e-3
        assert frame_jumps(pos).max() <= src["source_jump_max_m"], where
        # the requested key poses: no joint moved by more than 1 cm by the lock
        ref = body(db, forward_kinematics(db.skeleton, plain.rotations, plain.translations))
        moved = np.linalg.norm(pos[m.key_pose_frames] - ref[m.key_pose_frames], axis=-1).max()
        assert moved <= 0.01, where


def test_fight_set_locks_begin_and_end_without_pops(fight_motions):
    """Around every frame where a foot's contact begins or ends, no joint
    moves more in one frame than the source's 99th percentile (unless the
    unlocked motion already does there)."""
    db, motions = fight_motions
    p99 = source_stats(db)["source_jump_p99_m"]
    checked = 0
    for _, m, plain in motions:
        jumps = frame_jumps(forward_kinematics(db.skeleton, m.rotations, m.translations))
        base = frame_jumps(forward_kinematics(db.skeleton, plain.rotations, plain.translations))
        edges = np.flatnonzero(np.diff(m.contacts.astype(int), axis=0).any(axis=1))
        near = np.zeros(len(jumps), bool)
        for e in edges:
            near[max(e - 2, 0):e + lockplan.EASE_MAX] = True
        checked += int(near.sum())
        assert np.all(jumps[near] <= np.maximum(p99, base[near])), (m.report["from"], m.report["to"])
    assert checked > 500


def test_fight_set_accelerations_stay_near_the_source(fight_motions):
    """Locking feet adds few hard accelerations: the share of frames whose
    largest joint acceleration exceeds the source clips' own 99th percentile
    stays within 2.5 times the source's own share (1% by definition, about
    the same for the unlocked motions)."""
    db, motions = fight_motions
    src = source_stats(db)
    locked = np.concatenate([frame_accelerations(forward_kinematics(db.skeleton, m.rotations, m.translations))
                             for _, m, _ in motions])
    plain = np.concatenate([frame_accelerations(forward_kinematics(db.skeleton, m.rotations, m.translations))
                            for _, _, m in motions])
    share, share_off = np.mean(locked > src["source_accel_p99_m"]), np.mean(plain > src["source_accel_p99_m"])
    print(f"\nframes over the source's acceleration p99: locked {100 * share:.2f}%, unlocked {100 * share_off:.2f}%, "
          f"source {100 * src['source_accel_over_p99_share']:.2f}%")
    assert share <= 2.5 * src["source_accel_over_p99_share"]


def test_fight_set_planted_feet_stay(fight_motions):
    """Every planted toe stays put: over each run of frames where the toe's
    contact flag says planted and the lock is fully on (``Motion.held``; ease
    and slide frames are not planted) it stays within 1 cm -- and most
    contact frames are planted in that sense."""
    db, motions = fight_motions
    fc = foot_contacts(db)
    spread, contact, planted = [], 0, 0
    for _, m, _ in motions:
        pos = forward_kinematics(db.skeleton, m.rotations, m.translations)
        for f, leg in enumerate(fc.legs):
            toe = m.contact_points[:, np.flatnonzero(fc.point_leg == f)[-1]]
            on = toe & m.held[:, f]
            contact += int(toe.sum())
            planted += int(on.sum())
            runs = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
            for s, e in zip(runs[::2], runs[1::2]):
                xy = pos[s:e, leg.toe, :2]
                spread.append(np.linalg.norm(xy - xy[0], axis=1).max())
    spread = np.asarray(spread)
    print(f"\nplanted toe runs {len(spread)}, largest spread {1000 * spread.max():.2f} mm, "
          f"planted share of contact frames {planted / contact:.3f}")
    assert len(spread) > 150
    assert spread.max() <= 0.01
    assert planted / contact >= 0.85


def test_lower_pelvis_moves_the_body_straight_down(fight_db):
    db = fight_db
    clip = db.clips[0]
    pos, wrot = forward_kinematics(db.skeleton, clip.rotations, clip.translations, return_rotations=True)
    drop = np.linspace(0.0, 0.05, clip.n_frames)
    trans = footik.lower_pelvis(db.skeleton, clip.translations, wrot, db.root, drop, db.up)
    new = forward_kinematics(db.skeleton, clip.rotations, trans)
    below = footik._descendants(db.skeleton.parents, db.root)
    want = pos.copy()
    want[:, below, db.up] -= drop[:, None]
    np.testing.assert_allclose(new, want, atol=1e-9)
