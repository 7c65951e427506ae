"""BVH files onto one armature without Blender's importer.

Blender's importer (``bpy.ops.import_anim.bvh``) parses every file in Python
line by line, makes an armature per file and keys every frame through
``keyframe_points`` one at a time; on short clips most of its time goes to
the armature and object it makes and the add-on then deletes.  Here the
core's reader parses each file with numpy, ONE armature is built the way the
importer builds it (core/bvh_layout.py: same heads, tails, rolls,
connections, rotation modes, axis conversion) and each clip becomes one
action written in bulk (scene_write.write_action).  The channels are the
importer's, so a clip plays the same joint positions either way.
"""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from .core.bvh import Y_UP_TO_Z_UP, BVHFile
from .core.bvh_layout import BoneLayout, bone_layout, pose_channels
from .scene_channels import Keyed
from .scene_write import write_action


def build_armature(context, name: str, layout: BoneLayout):
    """A new armature object in the active collection, bones as the importer
    makes them, Y-up file axes turned Z-up like its default axis conversion."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    context.collection.objects.link(obj)
    for other in context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT', toggle=False)
    bones = []
    for j, bone_name in enumerate(layout.names):
        bone = arm.edit_bones.new(bone_name)
        bone.head = layout.heads[j]
        bone.tail = layout.tails[j]
        bones.append(bone)
    for j, bone in enumerate(bones):
        if layout.parents[j] >= 0:
            bone.parent = bones[layout.parents[j]]
            bone.use_connect = bool(layout.connected[j])
    # edit bones are invalid once edit mode ends: keep names only
    del bones
    bpy.ops.object.mode_set(mode='OBJECT', toggle=False)
    axis = np.eye(4)
    axis[:3, :3] = Y_UP_TO_Z_UP
    # what the importer's matrix_world + transform_apply(rotation=True) does
    arm.transform(Matrix(axis.tolist()))
    for j, bone_name in enumerate(layout.names):
        obj.pose.bones[bone_name].rotation_mode = layout.rotation_modes[j]
    return obj


def rest_in_file_axes(obj, names) -> np.ndarray:
    """(J, 3, 3) bone rest orientations in the BVH file's axes."""
    bones = obj.data.bones
    world = np.array([np.array(bones[n].matrix_local)[:3, :3] for n in names])
    return np.einsum("ba,jbc->jac", Y_UP_TO_Z_UP, world)      # A^T M


def key_clip(obj, bvh: BVHFile, layout: BoneLayout, rest, name: str):
    """A new action on ``obj`` playing ``bvh``'s clip from frame 1, keyed on
    the channels the importer keys.  Returns ``(action, slot, keyed)``:
    ``keyed`` (scene_channels.Keyed) holds the values as keyed, for a build
    in the same run to read instead of the F-curves."""
    rotations, locations = pose_channels(bvh, rest)
    keyed = Keyed(first=1, n=len(rotations))
    action, slot = write_action(obj, rotations, locations, layout.names, name=name, start_frame=1,
                                location_joints=layout.has_location, rotation_joints=layout.has_rotation,
                                keep=keyed.curves)
    return action, slot, keyed
