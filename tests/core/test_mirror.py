"""Mirrored motion: the mirror image of a take is the take reflected, joint
for joint, on rigs of any local-axis convention; on the fight set a walk to
the left becomes a walk to the right; rigs that are not symmetric are refused
with the reason."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton, forward_kinematics
from keypose_addon.core.mirror import MirrorError, mirror_clip, mirror_map, local_reflections, with_mirrored_clips

from tests.core.test_synthesis import skeleton as one_armed_skeleton, walking_clip

# Y-up armature; x is across the body.  (name, parent, rest position)
JOINTS = [("root", -1, (0, 0, 0)), ("hips", 0, (0, 1.0, 0)), ("spine", 1, (0, 1.3, 0.02)),
          ("head", 2, (0, 1.7, 0.0)),
          ("arm.L", 2, (0.2, 1.5, 0)), ("fore.L", 4, (0.5, 1.5, -0.05)), ("hand.L", 5, (0.75, 1.5, 0)),
          ("arm.R", 2, (-0.2, 1.5, 0)), ("fore.R", 7, (-0.5, 1.5, -0.05)), ("hand.R", 8, (-0.75, 1.5, 0)),
          ("leg.L", 1, (0.1, 0.95, 0)), ("shin.L", 10, (0.12, 0.5, 0.03)), ("foot.L", 11, (0.12, 0.05, 0)),
          ("leg.R", 1, (-0.1, 0.95, 0)), ("shin.R", 13, (-0.12, 0.5, 0.03)), ("foot.R", 14, (-0.12, 0.05, 0))]
M_X = np.diag([-1.0, 1.0, 1.0])


def symmetric_skeleton(flip, seed=3):
    """A symmetric rig whose bones have rest orientations: random for a left
    bone, its partner's the reflection of it composed with ``flip`` (the rig's
    convention: Blender's X-mirror, a Maya-style mirror ...), turned about the
    lateral axis on the midline."""
    rng = np.random.default_rng(seed)
    names = [j[0] for j in JOINTS]
    parents = [j[1] for j in JOINTS]
    pos = np.array([j[2] for j in JOINTS], dtype=np.float64)
    frames = np.empty((len(JOINTS), 3, 3))
    for j, name in enumerate(names):
        if name.endswith(".R"):
            frames[j] = M_X @ frames[names.index(name[:-1] + "L")] @ flip
        elif name.endswith(".L"):
            frames[j] = Rotation.random(random_state=rng).as_matrix()
        else:
            frames[j] = Rotation.from_rotvec([rng.uniform(-1, 1), 0, 0]).as_matrix()
    offsets = np.zeros((len(JOINTS), 3))
    rest = np.empty((len(JOINTS), 3, 3))
    for j, p in enumerate(parents):
        parent_frame = np.eye(3) if p < 0 else frames[p]
        offsets[j] = parent_frame.T @ (pos[j] - (pos[p] if p >= 0 else 0))
        rest[j] = parent_frame.T @ frames[j]
    world = np.eye(4)
    world[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]     # Y-up to Z-up
    return Skeleton(names, parents, offsets, Rotation.from_matrix(rest).as_quat(), world_matrix=world)


def random_take(skel, n=40, seed=5, name="take"):
    """Poses near the rest pose, the hips travelling and turning."""
    rng = np.random.default_rng(seed)
    rot = Rotation.from_rotvec(rng.normal(0, 0.25, (n, skel.n_joints, 3)).reshape(-1, 3))
    quat = rot.as_quat().reshape(n, skel.n_joints, 4)
    quat[:, 0] = [0, 0, 0, 1]
    trans = np.zeros((n, skel.n_joints, 3))
    trans[:, 1] = np.stack([0.3 + 0.01 * np.arange(n), np.zeros(n), 0.02 * np.arange(n)], axis=1)
    return Clip(name, quat, trans, fps=24.0)


def reflected(db, clip, plane):
    """World positions of ``clip`` reflected across ``plane``, partners swapped."""
    point, normal = (np.asarray(x, dtype=np.float64) for x in plane)
    normal = normal / np.linalg.norm(normal)
    pos = db.positions(clip)[:, mirror_map(db.skeleton)]
    return pos - 2.0 * ((pos - point) @ normal)[..., None] * normal


@pytest.mark.parametrize("flip", [np.diag([-1.0, 1.0, 1.0]), -np.eye(3), np.diag([1.0, 1.0, -1.0])],
                         ids=["x-mirror", "point-flip", "z-mirror"])
def test_mirrored_take_is_the_reflection(flip):
    skel = symmetric_skeleton(flip)
    db = MotionDatabase(skel, [random_take(skel), random_take(skel, seed=6, name="other")],
                        [KeyPose(0, 4, "guard", "guard")])
    perm = mirror_map(skel)
    names = skel.names
    assert [names[p] for p in perm] == [n.replace(".L", ".X").replace(".R", ".L").replace(".X", ".R")
                                        for n in names]
    out = with_mirrored_clips(db)
    assert len(out.clips) == 4 and out.clips[2].name == "take (mirrored)"
    assert out.key_poses == db.key_poses                   # same indices; mirrored ones only on request
    assert len(with_mirrored_clips(db, key_poses=True).key_poses) == 2
    # the joint above the pelvis keeps the source's channels
    np.testing.assert_array_equal(out.clips[2].rotations[:, 0], db.clips[0].rotations[:, 0])
    # each partner's reflection is the rig's own convention, found from the takes
    reflections = local_reflections(db, perm)
    for j in (5, 8, 11):
        np.testing.assert_allclose(reflections[j], flip, atol=1e-9)
    pos0 = db.positions(0)
    plane = (pos0[3, db.root], [1.0, 0.3, 0.0])             # any vertical plane
    body = slice(1, None)
    once, error = mirror_clip(db, 0, perm, reflections, plane=plane)
    assert error < 1e-9
    np.testing.assert_allclose(forward_kinematics(skel, once.rotations, once.translations)[:, body],
                               reflected(db, 0, plane)[:, body], atol=1e-9)
    # mirrored twice across one plane: the take again
    twice = MotionDatabase(skel, [once], up_axis=db.up_axis, root=db.root)
    back, error = mirror_clip(twice, 0, perm, reflections, plane=plane)
    assert error < 1e-9
    again = forward_kinematics(skel, back.rotations, back.translations)
    np.testing.assert_allclose(again[:, body], pos0[:, body], atol=1e-9)
    same = np.abs(np.sum(back.rotations[:, body] * db.clips[0].rotations[:, body], axis=-1))
    np.testing.assert_allclose(same, 1.0, atol=1e-9)


def test_rigs_that_cannot_be_mirrored_say_why(monkeypatch):
    # a longer right shin: the feet are not partners, and no turn of the
    # shins puts two feet that stay on their own sides where the mirror wants them
    skel = symmetric_skeleton(-np.eye(3))
    skel.offsets[skel.names.index("foot.R")] *= 1.15
    db = MotionDatabase(skel, [random_take(skel)])
    assert mirror_map(skel)[skel.names.index("foot.L")] == skel.names.index("foot.L")
    with pytest.raises(MirrorError, match="left and right sides differ"):
        with_mirrored_clips(db)
    # a single arm may swap sides: the mirror turns the chest it hangs from
    one_armed = MotionDatabase(one_armed_skeleton(), [walking_clip("walk", 40, 0.0, 0.0, 0.01)])
    assert len(with_mirrored_clips(one_armed).clips) == 2
    # long capture is not doubled for a search
    from keypose_addon.core import mirror
    monkeypatch.setattr(mirror, "MAX_SECONDS", 1.0)
    with pytest.raises(MirrorError, match="the takes last 1 s, over the 1 s"):
        with_mirrored_clips(one_armed)
    monkeypatch.undo()
    chain = Skeleton(["a", "b", "c"], [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [0, 1, 0]])
    db = MotionDatabase(chain, [Clip("c", np.tile([0, 0, 0, 1.0], (5, 3, 1)))], up_axis="Y")
    with pytest.raises(MirrorError, match="no left/right limbs"):
        with_mirrored_clips(db)


# ---------------------------------------------------------------------------
# real data
def _sideways(db, clip):
    """Mean sideways speed of the pelvis in the body's frame (m/s), + = towards
    the body's first side of the mirror map."""
    from keypose_addon.core.mirror import _lateral
    pos = db.positions(clip)
    lateral = _lateral(db, pos, mirror_map(db.skeleton))
    velocity = np.gradient(pos[:, db.root], axis=0) * db.clips[clip].fps
    return float(np.mean(np.sum(velocity * lateral, axis=1)))


def test_fight_walk_left_mirrored_walks_right(fight_db):
    out = with_mirrored_clips(fight_db)
    n = len(fight_db.clips)
    left = next(c for c, clip in enumerate(fight_db.clips) if "walk-left" in clip.name)
    right = next(c for c, clip in enumerate(fight_db.clips) if "walk-right" in clip.name)
    a, b, m = _sideways(fight_db, left), _sideways(fight_db, right), _sideways(out, n + left)
    assert a * b < 0 and abs(a) > 0.2                     # the takes go opposite ways
    assert m * b > 0 and abs(m + a) < 0.02               # the mirrored left walk goes right, as fast
    # the body is its reflection to the millimetre (the capture's partners differ by 0.2 mm)
    perm = mirror_map(fight_db.skeleton)
    pos = fight_db.positions(left)
    plane = (pos[0, fight_db.root], pos[0, 14] - pos[0, 18])
    _, error = mirror_clip(fight_db, left, perm, local_reflections(fight_db, perm), plane=plane)
    assert error < 1e-3


def test_fight_mirrored_arms_turn_like_the_partner(fight_db):
    # On the forward walk (symmetric) a mirrored arm's rotation relative to
    # its parent is, on average, its partner's: the twist follows the rig's
    # convention, not the fight takes' asymmetric guard.
    out = with_mirrored_clips(fight_db)
    walk = next(c for c, clip in enumerate(fight_db.clips) if clip.name.endswith("walk_normal_001"))
    names = fight_db.skeleton.names
    for name in ("UpperArm_L", "LowerArm_L", "Hand_L", "LowerLeg_R", "Foot_R"):
        j = names.index(name)
        real = Rotation.from_quat(fight_db.clips[walk].rotations[:, j]).mean()
        mirrored = Rotation.from_quat(out.clips[len(fight_db.clips) + walk].rotations[:, j]).mean()
        assert np.degrees((real.inv() * mirrored).magnitude()) < 15.0, name


def test_alike_chains_are_paired_by_name():
    # four lip corners of one length under the head: the hierarchy cannot tell
    # which two are partners, their names can
    names = ["hips", "head", "lip.T.L", "lip.B.L", "lip.T.R", "lip.B.R", "leg.L", "leg.R"]
    parents = [-1, 0, 1, 1, 1, 1, 0, 0]
    offsets = [[0, 1, 0], [0, 0.7, 0], [0.03, 0, 0.1], [0.03, -0.02, 0.1], [-0.03, 0, 0.1], [-0.03, -0.02, 0.1],
               [0.1, -0.1, 0], [-0.1, -0.1, 0]]
    perm = mirror_map(Skeleton(names, parents, offsets))
    assert [names[p] for p in perm] == ["hips", "head", "lip.T.R", "lip.B.R", "lip.T.L", "lip.B.L", "leg.R",
                                        "leg.L"]
