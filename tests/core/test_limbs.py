"""Body roles by structure: the same capture under other bone names gives the
same joint weights, legs, graph and motions; split segments are merged."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core.contacts import find_legs
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.limbs import name_key
from keypose_addon.core.search import find_path
from keypose_addon.core.synthesis import synthesize

MIXAMO = {"joint_Root": "mixamorig:Reference", "Hips": "mixamorig:Hips", "Spine": "mixamorig:Spine",
          "Chest": "mixamorig:Spine1", "Neck": "mixamorig:Neck", "Head": "mixamorig:Head"}
for side, word in (("L", "Left"), ("R", "Right")):
    MIXAMO.update({f"Shoulder_{side}": f"mixamorig:{word}Shoulder", f"UpperArm_{side}": f"mixamorig:{word}Arm",
                   f"LowerArm_{side}": f"mixamorig:{word}ForeArm", f"Hand_{side}": f"mixamorig:{word}Hand",
                   f"UpperLeg_{side}": f"mixamorig:{word}UpLeg", f"LowerLeg_{side}": f"mixamorig:{word}Leg",
                   f"Foot_{side}": f"mixamorig:{word}Foot", f"Toes_{side}": f"mixamorig:{word}ToeBase"})

GRAPH_ARRAYS = ("node_clip", "node_frame", "edge_src", "edge_dst", "edge_kind", "edge_length", "edge_start",
                "edge_end", "edge_to_clip", "edge_to_frame", "edge_align", "key_pose_edge")


def renamed(db, names):
    sk = db.skeleton
    skeleton = Skeleton(names=names, parents=sk.parents, offsets=sk.offsets, rest_rotations=sk.rest_rotations,
                        world_matrix=sk.world_matrix)
    return MotionDatabase(skeleton, db.clips, db.key_poses, up_axis=db.up_axis)


@pytest.fixture(scope="module")
def renamings(fight_db):
    names = fight_db.skeleton.names
    return {"mixamo": renamed(fight_db, [MIXAMO[n] for n in names]),
            "anonymous": renamed(fight_db, [f"bone{j:02d}" for j in range(len(names))])}


def test_bandai_weights_are_the_visual_rule(fight_db):
    w = dict(zip(fight_db.skeleton.names, fight_db.joint_weights))
    assert w["joint_Root"] == 0 and w["Hips"] == w["Spine"] == w["UpperLeg_L"] == w["UpperArm_R"] == 1
    assert w["Head"] == 1.5
    assert w["LowerLeg_L"] == w["Foot_L"] == w["Toes_R"] == w["LowerArm_L"] == w["Hand_R"] == 2


@pytest.mark.parametrize("kind", ["mixamo", "anonymous"])
def test_renaming_every_bone_keeps_weights_legs_graph_and_motion(fight_db, renamings, kind):
    db = renamings[kind]
    np.testing.assert_array_equal(db.joint_weights, fight_db.joint_weights)
    legs = [(leg.hip, leg.knee, leg.ankle, leg.toe) for leg in find_legs(db)[0]]
    assert sorted(legs) == sorted((leg.hip, leg.knee, leg.ankle, leg.toe) for leg in find_legs(fight_db)[0])
    g0 = build_motion_graph(fight_db, window=4, threshold=0.02)
    g1 = build_motion_graph(db, window=4, threshold=0.02)
    for name in GRAPH_ARRAYS:
        np.testing.assert_array_equal(getattr(g1, name), getattr(g0, name), err_msg=name)
    start = next(i for i, kp in enumerate(fight_db.key_poses) if kp.type != fight_db.key_poses[-1].type)
    m0 = synthesize(fight_db, g0, find_path(g0, fight_db, start, len(fight_db.key_poses) - 1))
    m1 = synthesize(db, g1, find_path(g1, db, start, len(db.key_poses) - 1))
    np.testing.assert_array_equal(m1.rotations, m0.rotations)
    np.testing.assert_array_equal(m1.translations, m0.translations)


def test_name_key_drops_namespaces():
    assert name_key("mixamorig:LeftFoot") == "leftfoot"
    assert name_key("DEF-foot.L") == "deffootl"


def split_leg_db():
    """Pelvis, a spine with a head, two legs whose thigh and shin are split in
    two straight halves (as Rigify's DEF bones are), walking on the spot."""
    names = ["pelvis", "spine", "neck", "head"]
    parents = [-1, 0, 1, 2]
    offsets = [[0, 0, 1.0], [0, 0, 0.3], [0, 0, 0.3], [0, 0, 0.15]]
    for side, x in (("L", 0.1), ("R", -0.1)):
        base = len(names)
        names += [f"a{side}", f"b{side}", f"c{side}", f"d{side}", f"e{side}", f"f{side}"]
        parents += [0, base, base + 1, base + 2, base + 3, base + 4]
        offsets += [[x, 0, 0], [0, 0, -0.22], [0, 0, -0.22], [0, 0, -0.22], [0, 0, -0.22], [0, 0.12, -0.05]]
    n, J = 60, len(names)
    t = np.arange(n)
    euler = np.zeros((n, J, 3))
    bend = np.sin(2 * np.pi * t / 30)
    for base, sign in ((4, 1), (10, -1)):
        euler[:, base, 0] = 30 * sign * bend            # hip swing
        euler[:, base + 2, 0] = -40 * (1 + sign * bend)  # knee (the split joints base+1, base+3 stay straight)
        euler[:, base + 4, 0] = 20 * bend                # ankle
    rot = Rotation.from_euler("XYZ", euler.reshape(-1, 3), degrees=True).as_quat().reshape(n, J, 4)
    sk = Skeleton(names=names, parents=parents, offsets=offsets)
    return MotionDatabase(sk, [Clip("walk", rot)], [KeyPose(0, 0, "a", "a"), KeyPose(0, 59, "b", "b")])


def test_split_segments_are_merged_and_knee_found():
    db = split_leg_db()
    legs = sorted((leg.hip, leg.knee, leg.ankle, leg.toe) for leg in find_legs(db)[0])
    # thigh = a+b, shin = c+d: knee is c, ankle e, toe f
    assert legs == [(4, 6, 8, 9), (10, 12, 14, 15)]
    w = db.joint_weights
    assert list(w[[4, 5, 6, 7, 8, 9]]) == [1, 1, 2, 2, 2, 2]
    assert w[3] == 1.5 and w[0] == w[1] == 1
