"""Motion database basics: forward kinematics, key-pose types, the BVH reader."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core.bvh import BVHError, Y_UP_TO_Z_UP, load_motion_set, read_bvh
from keypose_addon.core.database import Skeleton, forward_kinematics, key_pose_type
from tests.builders import bvh_text

IDENTITY = [0.0, 0.0, 0.0, 1.0]


def quat_z(degrees):
    return Rotation.from_euler("z", degrees, degrees=True).as_quat()


@pytest.fixture
def arm():
    """Three joints: a shoulder 1 m up, an elbow and a hand 1 m apart along +X."""
    return Skeleton(names=("shoulder", "elbow", "hand"), parents=(-1, 0, 1),
                    offsets=((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)))


def pose(*quats):
    return np.array([quats], dtype=float)


def test_rest_pose_positions_are_the_summed_offsets(arm):
    pos = forward_kinematics(arm, pose(IDENTITY, IDENTITY, IDENTITY))
    np.testing.assert_allclose(pos[0], [[0, 0, 1], [1, 0, 1], [2, 0, 1]], atol=1e-12)


def test_rotations_compose_down_the_chain(arm):
    # shoulder turns 90 degrees left: the whole arm points along +Y
    pos = forward_kinematics(arm, pose(quat_z(90), IDENTITY, IDENTITY))
    np.testing.assert_allclose(pos[0], [[0, 0, 1], [0, 1, 1], [0, 2, 1]], atol=1e-12)
    # the elbow bends another 90: the hand comes back towards -X
    pos, rot = forward_kinematics(arm, pose(quat_z(90), quat_z(90), IDENTITY), return_rotations=True)
    np.testing.assert_allclose(pos[0, 2], [-1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(rot[0, 2], Rotation.from_euler("z", 180, degrees=True).as_matrix(), atol=1e-12)


def test_frames_are_independent(arm):
    rotations = np.stack([pose(quat_z(a), IDENTITY, IDENTITY)[0] for a in (0, 90, 180)])
    pos = forward_kinematics(arm, rotations)
    assert pos.shape == (3, 3, 3)
    np.testing.assert_allclose(pos[:, 2], [[2, 0, 1], [0, 2, 1], [-2, 0, 1]], atol=1e-12)


def test_translation_rest_rotation_and_world_matrix():
    # P_j = P_parent @ T(offset) @ R(rest) @ T(loc) @ R(q): the local location
    # is expressed in the rest frame, and the world matrix applies last.
    skeleton = Skeleton(names=("root", "child"), parents=(-1, 0), offsets=((0, 0, 0), (1, 0, 0)),
                        rest_rotations=(quat_z(90), IDENTITY))
    translations = np.zeros((1, 2, 3))
    translations[0, 0] = [0.5, 0.0, 0.0]
    pos = forward_kinematics(skeleton, pose(IDENTITY, IDENTITY), translations)
    # the root's 0.5 m step along its rest X is +Y; its child's offset turns with it
    np.testing.assert_allclose(pos[0], [[0, 0.5, 0], [0, 1.5, 0]], atol=1e-12)
    y_up = Skeleton(names=("root", "child"), parents=(-1, 0), offsets=((0, 0, 0), (0, 1, 0)),
                    world_matrix=np.block([[Y_UP_TO_Z_UP, np.zeros((3, 1))], [np.zeros((1, 3)), 1]]))
    # a Y-up "up" offset becomes Blender's +Z
    np.testing.assert_allclose(forward_kinematics(y_up, pose(IDENTITY, IDENTITY))[0, 1], [0, 0, 1], atol=1e-12)


def test_skeleton_refuses_parents_after_children():
    with pytest.raises(ValueError, match="parent"):
        Skeleton(names=("a", "b"), parents=(1, -1), offsets=np.zeros((2, 3)))


@pytest.mark.parametrize("name, expected", [
    ("punch", "punch"), ("punch.003", "punch"), ("kick_2", "kick"), ("guard-12", "guard"),
    ("  stance.001 ", "stance"), ("Punch.001", "Punch"), ("007", ""), ("", ""), ("left.hook", "left.hook"),
])
def test_key_pose_type_rules(name, expected):
    assert key_pose_type(name) == expected


# -- BVH ----------------------------------------------------------------------

TINY_BVH = bvh_text([("Hips", None, (0, 100, 0)), ("Chest", "Hips", (0, 50, 0))],
                    [[0, 100, 0, 0, 0, 0, 0, 0, 0], [10, 100, 0, 90, 0, 0, 0, 0, 0]],
                    end_sites={"Chest": (0, 10, 0)})


def test_tiny_bvh_reads_in_metres_z_up(tmp_path):
    path = tmp_path / "tiny.bvh"
    path.write_text(TINY_BVH)
    skeleton, clip, channels = read_bvh(path, scale=0.01)
    assert skeleton.names == ("Hips", "Chest")
    assert clip.n_frames == 2 and clip.fps == pytest.approx(30.0, rel=1e-5)
    assert channels[1] == ["Zrotation", "Xrotation", "Yrotation"]
    pos = forward_kinematics(skeleton, clip.rotations, clip.translations)
    # frame 0: hips 1 m up (file Y -> Blender Z), chest 0.5 m above
    np.testing.assert_allclose(pos[0], [[0, 0, 1.0], [0, 0, 1.5]], atol=1e-9)
    # frame 1: hips moved 0.1 m along X and turned 90 degrees about the file's Z
    # -> the chest's 0.5 m offset now points along -X
    np.testing.assert_allclose(pos[1], [[0.1, 0, 1.0], [-0.4, 0, 1.0]], atol=1e-9)


def test_truncated_bvh_names_the_file(tmp_path):
    path = tmp_path / "cut_short.bvh"
    path.write_text(TINY_BVH.replace("Frames: 2", "Frames: 5"))
    with pytest.raises(BVHError, match=r"cut_short\.bvh.*truncated"):
        read_bvh(path)


def test_malformed_bvh_names_file_and_line(tmp_path):
    path = tmp_path / "broken.bvh"
    path.write_text(TINY_BVH.replace("OFFSET 0 50 0", "OFFSET 0 fifty 0"))
    with pytest.raises(BVHError, match=r"broken\.bvh: line 8: expected a number, found 'fifty'"):
        read_bvh(path)
    path.write_text(TINY_BVH.split("MOTION")[0])
    with pytest.raises(BVHError, match=r"broken\.bvh: unexpected end of file"):
        read_bvh(path)


def test_files_of_one_hierarchy_read_as_each_on_its_own(tmp_path):
    """A library's files share their hierarchy text (parsed once): each file
    still gets its own frames, and errors after the hierarchy name its line."""
    first, again, longer = tmp_path / "a.bvh", tmp_path / "b.bvh", tmp_path / "c.bvh"
    first.write_text(TINY_BVH)
    again.write_text(TINY_BVH)
    body = TINY_BVH.split("Frames: 2")
    longer.write_text(body[0] + "Frames: 3" + body[1] + "20 100 0 0 0 0 0 0 90\n")
    sk_a, clip_a, ch_a = read_bvh(first, scale=0.01)
    sk_b, clip_b, ch_b = read_bvh(again, scale=0.01)
    sk_c, clip_c, _ = read_bvh(longer, scale=0.01)
    assert sk_a.names == sk_b.names == sk_c.names and ch_a == ch_b
    ch_b[0].append("changed")                           # each file its own lists
    assert ch_a[0][-1] != "changed"
    assert (clip_a.n_frames, clip_c.n_frames) == (2, 3)
    np.testing.assert_array_equal(clip_c.rotations[:2], clip_a.rotations)
    assert not np.allclose(clip_c.rotations[2], clip_a.rotations[1])
    line = TINY_BVH.splitlines().index("Frames: 2") + 1
    bad = tmp_path / "bad.bvh"
    bad.write_text(TINY_BVH.replace("Frames: 2", "Frames: two"))
    with pytest.raises(BVHError, match=rf"bad\.bvh: line {line}: frame count 'two'"):
        read_bvh(bad)


def test_missing_bvh_names_the_file(tmp_path):
    with pytest.raises(BVHError, match=r"nowhere\.bvh: cannot read"):
        read_bvh(tmp_path / "nowhere.bvh")


def test_mixed_skeletons_are_refused_with_joint_names(tmp_path):
    (tmp_path / "a.bvh").write_text(TINY_BVH)
    (tmp_path / "b.bvh").write_text(TINY_BVH.replace("Chest", "Spine"))
    with pytest.raises(BVHError, match=r"b\.bvh: skeleton differs.*missing Chest.*extra Spine"):
        load_motion_set(tmp_path)


# -- the real fighting set ---------------------------------------------------

def test_fight_set_sizes(fight_db):
    assert len(fight_db.clips) == 11
    assert fight_db.n_frames == 2632
    assert all(c.fps == pytest.approx(30.0, rel=1e-4) for c in fight_db.clips)
    assert len(fight_db.key_poses) == 114
    assert fight_db.types == ["backward", "forward", "kick", "left", "punch", "right", "slash", "stance"]
    counts = {t: sum(kp.type == t for kp in fight_db.key_poses) for t in fight_db.types}
    assert counts == {"stance": 27, "backward": 25, "slash": 15, "forward": 12, "punch": 10,
                      "kick": 9, "left": 8, "right": 8}
    labels = [kp.label for kp in fight_db.key_poses]
    assert len(set(labels)) == len(labels) and "punch" in labels and "punch.001" in labels
    assert fight_db.skeleton.names[fight_db.root] == "Hips"


def test_fight_set_is_a_person_standing_on_the_floor(fight_db):
    names = fight_db.skeleton.names
    pos = fight_db.all_positions()
    assert pos.shape == (2632, 22, 3)
    head = pos[:, names.index("Head"), fight_db.up]
    assert 1.30 <= np.median(head) <= 1.45
    feet = [names.index(j) for j in ("Foot_L", "Foot_R", "Toes_L", "Toes_R")]
    lowest = pos[:, feet, fight_db.up].min(axis=1)
    # some foot joint is always within a few cm of the floor (the toes' joint sits ~4 cm up)
    assert np.percentile(lowest, 95) < 0.10
    assert lowest.min() > -0.02
    # Z-up: the head is above the hips in every frame
    assert np.all(head > pos[:, fight_db.root, fight_db.up])
