"""Rigs built by script for the production-rig tests: an armature whose legs
follow keyed IK targets, and a plain FK armature parented to an animated
Empty.  Small on purpose (the Blender tier runs on six Blender lines)."""
from __future__ import annotations

import numpy as np

from tests import builders

# (name, parent, head, tail): Z up, the character faces -Y
BODY = [
    ("Hips", None, (0, 0, 0.9), (0, 0, 1.0)),
    ("Spine", "Hips", (0, 0, 1.0), (0, 0, 1.3)),
    ("Neck", "Spine", (0, 0, 1.3), (0, 0, 1.45)),
    ("Head", "Neck", (0, 0, 1.45), (0, 0, 1.65)),
    ("Shoulder.L", "Spine", (0.05, 0, 1.28), (0.18, 0, 1.28)),
    ("UpperArm.L", "Shoulder.L", (0.18, 0, 1.28), (0.46, 0, 1.28)),
    ("LowerArm.L", "UpperArm.L", (0.46, 0, 1.28), (0.72, 0, 1.28)),
    ("Hand.L", "LowerArm.L", (0.72, 0, 1.28), (0.8, 0, 1.28)),
    ("Shoulder.R", "Spine", (-0.05, 0, 1.28), (-0.18, 0, 1.28)),
    ("UpperArm.R", "Shoulder.R", (-0.18, 0, 1.28), (-0.46, 0, 1.28)),
    ("LowerArm.R", "UpperArm.R", (-0.46, 0, 1.28), (-0.72, 0, 1.28)),
    ("Hand.R", "LowerArm.R", (-0.72, 0, 1.28), (-0.8, 0, 1.28)),
    ("Thigh.L", "Hips", (0.1, 0, 0.9), (0.1, -0.02, 0.48)),
    ("Shin.L", "Thigh.L", (0.1, -0.02, 0.48), (0.1, 0, 0.06)),
    ("Foot.L", "Shin.L", (0.1, 0, 0.06), (0.1, -0.12, 0.02)),
    ("Thigh.R", "Hips", (-0.1, 0, 0.9), (-0.1, -0.02, 0.48)),
    ("Shin.R", "Thigh.R", (-0.1, -0.02, 0.48), (-0.1, 0, 0.06)),
    ("Foot.R", "Shin.R", (-0.1, 0, 0.06), (-0.1, -0.12, 0.02)),
]
IK = [("IK.L", None, (0.1, 0, 0.06), (0.1, 0.1, 0.06)), ("Pole.L", None, (0.1, -0.6, 0.5), (0.1, -0.7, 0.5)),
      ("IK.R", None, (-0.1, 0, 0.06), (-0.1, 0.1, 0.06)), ("Pole.R", None, (-0.1, -0.6, 0.5), (-0.1, -0.7, 0.5))]


def put(writer, path, index, group, frames, values):
    fc = writer.new(path, index, group)
    fc.keyframe_points.add(len(frames))
    fc.keyframe_points.foreach_set("co", np.column_stack([frames, values]).astype(np.float32).ravel())
    fc.update()
    return fc


def ik_walker(compat, frames=120, period=30, step=0.4):
    """Legs on IK (targets and poles keyed, thighs and shins never keyed):
    the hips travel -Y at ``step`` per half cycle, each foot target stays
    planted for half a cycle and swings forward the other half.
    Returns (obj, action)."""
    import bpy

    obj = builders.make_armature("IKWalker", BODY + IK, select=True, connect="touching")
    for name, *_ in IK:
        obj.data.bones[name].use_deform = False
    for side in "LR":
        ik = obj.pose.bones[f"Shin.{side}"].constraints.new('IK')
        ik.target, ik.subtarget = obj, f"IK.{side}"
        ik.pole_target, ik.pole_subtarget = obj, f"Pole.{side}"
        ik.pole_angle = -np.pi / 2
        ik.chain_count = 2
        rot = obj.pose.bones[f"Foot.{side}"].constraints.new('COPY_ROTATION')
        rot.target, rot.subtarget = obj, f"IK.{side}"
    action, writer = compat.new_action_for(obj, "IKWalk")
    t = np.arange(frames, dtype=np.float64)
    f = 1 + t
    speed = step / (period / 2)
    # the pose bones' location is in bone space: Hips' Y axis is world +Z, Z axis is world -Y
    put(writer, 'pose.bones["Hips"].location', 2, "Hips", f, speed * t)
    put(writer, 'pose.bones["Hips"].location', 1, "Hips", f, 0.02 * np.cos(4 * np.pi * t / period) - 0.05)
    for side, phase in (("L", 0.0), ("R", 0.5)):
        cycle = (t / period + phase) % 1.0
        n_cycle = np.floor(t / period + phase)
        planted = cycle < 0.5
        swing = np.where(planted, 0.0, (cycle - 0.5) * 2)
        # planted half a step ahead of the hips when the stance starts, then
        # swung one stride (2 * step) further
        base = -2 * step * (n_cycle - phase) - step / 2
        y = np.where(planted, base, base - 2 * step * (3 * swing ** 2 - 2 * swing ** 3))
        z = np.where(planted, 0.0, 0.12 * np.sin(np.pi * swing))
        # IK.* point +Y with no roll: their local axes are the world's
        put(writer, f'pose.bones["IK.{side}"].location', 1, f"IK.{side}", f, y)
        put(writer, f'pose.bones["IK.{side}"].location', 2, f"IK.{side}", f, z)
        put(writer, f'pose.bones["Pole.{side}"].location', 2, f"Pole.{side}", f, -speed * t)
        arm = 0.4 * np.sin(2 * np.pi * (t / period + phase))
        for i, v in enumerate((np.cos(arm / 2), np.sin(arm / 2), 0 * arm, 0 * arm)):
            put(writer, f'pose.bones["UpperArm.{side}"].rotation_quaternion', i, f"UpperArm.{side}", f, v)
    compat.assign_action(obj, action, writer.slot)
    bpy.context.view_layer.update()
    return obj, action


def parented_to_empty(compat, frames=60):
    """A plain FK armature (keys on its own bones only) parented to an Empty
    that travels and turns.  Returns (obj, empty, action)."""
    import bpy

    scene = bpy.context.scene
    empty = bpy.data.objects.new("Carrier", None)
    scene.collection.objects.link(empty)
    obj = builders.make_armature("Carried", BODY, select=True, connect="touching")
    obj.parent = empty
    t = np.arange(frames, dtype=np.float64)
    f = 1 + t
    eaction, ewriter = compat.new_action_for(empty, "CarrierMove")
    put(ewriter, "location", 0, "Object", f, 0.05 * t)
    put(ewriter, "location", 1, "Object", f, 1.5 * np.sin(t / 20))
    put(ewriter, "rotation_euler", 2, "Object", f, 0.04 * t)
    compat.assign_action(empty, eaction, ewriter.slot)
    action, writer = compat.new_action_for(obj, "Sway")
    for bone, amp in (("Spine", 0.3), ("Thigh.L", 0.6), ("Shin.L", 0.5), ("Thigh.R", -0.6), ("UpperArm.L", 0.8)):
        a = amp * np.sin(2 * np.pi * t / 30)
        for i, v in enumerate((np.cos(a / 2), np.sin(a / 2), 0 * a, 0 * a)):
            put(writer, f'pose.bones["{bone}"].rotation_quaternion', i, bone, f, v)
    compat.assign_action(obj, action, writer.slot)
    bpy.context.view_layer.update()
    return obj, empty, action


def evaluated_heads(scene, obj, names, frame):
    """World heads of ``names`` as Blender evaluates the scene at ``frame``."""
    import bpy

    scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mw = np.array(ev.matrix_world)
    heads = np.array([tuple(ev.pose.bones[n].head) for n in names])
    return heads @ mw[:3, :3].T + mw[:3, 3]


def addon_modules(addon_module, names):
    """{name: the installed add-on's submodule} (not the repository's copy)."""
    import importlib

    return {name: importlib.import_module(f"{addon_module.__name__}.{name}") for name in names}
