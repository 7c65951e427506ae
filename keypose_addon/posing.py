"""Postures on the armature: save and restore its pose, pose it in a row of
the built database, jump to and show a posture, read its joint positions."""
import numpy as np

from .scene_write import bone_channels


def save_pose(obj):
    """The armature's current pose-bone channels (to undo a preview)."""
    return {pb.name: (tuple(pb.location), tuple(pb.rotation_quaternion), tuple(pb.rotation_euler),
                      tuple(pb.rotation_axis_angle), tuple(pb.scale)) for pb in obj.pose.bones}


def restore_pose(obj, saved):
    for pb in obj.pose.bones:
        vals = saved.get(pb.name)
        if vals is not None:
            pb.location, pb.rotation_quaternion, pb.rotation_euler, pb.rotation_axis_angle, pb.scale = vals


def apply_posture(obj, view, clip, row):
    """Pose the armature in row ``row`` of clip ``clip`` of the built
    database (every bone in its own rotation mode).  This is the preview:
    it holds until the next frame change re-evaluates the animation, so it
    shows the source posture even when a generated action is active."""
    c = view.db.clips[clip]
    rot = c.rotations[row]
    loc = c.translations[row]
    for j, name in enumerate(view.db.skeleton.names):
        pb = obj.pose.bones.get(name)
        if pb is None:
            continue
        suffix, values = bone_channels(pb.rotation_mode, rot[None, j])
        setattr(pb, suffix, tuple(values[0]))
        pb.location = tuple(loc[j])


def show_posture(scene, view, clip, row):
    """Jump to the posture's scene frame (timeline feedback) and pose the
    armature in it exactly."""
    frame = int(round(view.scene_frame(clip, row)))
    if frame != scene.frame_current:
        scene.frame_set(frame)
    obj = scene.keypose.armature
    if obj is not None and obj.type == 'ARMATURE' and obj.name == view.entry.armature:
        apply_posture(obj, view, clip, row)


def armature_positions(obj, names):
    """World positions (J, 3) of the pose bones' heads for the core's joints."""
    mw = obj.matrix_world
    out = np.zeros((len(names), 3))
    for j, n in enumerate(names):
        pb = obj.pose.bones.get(n)
        if pb is not None:
            out[j] = tuple(mw @ pb.head)
    return out
