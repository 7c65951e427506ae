"""Foot contacts: legs found by name and by structure, hysteresis, contacts
of the fight set, and contacts carried through the synthesis."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core import contacts as contacts_module
from keypose_addon.core.contacts import (blend_contacts, close_gaps, detect_contacts, find_legs, foot_contacts,
                                         hysteresis)
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.search import find_path
from keypose_addon.core.synthesis import synthesize

LEG_NAMES = ["Root", "Hips", "Spine", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
             "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"]
LEG_PARENTS = [-1, 0, 1, 1, 3, 4, 5, 1, 7, 8, 9]
LEG_OFFSETS = [[0, 0, 0], [0, 0, 0.95], [0, 0, 0.2], [0.1, 0, 0], [0, 0, -0.45], [0, 0, -0.45], [0, 0.12, -0.05],
               [-0.1, 0, 0], [0, 0, -0.45], [0, 0, -0.45], [0, 0.12, -0.05]]


def leg_skeleton(names=LEG_NAMES):
    """Z-up legs: thigh and shin 0.45 m, a toe 0.13 m in front of the ankle."""
    return Skeleton(names=names, parents=LEG_PARENTS, offsets=LEG_OFFSETS)


def stepping_clip(n=90, fps=30.0, name="steps"):
    """Walk on the spot: each foot lifts for 15 frames in turn (knee bend), the
    hips sway; the feet are planted on the floor in between."""
    t = np.arange(n)
    J = len(LEG_NAMES)
    euler = np.zeros((n, J, 3))
    phase = (t % 30) / 15.0
    lift_l = np.where(phase < 1, np.sin(np.pi * phase), 0.0)
    lift_r = np.where(phase >= 1, np.sin(np.pi * (phase - 1)), 0.0)
    euler[:, 3, 0], euler[:, 4, 0] = 40 * lift_l, -80 * lift_l
    euler[:, 7, 0], euler[:, 8, 0] = 40 * lift_r, -80 * lift_r
    euler[:, 5, 0], euler[:, 9, 0] = 40 * lift_l, 40 * lift_r
    rot = Rotation.from_euler("XYZ", euler.reshape(-1, 3), degrees=True).as_quat().reshape(n, J, 4)
    trans = np.zeros((n, J, 3))
    trans[:, 1, 0] = 0.02 * np.sin(2 * np.pi * t / 30)
    return Clip(name, rot, trans, fps=fps)


def stepping_db(names=LEG_NAMES):
    clip = stepping_clip()
    return MotionDatabase(leg_skeleton(names), [clip], [KeyPose(0, 0, "a", "a"), KeyPose(0, 80, "b", "b")])


def test_legs_by_name():
    db = stepping_db()
    legs, warning = find_legs(db)
    assert warning is None
    assert [(db.skeleton.names[leg.hip], db.skeleton.names[leg.knee], db.skeleton.names[leg.ankle],
             db.skeleton.names[leg.toe]) for leg in legs] == [
        ("UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"), ("UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")]


def test_legs_by_structure_when_names_say_nothing():
    names = [f"bone{j}" for j in range(len(LEG_NAMES))]
    db = stepping_db(names)
    legs, warning = find_legs(db)
    assert warning is None
    assert sorted((leg.hip, leg.knee, leg.ankle, leg.toe) for leg in legs) == [(3, 4, 5, 6), (7, 8, 9, 10)]


def test_no_legs_says_so_and_generates_without_locking():
    # arms only: no foot names, and no low end joints with three bones above them
    sk = Skeleton(names=["Root", "Hips", "Arm_L", "Hand_L", "Arm_R", "Hand_R"], parents=[-1, 0, 1, 2, 1, 4],
                  offsets=[[0, 0, 0], [0, 0, 1], [0.3, 0, 0], [0.3, 0, 0], [-0.3, 0, 0], [-0.3, 0, 0]])
    n = 40
    rot = Rotation.from_euler("z", np.linspace(0, 90, n)[:, None], degrees=True).as_quat()
    rots = np.tile([0, 0, 0, 1.0], (n, 6, 1))
    rots[:, 2] = rot
    db = MotionDatabase(sk, [Clip("wave", rots)], [KeyPose(0, 0, "a", "a"), KeyPose(0, 39, "b", "b")])
    fc = foot_contacts(db)
    assert fc.legs == [] and "no legs found" in fc.warning
    from tests.core.test_search import make_graph
    g = make_graph(db, [], window=4)
    m = synthesize(db, g, find_path(g, db, 0, 1))
    assert m.report["foot_lock"] is False
    assert sum("no legs found" in w for w in m.report["warnings"]) == 1
    assert m.contacts.shape == (n, 0)
    np.testing.assert_allclose(np.abs(np.sum(m.rotations[:, 2] * rots[:, 2], axis=-1)), 1.0, atol=1e-9)


def test_hysteresis_keeps_only_loose_runs_that_hold_a_strict_frame():
    strict = np.array([0, 0, 1, 0, 0, 0, 0, 0, 0, 0], bool)
    loose = np.array([0, 1, 1, 1, 1, 0, 1, 1, 0, 0], bool)
    assert hysteresis(strict, loose).tolist() == [0, 1, 1, 1, 1, 0, 0, 0, 0, 0]


def test_contacts_do_not_flicker_on_a_noisy_planted_foot():
    """A foot resting right at the entry height with 1 cm of jitter stays
    one contact; a single-frame threshold would toggle many times."""
    rng = np.random.default_rng(3)
    n = 120
    pos = np.zeros((n, 1, 3))
    pos[:, 0, 2] = contacts_module.ENTER_HEIGHT_M + rng.uniform(-0.01, 0.01, n)
    pos[:, 0, 2] = np.where(np.arange(n) < 100, pos[:, 0, 2], 0.3)   # lifts at frame 100
    c = detect_contacts(pos, np.zeros(1), 2, 30.0)[:, 0]
    naive = pos[:, 0, 2] <= contacts_module.ENTER_HEIGHT_M
    assert np.count_nonzero(np.diff(naive.astype(int))) > 10
    # one contact, released as the foot lifts (its last frame already moves fast)
    assert np.count_nonzero(np.diff(c.astype(int))) == 1 and c[:99].all() and not c[100:].any()


def test_stepping_feet_planted_when_down():
    db = stepping_db()
    fc = foot_contacts(db)
    assert foot_contacts(db) is fc                       # cached on the database
    feet = fc.feet(fc.clips[0])
    t = np.arange(db.clips[0].n_frames)
    down_l = (t % 30) >= 17                              # left foot down (with margin)
    down_r = ((t % 30) < 13) & ((t % 30) >= 2)
    assert feet[down_l, 0].all() and feet[down_r, 1].all()
    up_l = ((t % 30) >= 5) & ((t % 30) <= 10)           # left foot high in the air
    assert not feet[up_l, 0].any()


def test_close_gaps_and_blend_rule():
    c = np.array([1, 1, 0, 1, 1, 0, 0, 0, 1], bool)[:, None]
    assert close_gaps(c)[:, 0].tolist() == [1, 1, 1, 1, 1, 0, 0, 0, 1]
    out = np.array([[1, 1], [1, 0], [1, 0]], bool)
    inc = np.array([[1, 0], [1, 0], [0, 1]], bool)
    both = blend_contacts(out, inc)
    assert both[:, 0].all()                              # planted on both sides: stays planted
    assert both[:, 1].tolist() == [True, False, True]    # planted on either side: planted


# ---------------------------------------------------------------------------
def test_fight_set_contacts(fight_db):
    db = fight_db
    fc = foot_contacts(db)
    names = db.skeleton.names
    assert [names[leg.ankle] for leg in fc.legs] == ["Foot_L", "Foot_R"]
    assert [names[leg.toe] for leg in fc.legs] == ["Toes_L", "Toes_R"]
    speeds, planted = [], []
    for c, clip in enumerate(db.clips):
        m = fc.clips[c]
        assert m.shape == (clip.n_frames, len(fc.points))
        p = db.positions(c)[:, fc.points]
        v = np.linalg.norm(np.diff(p[..., :2], axis=0), axis=-1) * clip.fps
        both = m[:-1] & m[1:]
        speeds.append(v[both])
        planted.append(fc.feet(m).any(axis=1))
        # planted points are near the floor level (closed 1-2 frame gaps aside)
        height = (p[..., 2] - fc.floor[None])[m]
        assert np.percentile(height, 95) <= contacts_module.EXIT_HEIGHT_M
    # feet on the ground most of the time, and a planted point barely moves
    assert 0.8 < np.mean(np.concatenate(planted)) <= 1.0
    assert np.median(np.concatenate(speeds)) < 0.05


def test_synthesis_carries_contacts(fight_db):
    db = fight_db
    g = build_motion_graph(db)
    fc = foot_contacts(db)
    first = {}
    for i, kp in enumerate(db.key_poses):
        first.setdefault(kp.type, i)
    res = find_path(g, db, first["stance"], first["kick"])
    m = synthesize(db, g, res)
    assert m.contacts.shape == (m.n_frames, 2) and m.contact_points.shape == (m.n_frames, 4)
    # on the clip pieces, the output's contacts are the source frames' own
    row = 0
    for sg in res.segments:
        if sg.kind == "clip" and sg.length >= 8:
            src = fc.clips[sg.clip][sg.start:sg.end]
            got = m.contact_points[row:row + sg.length]
            assert np.mean(got == src) >= 0.9           # gaps of 1-2 frames may be closed
            assert (got | ~src).all()
        row += sg.length
    assert m.report["feet"] == ["Foot_L", "Foot_R"]


if __name__ == "__main__":   # pragma: no cover
    pytest.main([__file__, "-q"])
