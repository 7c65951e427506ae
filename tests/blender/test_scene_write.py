"""scene_write: the written action plays back exactly the motion the core made."""
import importlib
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.builders import random_motion  # noqa: E402

MM = 1e-3


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return tuple(importlib.import_module(f"{base}.{m}") for m in ("scene_read", "scene_write", "compat"))


def make_rig():
    from test_scene_read import make_rig as rig  # same odd rest pose: rolls, connected bones
    return rig()


MODES = {"Root": 'QUATERNION', "A": 'XYZ', "B": 'XZY', "C": 'YXZ', "D": 'YZX', "E": 'ZXY', "F": 'ZYX',
         "G": 'AXIS_ANGLE'}


class FakeMotion:
    def __init__(self, rotations, translations, report):
        self.rotations, self.translations, self.report, self.fps = rotations, translations, report, 30.0


def pose_heads(obj, names):
    mw = obj.matrix_world
    return np.array([tuple(mw @ obj.pose.bones[n].head) for n in names])


@pytest.mark.parametrize("mode", ['ACTIVE', 'NLA'])
def test_written_action_plays_the_motion_in_every_rotation_mode(clean_scene, mods, mode):
    scene_read, scene_write, compat = mods
    from keypose_addon.core.database import forward_kinematics
    obj = make_rig()
    for bone, rmode in MODES.items():
        obj.pose.bones[bone].rotation_mode = rmode
    obj.location = (0.5, 0.0, 0.2)
    bpy.context.view_layer.update()
    skel = scene_read.read_skeleton(obj)
    rot, trans = random_motion(40, skel.n_joints, seed=5)
    for j, name in enumerate(skel.names):
        if obj.data.bones[name].use_connect:
            trans[:, j] = 0.0  # Blender ignores a connected bone's location
    clean_scene.frame_set(200)
    action = scene_write.write_result(clean_scene, obj, FakeMotion(rot, trans, {"frames": 40}), skel.names,
                                      name="Result", mode=mode)
    assert action.frame_range[0] == pytest.approx(200) and action.frame_range[1] == pytest.approx(239)
    assert json.loads(action[scene_read.REPORT_PROP]) == {"frames": 40}
    assert action.use_fake_user
    if mode == 'ACTIVE':
        assert obj.animation_data.action == action
    else:
        strip = obj.animation_data.nla_tracks[-1].strips[0]
        assert strip.action == action and strip.frame_start == pytest.approx(200)
    expected = forward_kinematics(skel, rot, trans)
    for row in range(0, 40, 3):
        clean_scene.frame_set(200 + row)
        err = np.abs(pose_heads(obj, skel.names) - expected[row]).max()
        assert err < MM, f"frame {200 + row}: {err * 1000:.3f} mm"


def test_result_is_not_a_source_and_keeps_replaced_action_alive(clean_scene, mods):
    scene_read, scene_write, compat = mods
    obj = make_rig()
    skel = scene_read.read_skeleton(obj)
    rot, trans = random_motion(10, skel.n_joints)
    src, writer = compat.new_action_for(obj, "Source")
    fc = writer.new('pose.bones["Root"].location', 0)
    fc.keyframe_points.add(2)
    fc.keyframe_points.foreach_set("co", [1.0, 0.0, 10.0, 1.0])
    compat.assign_action(obj, src, writer.slot)
    clean_scene.timeline_markers.new("punch", frame=5)
    users_before = src.users
    result = scene_write.write_result(clean_scene, obj, FakeMotion(rot, trans, {}), skel.names, mode='ACTIVE')
    assert obj.animation_data.action == result
    assert [a.name for a in scene_read.armature_actions(obj)] == ["Source"]
    # the replaced source still has a user (stashed like the Action editor does)
    assert src.users >= users_before
    assert result[scene_read.REPLACED_PROP] == "Source"
    # and its marker still maps onto it
    data = scene_read.read_scene(clean_scene, obj, actions=[src])
    assert [(kp.label, kp.row) for kp in data.db.key_poses] == [("punch", 4)]
    assert data.warnings == []


def test_quaternion_signs_are_continuous(mods):
    _, scene_write, _ = mods
    q = np.array([[0, 0, 0, 1.0], [0, 0, 0.1, -0.99], [0, 0, -0.2, 0.98]])
    out = scene_write.continuous_quaternions(q)
    assert np.all(np.einsum("fi,fi->f", out[1:], out[:-1]) > 0)
    assert np.allclose(np.abs(out), np.abs(q))


def test_euler_bones_through_gimbal_lock_write_no_flip(clean_scene, mods):
    """Every Euler-mode bone turns through its gimbal lock (middle angle 60 ->
    120 degrees).  The written curves stay continuous, so Blender's own
    interpolation between two keys (what retiming and sub-frames show) is a
    small turn, not a half-turn spin; the pose at every key is the motion's."""
    from scipy.spatial.transform import Rotation
    from keypose_addon.core.database import forward_kinematics
    scene_read, scene_write, compat = mods
    obj = make_rig()
    for bone, rmode in MODES.items():
        obj.pose.bones[bone].rotation_mode = rmode
    bpy.context.view_layer.update()
    skel = scene_read.read_skeleton(obj)
    n = 41
    t = np.linspace(0.0, 1.0, n)
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, skel.n_joints, 1))
    for j, name in enumerate(skel.names):
        mode = MODES.get(name, 'XYZ')
        seq = mode.lower() if mode in ('XYZ', 'XZY', 'YXZ', 'YZX', 'ZXY', 'ZYX') else 'xyz'
        angles = np.column_stack([0.3 + 0.4 * t, np.radians(60 + 60 * t + 0.37), -0.2 + 0.5 * t])
        rot[:, j] = Rotation.from_euler(seq, angles).as_quat()
    trans = np.zeros((n, skel.n_joints, 3))
    clean_scene.frame_set(1)
    action = scene_write.write_result(clean_scene, obj, FakeMotion(rot, trans, {}), skel.names, mode='ACTIVE')
    steps = []
    for fc in compat.action_fcurves(action, obj):
        if fc.data_path.endswith("rotation_euler"):
            values = np.array([kp.co[1] for kp in fc.keyframe_points])
            steps.append(np.abs(np.diff(values)).max())
    assert len(steps) == 3 * sum(m in ('XYZ', 'XZY', 'YXZ', 'YZX', 'ZXY', 'ZYX') for m in MODES.values())
    assert max(steps) < np.radians(10), np.degrees(max(steps))
    expected = forward_kinematics(skel, rot, trans)
    for row in range(0, n - 1, 4):
        clean_scene.frame_set(1 + row)
        assert np.abs(pose_heads(obj, skel.names) - expected[row]).max() < MM
        # half-way between two keys: near both neighbours, as a slerp would be
        clean_scene.frame_set(1 + row, subframe=0.5)
        mid = pose_heads(obj, skel.names)
        gap = np.linalg.norm(expected[row + 1] - expected[row], axis=-1).max()
        assert np.linalg.norm(mid - 0.5 * (expected[row] + expected[row + 1]), axis=-1).max() < gap + MM
