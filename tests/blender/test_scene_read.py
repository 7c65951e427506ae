"""scene_read: the core sees exactly the pose Blender evaluates, and the key poses
the animator marked."""
import importlib
import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.builders import make_armature  # noqa: E402

MM = 1e-3


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return (importlib.import_module(base + ".scene_read"), importlib.import_module(base + ".compat"))


def heads(obj, names):
    mw = obj.matrix_world
    return np.array([tuple(mw @ obj.pose.bones[n].head) for n in names])


def import_bvh(path, compat, scale=0.01):
    with compat.bvh_importer_fixed():
        assert bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale) == {'FINISHED'}
    return bpy.context.object


def test_bandai_clip_fk_matches_evaluated_pose(clean_scene, mods, fight_dir):
    """The core FK of a read clip == obj.matrix_world @ pose_bone.head (1 mm)."""
    scene_read, compat = mods
    obj = import_bvh(fight_dir / "dataset-1_punch_normal_001.bvh", compat)
    # a moved, turned armature object: the world matrix must be respected
    obj.location = (2.0, -1.0, 0.5)
    obj.rotation_euler = (0.0, 0.0, math.radians(70))
    bpy.context.view_layer.update()
    data = scene_read.read_scene(clean_scene, obj, actions=[obj.animation_data.action])
    clip = data.db.clips[0]
    assert clip.first_frame == 1
    assert clip.n_frames == len(compat.action_fcurves(obj.animation_data.action, obj)[0].keyframe_points)
    positions = data.db.positions(0)
    frames = sorted(set(range(0, clip.n_frames, 5)) | {clip.n_frames - 1})
    worst = 0.0
    for row in frames:
        clean_scene.frame_set(clip.first_frame + row)
        worst = max(worst, np.abs(heads(obj, data.db.skeleton.names) - positions[row]).max())
    assert worst < MM, f"core FK differs from Blender's pose by {worst * 1000:.3f} mm"
    # the head of a standing fighter is about 1.4-1.5 m above the object origin
    head = data.db.skeleton.index("Head")
    assert 1.2 < positions[0, head, 2] - 0.5 < 1.8


def test_bandai_clip_agrees_with_core_bvh_reader(clean_scene, mods, fight_dir):
    scene_read, compat = mods
    from keypose_addon.core.bvh import read_bvh
    from keypose_addon.core.database import forward_kinematics

    path = fight_dir / "dataset-1_kick_normal_001.bvh"
    obj = import_bvh(path, compat)
    data = scene_read.read_scene(clean_scene, obj, actions=[obj.animation_data.action])
    skel, clip, _ = read_bvh(path, scale=0.01)
    ref = forward_kinematics(skel, clip.rotations, clip.translations)
    order = [skel.names.index(n) for n in data.db.skeleton.names]
    assert np.abs(data.db.positions(0) - ref[:, order]).max() < MM


def make_rig(name="Rig"):
    """An armature with an odd rest pose: rolls, connected bones."""
    spec = [("Root", None, (0, 0, 1), (0, 0.3, 1.2), 0.3, False),
            ("A", "Root", (0.1, 0.2, 1.3), (0.4, 0.3, 1.6), 1.0, False),
            ("B", "A", (0.4, 0.3, 1.6), (0.5, 0.9, 1.7), -0.7, True),
            ("C", "B", (0.6, 1.0, 1.6), (0.6, 1.2, 1.2), 2.0, False),
            ("D", "Root", (-0.2, 0.0, 0.9), (-0.3, -0.5, 0.4), 0.0, False),
            ("E", "D", (-0.3, -0.5, 0.4), (-0.3, -0.4, 0.0), 0.5, True),
            ("F", "E", (-0.3, -0.4, 0.0), (-0.1, -0.7, 0.0), 1.2, False),
            ("G", "Root", (0.0, 0.1, 1.5), (0.0, 0.1, 1.9), 0.1, False)]
    return make_armature(name, spec)


MODES = {"Root": 'QUATERNION', "A": 'XYZ', "B": 'XZY', "C": 'YXZ', "D": 'YZX', "E": 'ZXY', "F": 'ZYX',
         "G": 'AXIS_ANGLE'}


def key_random_action(obj, compat, name, frames, seed, sparse=False):
    """An action with location + rotation keys in each bone's mode; with
    ``sparse`` only some frames are keyed (Bezier in between)."""
    rng = np.random.default_rng(seed)
    action, writer = compat.new_action_for(obj, name)
    keyed = frames if not sparse else frames[::4]
    for bone, mode in MODES.items():
        obj.pose.bones[bone].rotation_mode = mode
        path = f'pose.bones["{bone}"].'
        if mode == 'QUATERNION':
            channels = ("rotation_quaternion", 4)
        elif mode == 'AXIS_ANGLE':
            channels = ("rotation_axis_angle", 4)
        else:
            channels = ("rotation_euler", 3)
        values = rng.normal(scale=0.8, size=(len(keyed), channels[1]))
        if mode == 'QUATERNION':
            values[:, 0] += 2.0
        for i in range(channels[1]):
            fc = writer.new(path + channels[0], i, group=bone)
            fc.keyframe_points.add(len(keyed))
            fc.keyframe_points.foreach_set("co", np.column_stack([keyed, values[:, i]]).astype(np.float32).ravel())
            fc.update()
        loc = rng.normal(scale=0.1, size=(len(keyed), 3))
        for i in range(3):
            fc = writer.new(path + "location", i, group=bone)
            fc.keyframe_points.add(len(keyed))
            fc.keyframe_points.foreach_set("co", np.column_stack([keyed, loc[:, i]]).astype(np.float32).ravel())
            fc.update()
    return action, writer.slot


@pytest.mark.parametrize("sparse", [False, True], ids=["every-frame", "sparse-keys"])
def test_every_rotation_mode_and_object_transform(clean_scene, mods, sparse):
    scene_read, compat = mods
    obj = make_rig()
    obj.location = (1.0, 2.0, -0.5)
    obj.rotation_euler = (0.3, -0.2, 1.1)
    obj.scale = (1.5, 1.5, 1.5)
    frames = np.arange(10, 31, dtype=float)
    action, slot = key_random_action(obj, compat, "Random", frames, seed=3, sparse=sparse)
    compat.assign_action(obj, action, slot)
    bpy.context.view_layer.update()
    data = scene_read.read_scene(clean_scene, obj, actions=[action])
    clip = data.db.clips[0]
    assert (clip.first_frame, clip.n_frames) == (10, 21)
    names = data.db.skeleton.names
    assert names[0] == "Root" and set(names) == set(MODES)
    positions = data.db.positions(0)
    for row in range(clip.n_frames):
        clean_scene.frame_set(clip.first_frame + row)
        err = np.abs(heads(obj, names) - positions[row]).max()
        assert err < MM, f"frame {clip.first_frame + row}: {err * 1000:.3f} mm"


def two_clip_scene(clean_scene, compat, scene_read, strip_start=101, scale=1.0, repeat=1.0):
    obj = make_rig()
    a, slot_a = key_random_action(obj, compat, "ClipA", np.arange(1, 41, dtype=float), seed=1)
    b, slot_b = key_random_action(obj, compat, "ClipB", np.arange(1, 31, dtype=float), seed=2)
    compat.assign_action(obj, a, slot_a)                 # ClipA plays at frames 1..40
    # and only there: by default an active action holds its end poses over
    # the whole timeline and hides the NLA strips
    obj.animation_data.action_extrapolation = 'NOTHING'
    strip = compat.add_nla_strip(obj, b, strip_start, track_name="Clips", slot=slot_b)
    strip.scale = scale
    strip.repeat = repeat
    bpy.context.view_layer.update()
    return obj, a, b, strip


def test_markers_map_through_active_action_and_nla_strip(clean_scene, mods):
    scene_read, compat = mods
    obj, a, b, strip = two_clip_scene(clean_scene, compat, scene_read, strip_start=101, scale=2.0, repeat=2.0)
    # strip: 30-frame action (29 frames long) at scale 2, repeated twice -> 101..217
    assert strip.frame_end == pytest.approx(101 + 29 * 2 * 2)
    markers = clean_scene.timeline_markers
    markers.new("punch", frame=5)          # ClipA frame 5 -> row 4
    # ClipB is read as the strip plays it: one repetition, a row per scene frame (59 rows)
    markers.new("kick", frame=111)         # ClipB: 111 - 101 -> row 10 (action frame 6)
    markers.new("kick.001", frame=101 + 58 + 8)  # second repeat: row 8 (action frame 5)
    data = scene_read.read_scene(clean_scene, obj, actions=[a, b])
    assert data.warnings == []
    assert data.db.clips[1].n_frames == 29 * 2 + 1
    got = {kp.label: (data.actions[kp.clip], kp.row, kp.type) for kp in data.db.key_poses}
    assert got == {"punch": ("ClipA", 4, "punch"), "kick": ("ClipB", 10, "kick"), "kick.001": ("ClipB", 8, "kick")}
    # the key pose is the pose the animator sees at the marker
    for kp in data.db.key_poses:
        marker = markers[kp.label]
        clean_scene.frame_set(marker.frame)
        err = np.abs(heads(obj, data.db.skeleton.names) - data.db.positions(kp.clip)[kp.row]).max()
        assert err < MM, f"{kp.label}: {err * 1000:.3f} mm"


def test_marker_problems_are_warnings(clean_scene, mods):
    scene_read, compat = mods
    obj, a, b, strip = two_clip_scene(clean_scene, compat, scene_read)
    markers = clean_scene.timeline_markers
    markers.new("stance", frame=3)
    markers.new("guard", frame=3)           # same frame as 'stance'
    markers.new("007", frame=8)             # no type
    markers.new("punch", frame=70)          # between ClipA (1..40) and the strip (101..130)
    markers.new("kick", frame=120)
    data = scene_read.read_scene(clean_scene, obj, actions=[a, b])
    assert [kp.label for kp in data.db.key_poses] == ["guard", "kick"]  # sorted by frame, then name
    text = "\n".join(data.warnings)
    assert len(data.warnings) == 3, text
    assert "'007'" in text and "no key-pose type" in text
    assert "'punch' at frame 70 is outside every source action" in text
    assert "'guard' and 'stance' mark the same frame" in text


def test_excluded_action_markers_are_skipped_quietly(clean_scene, mods):
    scene_read, compat = mods
    obj, a, b, strip = two_clip_scene(clean_scene, compat, scene_read)
    clean_scene.timeline_markers.new("kick", frame=120)
    clean_scene.timeline_markers.new("punch", frame=10)
    data = scene_read.read_scene(clean_scene, obj, actions=[a])
    assert [kp.label for kp in data.db.key_poses] == ["punch"] and data.warnings == []


def test_pose_markers_are_key_poses(clean_scene, mods):
    scene_read, compat = mods
    obj, a, b, strip = two_clip_scene(clean_scene, compat, scene_read)
    pm = b.pose_markers.new("slash.002")
    pm.frame = 12
    data = scene_read.read_scene(clean_scene, obj, actions=[a, b])
    (kp,) = data.db.key_poses
    assert (data.actions[kp.clip], kp.row, kp.type, kp.label) == ("ClipB", 11, "slash", "slash.002")
    assert data.sources == ["pose_marker"]


def test_sync_actions_keeps_toggles(clean_scene, mods):
    scene_read, compat = mods
    obj, a, b, strip = two_clip_scene(clean_scene, compat, scene_read)
    settings = clean_scene.keypose
    settings.armature = obj
    # choosing the armature lists its actions at once; a sync then has nothing to add
    assert [it.action.name for it in settings.actions] == ["ClipA", "ClipB"]
    added, removed = scene_read.sync_actions(settings, obj)
    assert added == [] and removed == []
    settings.actions[0].include = False
    extra, _ = key_random_action(obj, compat, "Alpha", np.arange(1, 5, dtype=float), seed=4)
    added, removed = scene_read.sync_actions(settings, obj)
    assert added == ["Alpha"]
    assert [(it.action.name, it.include) for it in settings.actions] == [
        ("Alpha", True), ("ClipA", False), ("ClipB", True)]
    assert [x.name for x in scene_read.included_actions(settings, obj)] == ["Alpha", "ClipB"]
    bpy.data.actions.remove(extra)
    added, removed = scene_read.sync_actions(settings, obj)
    assert added == [] and len(removed) == 1
    assert [it.action.name for it in settings.actions] == ["ClipA", "ClipB"]


def test_fingerprint_changes_with_keys_and_markers(clean_scene, mods, addon_module):
    scene_read, compat = mods
    fingerprint = importlib.import_module(addon_module.__name__ + ".scene_fingerprint")
    obj, a, b, strip = two_clip_scene(clean_scene, compat, scene_read)
    fp = fingerprint.scene_fingerprint(clean_scene, obj, None, actions=[a, b])
    assert fp == fingerprint.scene_fingerprint(clean_scene, obj, None, actions=[a, b])
    clean_scene.timeline_markers.new("punch", frame=4)
    fp2 = fingerprint.scene_fingerprint(clean_scene, obj, None, actions=[a, b])
    assert fp2 != fp
    fc = compat.action_fcurves(a, obj)[0]
    fc.keyframe_points[3].co.y += 0.25
    assert fingerprint.scene_fingerprint(clean_scene, obj, None, actions=[a, b]) != fp2


def test_no_armature_or_actions_is_a_clear_error(clean_scene, mods):
    scene_read, compat = mods
    with pytest.raises(ValueError, match="Choose an armature"):
        scene_read.read_scene(clean_scene, None)
    obj = make_rig()
    with pytest.raises(ValueError, match="No source actions"):
        scene_read.read_scene(clean_scene, obj)
