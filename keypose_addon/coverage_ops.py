"""The key poses the graph lost: a sub-panel that lists them with the
reason, and one button that applies the change keeping the most of them
(``core.lost.best_fix``: a smaller transition window or a larger threshold)
and rebuilds."""
from __future__ import annotations

import bpy

from . import gui, operators, pipeline, state
from .core.lost import CLIP_END, best_fix
from .core.threshold import round_up

SHOWN = 8     # lost key poses listed in the panel (the rest: Build's report / console)


def _fix_of(scene):
    view = state.current_build(scene)
    return None if view is None else best_fix(view.graph)


def fix_label(fix) -> str:
    kind, value = fix
    return f"Use Window {value}" if kind == "window" else f"Use Threshold {round_up(value)}"


class KEYPOSE_OT_keep_lost_key_poses(bpy.types.Operator):
    """Apply the transition window or threshold that keeps the most lost key poses, and rebuild"""
    bl_idname = "keypose.keep_lost_key_poses"
    bl_label = "Keep Lost Key Poses"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if not operators._poll_armature(cls, context):
            return False
        if _fix_of(context.scene) is None:
            if hasattr(cls, "poll_message_set"):
                cls.poll_message_set("Build first; no change of window or threshold keeps a lost key pose")
            return False
        return True

    def execute(self, context):
        scene = context.scene
        settings = scene.keypose
        kind, value = _fix_of(scene)
        before = settings.window, settings.auto_threshold, settings.threshold
        if kind == "window":
            settings.window = int(value)
        else:
            settings.auto_threshold = False
            settings.threshold = float(value)
        try:
            entry = pipeline.build_for_scene(scene)
        except Exception as exc:
            settings.window, settings.auto_threshold, settings.threshold = before
            return operators._fail(self, exc)
        st = entry.graph.stats
        self.report({'INFO'}, f"{fix_label((kind, value))}: {st['key_poses_reachable']}/{st['key_poses']} "
                              f"key poses on the graph")
        state.refresh_images(scene)
        return {'FINISHED'}


class KEYPOSE_PT_lost(gui.Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_lost"
    bl_label = "Lost Key Poses"
    bl_parent_id = "KEYPOSE_PT_main"

    @classmethod
    def poll(cls, context):
        view = state.current_build(context.scene)
        return view is not None and bool(view.graph.stats.get("lost"))

    def draw(self, context):
        layout = self.layout
        view = state.current_build(context.scene)
        st = view.graph.stats
        lost = st.get("lost", [])
        col = layout.column(align=True)
        if not st.get("coverage_goal_met", True):
            col.alert = True
            col.label(text=f"{len(lost)} of {st['key_poses']} key poses are off the graph", icon='ERROR')
        for e in lost[:SHOWN]:
            why = ("near a take's end" if e["reason"] == CLIP_END else
                   "no transition" if e["reason"] == "no transition" else "cut off")
            col.label(text=f"{e['label']}: {why}", icon='DOT')
        if len(lost) > SHOWN:
            col.label(text=f"... and {len(lost) - SHOWN} more (Build's report)")
        fix = best_fix(view.graph)
        if fix is not None:
            layout.operator(KEYPOSE_OT_keep_lost_key_poses.bl_idname, text=fix_label(fix), icon='CHECKMARK')


classes = (KEYPOSE_OT_keep_lost_key_poses, KEYPOSE_PT_lost)
register, unregister = bpy.utils.register_classes_factory(classes)
