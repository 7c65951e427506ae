"""Suggested key poses in Blender: operators, the list on the scene, the panel.

*Suggest Key Poses* reads the armature's included actions and markers
(``scene_read.read_scene``), asks the core (``core.suggest``) for candidate
frames typed from the marked key poses, and fills ``scene.keypose_suggest``
(saved with the .blend).  Nothing is marked until the user accepts: an
accepted suggestion goes through ``keypose.mark_key_pose`` like a marker
made by hand (undoable), a rejected one leaves the list.  Until then the
suggestions show as dim lines on the timeline and dope sheet (a draw
callback: the user's markers are not touched) and as hollow rings on the
latent map.
"""
from __future__ import annotations

import json
import os

import bpy
from bpy.props import BoolProperty, CollectionProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import compat, gui, scene_read, state
from .core import suggest as core_suggest



class KEYPOSE_PG_suggestion(bpy.types.PropertyGroup):
    """One suggested key pose (not a marker until accepted)."""
    action: StringProperty(name="Action", description="Source action the suggested pose is in")
    row: IntProperty(name="Row", description="Frame of the pose counted from the action's first key (0-based)")
    frame: IntProperty(name="Frame", description="Scene frame at which the pose plays")
    type: StringProperty(name="Type", description="Key-pose type the marker gets when accepted "
                                                  "(edit it before accepting an unknown one)")
    confidence: FloatProperty(name="Confidence", min=0.0, max=1.0, subtype='FACTOR',
                              description="How sure the type is: the nearest labelled key poses' vote "
                                          "times their closeness")
    kinds: StringProperty(name="Why", description="The extremes of the motion at this frame")
    new_type: StringProperty(name="Possible New Type",
                             description="Unknown suggestions that look alike share this name")


class KEYPOSE_PG_suggestions(bpy.types.PropertyGroup):
    items: CollectionProperty(type=KEYPOSE_PG_suggestion)
    index: IntProperty(name="Suggestion", default=0)
    armature: StringProperty(default="", description="Armature the suggestions were made for")
    min_confidence: FloatProperty(name="Accept Above", default=0.6, min=0.0, max=1.0, subtype='FACTOR',
                                  description="Accept Above marks every typed suggestion at least this confident")
    min_spacing: FloatProperty(name="Spacing", default=core_suggest.MIN_SPACING_S, min=0.05, soft_max=2.0,
                               unit='TIME_ABSOLUTE', precision=2,
                               description="Least time between two suggestions in one action (seconds)")
    show_timeline: BoolProperty(name="Show on Timeline", default=True,
                                description="Draw suggestions as dim lines on the timeline and dope sheet")
    show_map: BoolProperty(name="Show on Map", default=True,
                           description="Draw suggestions as hollow rings on the latent map")
    summary: StringProperty(default="")


# ---------------------------------------------------------------------------
# the one code path (operators and CLI)
# ---------------------------------------------------------------------------
def suggest_for_scene(scene, obj=None, *, min_spacing=None):
    """Read the scene and suggest.  Returns ``(scene data, SuggestionResult)``;
    ValueError with a user-facing message when there is nothing to read."""
    settings = scene.keypose
    obj = obj or settings.armature
    if obj is None:
        raise ValueError("Choose an armature first (KeyPose panel > Armature)")
    if not len(settings.actions):
        scene_read.sync_actions(settings, obj)
    data = scene_read.read_scene(scene, obj, settings)
    spacing = scene.keypose_suggest.min_spacing if min_spacing is None else float(min_spacing)
    if not (spacing > 0):
        raise ValueError(f"The spacing between suggestions must be positive, not {spacing}")
    return data, core_suggest.suggest_key_poses(data.db, min_spacing=spacing)


def fill_list(scene, obj, data, result):
    """Replace the scene's suggestion list with ``result``."""
    holder = scene.keypose_suggest
    holder.items.clear()
    for s in result.suggestions:
        it = holder.items.add()
        clip = data.db.clips[s.clip]
        it.action = clip.name
        it.row = s.frame
        it.frame = int(round(data.scene_frame(obj, s.clip, s.frame)))
        it.type = s.type
        it.confidence = s.confidence
        it.kinds = ", ".join(s.kinds)
        it.new_type = f"new{s.group + 1}" if s.group >= 0 else ""
    holder.index = 0
    holder.armature = obj.name
    n_unknown = sum(s.type == core_suggest.UNKNOWN for s in result.suggestions)
    holder.summary = (f"{len(result.suggestions)} suggestions, {n_unknown} unknown, "
                      f"{len(result.new_types)} possible new types")
    return holder


def summary_line(data, result) -> str:
    n_unknown = sum(s.type == core_suggest.UNKNOWN for s in result.suggestions)
    return (f"{len(result.suggestions)} suggestions in {len(data.db.clips)} actions from "
            f"{len(data.db.key_poses)} marked key poses ({n_unknown} unknown, "
            f"{len(result.new_types)} possible new types)")


def cli_suggest(args, obj, report):
    """The CLI's ``suggest`` command: suggestions as a key-pose JSON file."""
    scene = bpy.context.scene
    data, result = suggest_for_scene(scene, obj, min_spacing=args.min_spacing)
    table = core_suggest.keypose_json(data.db, result, min_confidence=args.min_confidence)
    path = os.path.abspath(args.suggest_out)
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(table, fh, indent=1)
    kept = sum(1 for entries in table.values() for e in entries if e["suggested"])
    report["suggest"] = {"suggestions": len(result.suggestions), "written": kept,
                         "unknown": result.stats["unknown"], "new_types": len(result.new_types),
                         "marked": len(data.db.key_poses), "min_confidence": args.min_confidence,
                         "warnings": data.warnings}
    report.setdefault("files", {})["suggestions"] = path
    return table


def map_suggestions(scene, view, latent_map):
    """``[(u, v, type), ...]`` of the scene's suggestions on ``latent_map``
    (for ``raster.render_map(suggestions=...)``); [] when hidden or none."""
    holder = getattr(scene, "keypose_suggest", None)
    if holder is None or not holder.show_map or not len(holder.items):
        return []
    clip_of = {c.name: i for i, c in enumerate(view.db.clips)}
    items = [(clip_of[it.action], it.row, it.type) for it in holder.items
             if it.action in clip_of and 0 <= it.row < view.db.clips[clip_of[it.action]].n_frames]
    if not items:
        return []
    sugg = [core_suggest.Suggestion(c, r, t, 0.0) for c, r, t in items]
    uv = core_suggest.map_positions(view.db, latent_map, sugg)
    return [(float(u), float(v), t) for (u, v), (_c, _r, t) in zip(uv, items)]


def _refresh(scene):
    state.refresh_images(scene, graph=False)


def _redraw(context):
    screen = getattr(context, "screen", None)
    if screen is not None:
        for area in screen.areas:
            area.tag_redraw()


# ---------------------------------------------------------------------------
# operators
# ---------------------------------------------------------------------------
def _has_list(context):
    holder = getattr(context.scene, "keypose_suggest", None)
    return holder is not None and len(holder.items) > 0


def _mark(scene, item, kind):
    """Mark ``item`` as an ordinary key-pose marker through keypose.mark_key_pose."""
    saved = scene.frame_current
    scene.frame_current = item.frame
    try:
        bpy.ops.keypose.mark_key_pose(type=kind)
    finally:
        scene.frame_current = saved


class _OnSuggestion:
    """Operators on one suggestion of the list: by index, -1 the active one."""

    index: IntProperty(name="Index", default=-1, options={'SKIP_SAVE'},
                       description="Suggestion (-1: the active one)")

    @classmethod
    def poll(cls, context):
        return _has_list(context)

    def chosen(self, context):
        """(item, index), or (None, index) after reporting the error."""
        holder = context.scene.keypose_suggest
        i = holder.index if self.index < 0 else self.index
        if not 0 <= i < len(holder.items):
            self.report({'ERROR'}, f"No suggestion {i}: the list has {len(holder.items)}")
            return None, i
        return holder.items[i], i


def _drop(context, i):
    holder = context.scene.keypose_suggest
    holder.items.remove(i)
    holder.index = min(i, len(holder.items) - 1) if len(holder.items) else 0
    _refresh(context.scene)
    _redraw(context)


class KEYPOSE_OT_suggest_key_poses(bpy.types.Operator):
    """Propose key poses at the extremes of the source motion, typed from the key poses already marked"""
    bl_idname = "keypose.suggest_key_poses"
    bl_label = "Suggest Key Poses"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        s = getattr(context.scene, "keypose", None)
        if s is not None and s.armature is not None and s.armature.type == 'ARMATURE':
            return True
        if hasattr(cls, "poll_message_set"):
            cls.poll_message_set("Choose an armature first (KeyPose panel > Armature)")
        return False

    def execute(self, context):
        scene = context.scene
        obj = scene.keypose.armature
        try:
            data, result = suggest_for_scene(scene, obj)
        except ValueError as exc:
            self.report({'ERROR'}, str(exc).strip().splitlines()[0])
            return {'CANCELLED'}
        fill_list(scene, obj, data, result)
        if not data.db.key_poses:
            self.report({'WARNING'}, "No key poses marked yet: every suggestion is 'unknown'. "
                                     "Mark a few of each type, then suggest again")
        self.report({'INFO'}, summary_line(data, result))
        _refresh(scene)
        _redraw(context)
        return {'FINISHED'}


class KEYPOSE_OT_accept_suggestion(_OnSuggestion, bpy.types.Operator):
    """Mark the suggestion as a key pose (a timeline marker named by its type)"""
    bl_idname = "keypose.accept_suggestion"
    bl_label = "Accept"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        item, i = self.chosen(context)
        if item is None:
            return {'CANCELLED'}
        kind = item.type.strip()
        if not kind or kind == core_suggest.UNKNOWN:
            self.report({'ERROR'}, f"Suggestion at frame {item.frame} has no type yet: "
                                   f"type a name in its Type field, then accept")
            return {'CANCELLED'}
        try:
            _mark(context.scene, item, kind)
        except RuntimeError as exc:
            self.report({'ERROR'}, " ".join(str(exc).split()).removeprefix("Error: "))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Marked {kind!r} at frame {item.frame}")
        _drop(context, i)
        return {'FINISHED'}


class KEYPOSE_OT_accept_suggestions(bpy.types.Operator):
    """Mark every typed suggestion at least as confident as Accept Above"""
    bl_idname = "keypose.accept_suggestions"
    bl_label = "Accept Above"
    bl_options = {'REGISTER', 'UNDO'}

    min_confidence: FloatProperty(name="Confidence", default=-1.0, min=-1.0, max=1.0, options={'SKIP_SAVE'},
                                  description="Least confidence (-1: the panel's Accept Above)")

    @classmethod
    def poll(cls, context):
        return _has_list(context)

    def execute(self, context):
        scene = context.scene
        holder = scene.keypose_suggest
        cut = holder.min_confidence if self.min_confidence < 0 else self.min_confidence
        chosen = [i for i, it in enumerate(holder.items)
                  if it.confidence >= cut and it.type.strip() not in ("", core_suggest.UNKNOWN)]
        if not chosen:
            self.report({'WARNING'}, f"No typed suggestion is {cut:.0%} confident or more")
            return {'CANCELLED'}
        marked, failed = [], []
        for i in chosen:
            item = holder.items[i]
            try:
                _mark(scene, item, item.type.strip())
                marked.append(i)
            except RuntimeError as exc:
                failed.append(" ".join(str(exc).split()).removeprefix("Error: "))
        for i in sorted(marked, reverse=True):
            holder.items.remove(i)
        holder.index = min(holder.index, max(len(holder.items) - 1, 0))
        if failed:
            self.report({'WARNING'}, f"{len(failed)} not marked; first: {failed[0]}")
        self.report({'INFO'}, f"Marked {len(marked)} key poses from suggestions at least {cut:.0%} confident")
        _refresh(scene)
        _redraw(context)
        return {'FINISHED'} if marked else {'CANCELLED'}


class KEYPOSE_OT_reject_suggestion(_OnSuggestion, bpy.types.Operator):
    """Remove the suggestion from the list without marking it"""
    bl_idname = "keypose.reject_suggestion"
    bl_label = "Reject"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        item, i = self.chosen(context)
        if item is None:
            return {'CANCELLED'}
        _drop(context, i)
        return {'FINISHED'}


class KEYPOSE_OT_jump_to_suggestion(_OnSuggestion, bpy.types.Operator):
    """Go to the suggestion's frame to see the pose"""
    bl_idname = "keypose.jump_to_suggestion"
    bl_label = "Jump"
    bl_options = {'REGISTER'}

    def execute(self, context):
        item, i = self.chosen(context)
        if item is None:
            return {'CANCELLED'}
        context.scene.keypose_suggest.index = i
        context.scene.frame_set(item.frame)
        return {'FINISHED'}


# ---------------------------------------------------------------------------
# panel
# ---------------------------------------------------------------------------
class KEYPOSE_UL_suggestions(bpy.types.UIList):
    """Suggested key poses: type (editable), confidence, frame, action."""
    bl_idname = "KEYPOSE_UL_suggestions"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        unknown = item.type in ("", core_suggest.UNKNOWN)
        sub = row.row(align=True)
        sub.alert = unknown
        sub.prop(item, "type", text="", emboss=False, icon='QUESTION' if unknown else 'MARKER')
        if unknown and item.new_type:
            row.label(text=item.new_type)
        else:
            row.label(text=f"{item.confidence:.0%}")
        row.label(text=f"f{item.frame}")
        row.label(text=item.action)
        op = row.operator(KEYPOSE_OT_jump_to_suggestion.bl_idname, text="", icon='TIME', emboss=False)
        op.index = index


class KEYPOSE_PT_suggestions(gui.Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_suggestions"
    bl_label = "Suggested Key Poses"
    bl_parent_id = "KEYPOSE_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        holder = context.scene.keypose_suggest
        row = layout.row(align=True)
        row.operator(KEYPOSE_OT_suggest_key_poses.bl_idname, icon='VIEWZOOM')
        row.prop(holder, "min_spacing")
        if holder.summary:
            layout.label(text=holder.summary, icon='INFO')
        layout.template_list(KEYPOSE_UL_suggestions.bl_idname, "", holder, "items", holder, "index", rows=5)
        row = layout.row(align=True)
        row.operator(KEYPOSE_OT_accept_suggestion.bl_idname, icon='CHECKMARK')
        row.operator(KEYPOSE_OT_reject_suggestion.bl_idname, icon='X')
        row.operator(KEYPOSE_OT_jump_to_suggestion.bl_idname, icon='TIME')
        row = layout.row(align=True)
        row.operator(KEYPOSE_OT_accept_suggestions.bl_idname, icon='CHECKBOX_HLT')
        row.prop(holder, "min_confidence", text="")
        row = layout.row(align=True)
        row.prop(holder, "show_timeline")
        row.prop(holder, "show_map")
        if len(holder.items):
            col = layout.column(align=True)
            col.scale_y = 0.8
            col.label(text="Not markers yet: dim lines on the timeline, rings on the map.")
            it = holder.items[holder.index] if 0 <= holder.index < len(holder.items) else None
            if it is not None and it.kinds:
                col.label(text=f"Why: {it.kinds}")


# ---------------------------------------------------------------------------
# timeline / dope sheet: dim lines at the suggested frames (no markers)
# ---------------------------------------------------------------------------
_DRAW_HANDLES = []


def _draw_timeline():
    context = bpy.context
    scene = getattr(context, "scene", None)
    holder = getattr(scene, "keypose_suggest", None) if scene is not None else None
    if holder is None or not holder.show_timeline or not len(holder.items):
        return
    import gpu
    from gpu_extras.batch import batch_for_shader
    region = context.region
    v2d = getattr(region, "view2d", None)
    if v2d is None:
        return
    y0, y1 = v2d.region_to_view(0, 0)[1], v2d.region_to_view(0, region.height)[1]
    coords = []
    for it in holder.items:
        coords += [(float(it.frame), y0), (float(it.frame), y1)]
    shader = gpu.shader.from_builtin(compat.shader_name("UNIFORM_COLOR", dim=2))
    batch = batch_for_shader(shader, 'LINES', {"pos": coords})
    gpu.state.blend_set('ALPHA')
    shader.bind()
    shader.uniform_float("color", (0.85, 0.85, 0.85, 0.22))
    batch.draw(shader)
    gpu.state.blend_set('NONE')


classes = (KEYPOSE_PG_suggestion, KEYPOSE_PG_suggestions, KEYPOSE_OT_suggest_key_poses,
           KEYPOSE_OT_accept_suggestion, KEYPOSE_OT_accept_suggestions, KEYPOSE_OT_reject_suggestion,
           KEYPOSE_OT_jump_to_suggestion, KEYPOSE_UL_suggestions, KEYPOSE_PT_suggestions)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def _map_layer(scene, view, latent_map):
    return {"suggestions": map_suggestions(scene, view, latent_map)}


def register():
    _register()
    bpy.types.Scene.keypose_suggest = PointerProperty(type=KEYPOSE_PG_suggestions)
    state.MAP_LAYERS.append(_map_layer)
    if not bpy.app.background:
        _DRAW_HANDLES.append(bpy.types.SpaceDopeSheetEditor.draw_handler_add(_draw_timeline, (), 'WINDOW',
                                                                             'POST_VIEW'))


def unregister():
    if _map_layer in state.MAP_LAYERS:
        state.MAP_LAYERS.remove(_map_layer)
    while _DRAW_HANDLES:
        bpy.types.SpaceDopeSheetEditor.draw_handler_remove(_DRAW_HANDLES.pop(), 'WINDOW')
    del bpy.types.Scene.keypose_suggest
    _unregister()
