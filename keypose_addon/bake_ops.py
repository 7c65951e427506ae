"""Bake for KeyPose: the operator (a button beside the source actions) and
the CLI's ``bake`` command / ``--bake`` flag.  The bake itself is
scene_bake.py: visual keys of the deform bones on a plain FK copy of the
rig, new actions, the sources untouched."""
from __future__ import annotations

import bpy

from . import operators, scene_bake, scene_read


def _included(scene, obj):
    settings = scene.keypose
    return scene_read.included_actions(settings if settings.armature == obj else None, obj)


def bake_for_scene(scene, obj=None, *, use=True):
    """Bake the included source actions of the panel's armature (or ``obj``);
    with ``use`` the panel then reads the baked copy.  Returns the BakeResult."""
    settings = scene.keypose
    obj = obj or settings.armature
    result = scene_bake.bake(scene, obj, _included(scene, obj))
    if use:
        scene_bake.use_baked(settings, result)
    return result


class KEYPOSE_OT_bake_actions(bpy.types.Operator):
    """Bake the motion Blender plays (constraints, IK, drivers, an animated parent) into new actions on a plain \
FK copy of the rig's deform bones; the source actions and the rig stay as they are"""
    bl_idname = "keypose.bake_actions"
    bl_label = "Bake for KeyPose"
    bl_options = {'REGISTER', 'UNDO'}

    use_baked: bpy.props.BoolProperty(
        name="Use the Baked Copy", default=True,
        description="Choose the baked copy as the panel's armature, with the baked actions as its source actions")

    @classmethod
    def poll(cls, context):
        if not (operators._poll_armature(cls, context) and operators._poll_not_building(cls)):
            return False
        if scene_bake.is_baked_rig(context.scene.keypose.armature):
            if hasattr(cls, "poll_message_set"):
                cls.poll_message_set("This armature is a baked copy already")
            return False
        return True

    def execute(self, context):
        try:
            result = bake_for_scene(context.scene, use=self.use_baked)
        except Exception as exc:       # every failure is one line in the status bar
            return operators._fail(self, exc)
        self.report({'INFO'}, result.message())
        if result.scaled:
            self.report({'WARNING'}, f"{len(result.scaled)} bones scale in the evaluated motion (e.g. "
                                     f"{result.scaled[0]!r}): their scale is keyed, so the copy is read as "
                                     f"Blender plays it")
        return {'FINISHED'}


def add_cli_command(sub, common):
    """The CLI's ``bake`` command (``common``: cli.py's input/output options)."""
    sp = sub.add_parser("bake", help="bake the armature's source actions onto a plain FK copy (visual keys of "
                                     "the deform bones, new actions; --out saves the .blend)")
    common(sp, graph=False)
    return sp


def add_cli_flag(group):
    group.add_argument("--bake", action="store_true",
                       help="bake the source actions first (as the bake command) and build on the baked copy")


def cli_bake(args, obj, report):
    """The CLI's ``bake`` command and ``--bake`` flag: returns the armature
    to go on with (the baked copy)."""
    result = bake_for_scene(bpy.context.scene, obj)
    report["bake"] = {"rig": result.rig.name, "source_rig": obj.name, "actions": [a.name for a in result.actions],
                      "sources": result.sources, "frames": result.frames, "bones": len(result.rig.data.bones),
                      "seconds": round(result.seconds, 3), "reasons": result.reasons, "scaled_bones": result.scaled,
                      "message": result.message()}
    return result.rig


classes = (KEYPOSE_OT_bake_actions,)
register, unregister = bpy.utils.register_classes_factory(classes)
