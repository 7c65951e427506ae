"""The KeyPose tab of the 3D viewport sidebar (N panel).

Panels (all ``bl_category = "KeyPose"``, children of KEYPOSE_PT_main; their
lists are in ``ui_lists.py``):

* Source         armature, included actions, marker summary, Mark Key Pose,
                 Build with graph stats and a "stale" warning
* Latent Space   the map image, type filter, picker, the start/end/sequence
                 list and the list of all key poses (timeline markers)
* Detail         nearby postures of a key pose, or postures that put a body
                 part on a target (Empty or 3D cursor), drawn as ghosts
* Generate       path options, output, Generate, the last result
* Graph          the motion-graph picture with the last path highlighted

Draw code only reads.  The images (map, graph) are written by
``state.refresh_images``, which operators and update callbacks call after
the data or the selection changed.
"""
from __future__ import annotations

import json

import bpy

from . import build_job, sequence, state, ui_lists
from .core.database import key_pose_type

CATEGORY = "KeyPose"


def _icon_id(name):
    img = bpy.data.images.get(name)
    if img is None or img.preview is None:
        return 0
    return img.preview.icon_id


def _icon_scale(context, aspect=1.0):
    """template_icon scale (units of 20 px * UI scale) that fills the
    sidebar width."""
    region = getattr(context, "region", None)
    width = region.width if region is not None and region.width > 1 else 300
    ui = context.preferences.system.ui_scale if context.preferences else 1.0
    return max(4.0, (width - 40) / (20.0 * ui) / max(aspect, 1e-3))


# ---------------------------------------------------------------------------
# panels
# ---------------------------------------------------------------------------
class Sidebar:
    """Where every KeyPose panel sits (the feature modules' sub-panels too)."""
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = CATEGORY


class KEYPOSE_PT_main(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_main"
    bl_label = "KeyPose Motion Graph"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.keypose
        view = state.current_build(scene)
        row = layout.row()
        if s.armature is None:
            row.label(text="Choose the source armature below", icon='INFO')
        elif view is None:
            row.label(text=f"{s.armature.name}: not built yet", icon='INFO')
        elif state.is_stale(scene):
            row.alert = True
            row.label(text=f"{s.armature.name}: inputs changed, rebuild", icon='ERROR')
        else:
            st = view.graph.stats
            row.label(text=f"{s.armature.name}: {st.get('key_poses_reachable', '?')} key poses ready",
                      icon='CHECKMARK')


class KEYPOSE_PT_source(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_source"
    bl_label = "Source"
    bl_parent_id = "KEYPOSE_PT_main"

    def draw_header(self, context):
        self.layout.label(text="", icon='ARMATURE_DATA')

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = False
        scene = context.scene
        s = scene.keypose
        row = layout.row(align=True)
        row.prop(s, "armature", text="")
        row.operator("keypose.import_bvh", text="", icon='IMPORT')

        # markers -------------------------------------------------------
        box = layout.box()
        counts = _marker_counts(scene)
        col = box.column(align=True)
        col.label(text=f"Key poses: {sum(counts.values())} markers, {len(counts)} types", icon='MARKER_HLT')
        if counts:
            flow = col.grid_flow(row_major=True, columns=3, even_columns=True, align=True)
            for t, n in sorted(counts.items()):
                flow.label(text=f"{t}  {n}")
        row = box.row(align=True)
        row.prop(s, "mark_type", text="", icon='OUTLINER_DATA_GP_LAYER')
        op = row.operator("keypose.mark_key_pose", text="Mark Key Pose", icon='MARKER_HLT')
        op.type = s.mark_type

        # build ---------------------------------------------------------
        box = layout.box()
        view = state.current_build(scene)
        stale = view is not None and state.is_stale(scene)
        row = box.row()
        row.scale_y = 1.4
        if stale:
            row.alert = True
        text = "Rebuild Motion Graph" if view is not None else "Build Motion Graph"
        row.operator("keypose.build_graph", text=text, icon='NODETREE')
        job = build_job.current()
        if job is not None:
            box.label(text=f"{job.status()} ({job.seconds:.0f} s), Esc cancels", icon='SORTTIME')
        if view is None:
            box.label(text="Not built yet", icon='INFO')
            return
        if stale:
            warn = box.row()
            warn.alert = True
            warn.label(text="Stale: actions, markers or settings changed", icon='ERROR')
        st = view.graph.stats
        grid = box.grid_flow(row_major=True, columns=3, even_columns=True, align=True)
        for label, key in (("Frames", "frames"), ("Kept", "frames_kept"), ("Nodes", "nodes"),
                           ("Edges", "edges"), ("Transitions", "transitions"),
                           ("Threshold", "threshold")):
            val = st.get(key, "\u2014")
            if isinstance(val, float):
                val = f"{val:.4g}"
            grid.label(text=f"{label}: {val}")
        data = view.entry.data
        box.label(text=data.reading if not data.evaluated else
                  f"Evaluated rig: {len(view.db.skeleton.names)} deform bones read as Blender plays them",
                  icon='CONSTRAINT_BONE' if data.evaluated else 'BONE_DATA')
        kp, reach = st.get("key_poses", 0), st.get("key_poses_reachable", 0)
        r = box.row()
        if not kp:
            r.alert = True
            r.label(text="No key poses: mark some to generate (graph only)", icon='INFO')
        elif reach < kp:
            r.alert = True
            r.label(text=f"Key poses reachable: {reach} of {kp}", icon='ERROR')
        else:
            r.label(text=f"Key poses reachable: {reach} of {kp}", icon='CHECKMARK')


class KEYPOSE_PT_source_actions(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_source_actions"
    bl_label = "Source Actions"
    bl_parent_id = "KEYPOSE_PT_source"
    bl_options = {'DEFAULT_CLOSED'}

    def draw_header(self, context):
        s = context.scene.keypose
        n_in = sum(1 for a in s.actions if a.include)
        self.layout.label(text=f"{n_in}/{len(s.actions)}", icon='ACTION')

    def draw(self, context):
        layout = self.layout
        s = context.scene.keypose
        row = layout.row()
        row.template_list("KEYPOSE_UL_actions", "", s, "actions", s, "action_index", rows=4)
        col = row.column(align=True)
        col.operator("keypose.sync_actions", text="", icon='FILE_REFRESH')
        col.operator("keypose.bake_actions", text="", icon='REC')


class KEYPOSE_PT_source_settings(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_source_settings"
    bl_label = "Graph Settings"
    bl_parent_id = "KEYPOSE_PT_source"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        s = context.scene.keypose
        col = layout.column(align=True)
        _seconds_row(col, s, "window_s", s.window)
        r = col.row(align=True)
        r.prop(s, "auto_threshold", text="Auto Threshold")
        sub = r.row(align=True)
        sub.active = not s.auto_threshold
        sub.prop(s, "threshold", text="")
        layout.prop(s, "map_size")


def _seconds_row(layout, settings, prop, frames, note=""):
    """A setting in seconds with its frame count at the scene rate beside it."""
    row = layout.row(align=True)
    row.prop(settings, prop)
    sub = row.row(align=True)
    sub.alignment = 'RIGHT'
    sub.label(text=f"{frames:g} fr" + (f" ({note})" if note else ""))


class KEYPOSE_PT_latent(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_latent"
    bl_label = "Latent Space"
    bl_parent_id = "KEYPOSE_PT_main"

    def draw_header(self, context):
        self.layout.label(text="", icon='STICKY_UVS_LOC')

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.keypose
        view = state.current_build(scene)

        # type filter -------------------------------------------------------
        types = sorted(_marker_counts(scene))
        if view is not None:
            types = list(view.db.types)
        flow = layout.grid_flow(row_major=True, columns=4, even_columns=True, align=True)
        op = flow.operator("keypose.set_map_type", text="All", depress=(s.map_type == ""))
        op.type = ""
        for t in types:
            op = flow.operator("keypose.set_map_type", text=t, depress=(s.map_type == t))
            op.type = t

        # map ---------------------------------------------------------------
        icon = _icon_id(state.MAP_IMAGE)
        box = layout.box()
        if view is None:
            box.label(text="Build the motion graph to see the map", icon='INFO')
        elif icon:
            box.template_icon(icon_value=icon, scale=_icon_scale(context))
        else:
            box.label(text="Map not drawn yet", icon='INFO')
        row = layout.row(align=True)
        row.prop(s, "pick_mode", expand=True)
        row = layout.row(align=True)
        row.scale_y = 1.3
        row.operator("keypose.pick_pose", text="Pick on Map", icon='EYEDROPPER')
        sub = row.row(align=True)
        sub.operator("keypose.map_zoom", text="", icon='ZOOM_IN').factor = 2.0
        sub.operator("keypose.map_zoom", text="", icon='ZOOM_OUT').factor = 0.5
        sub.operator("keypose.map_zoom", text="", icon='ZOOM_ALL').factor = 0.0
        if s.hover_marker:
            layout.label(text=f"Under the cursor: {s.hover_marker}", icon='HAND')

        # sequence ----------------------------------------------------------
        layout.label(text="Start \u2192 End", icon='SEQUENCE')
        row = layout.row()
        row.template_list("KEYPOSE_UL_sequence", "", s, "sequence", s, "sequence_index", rows=3)
        col = row.column(align=True)
        col.operator("keypose.sequence_move", text="", icon='TRIA_UP').direction = 'UP'
        col.operator("keypose.sequence_move", text="", icon='TRIA_DOWN').direction = 'DOWN'
        col.separator()
        col.operator("keypose.sequence_swap", text="", icon='ARROW_LEFTRIGHT')
        col.operator("keypose.sequence_remove", text="", icon='REMOVE')
        col.operator("keypose.sequence_clear", text="", icon='X')

        # all key poses -----------------------------------------------------
        layout.label(text=f"Key Poses ({len(scene.timeline_markers)})", icon='MARKER_HLT')
        layout.template_list("KEYPOSE_UL_key_poses", "", scene, "timeline_markers",
                             s, "key_pose_index", rows=5)
        row = layout.row(align=True)
        row.operator("keypose.sequence_set_start", text="Start", icon='PLAY')
        row.operator("keypose.sequence_set_end", text="End", icon='FF')
        row.operator("keypose.sequence_append", text="Append", icon='ADD')
        name = sequence.active_marker_name(scene)
        if name:
            layout.operator("keypose.select_key_pose", text=f"Show {name}", icon='HIDE_OFF').marker = name


class KEYPOSE_PT_detail(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_detail"
    bl_label = "Detail"
    bl_parent_id = "KEYPOSE_PT_main"

    def draw_header(self, context):
        self.layout.label(text="", icon='POSE_HLT')

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.keypose
        det = scene.keypose_detail
        layout.prop(det, "mode", expand=True)
        col = layout.column(align=True)
        if det.mode == 'NEARBY':
            name = sequence.active_marker_name(scene)
            col.label(text=f"Around: {name or '(select a key pose)'}", icon='MARKER_HLT')
        else:
            col.prop(s, "target_object", text="Target")
            if s.target_object is None:
                col.label(text="No target: the 3D cursor is used", icon='PIVOT_CURSOR')
            if s.armature is not None and s.armature.type == 'ARMATURE':
                col.prop_search(s, "target_bone", s.armature.data, "bones", text="Body Part")
            else:
                col.prop(s, "target_bone", text="Body Part")
        row = layout.row(align=True)
        row.prop(s, "detail_count")
        row.operator("keypose.detail_find", text="Find", icon='VIEWZOOM').mode = det.mode
        if len(det.items):
            layout.label(text=f"Results for {det.source}")
            layout.template_list("KEYPOSE_UL_detail", "", det, "items", det, "index", rows=4)
            row = layout.row(align=True)
            row.prop(s, "show_ghosts", toggle=True, icon='GHOST_ENABLED')
            row.operator("keypose.detail_clear", text="", icon='X')


class KEYPOSE_PT_generate(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_generate"
    bl_label = "Generate"
    bl_parent_id = "KEYPOSE_PT_main"

    def draw_header(self, context):
        self.layout.label(text="", icon='RENDER_ANIMATION')

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.keypose
        row = layout.row(align=True)
        row.prop(s, "avoid_unspecified", text="Shortest", toggle=True, invert_checkbox=True)
        row.prop(s, "avoid_unspecified", text="Avoid Unrequested", toggle=True)
        col = layout.column(align=True)
        _seconds_row(col, s, "transition_cost_s", s.transition_cost)
        _seconds_row(col, s, "blend_s", s.blend_frames or s.window, "window" if not s.blend_frames else "")
        row = col.row(align=True)
        row.prop(s, "foot_lock")
        row.prop(s, "blend_mode", text="")
        segs = [it.frames for it in s.sequence][1:]
        if any(segs):
            col.label(text="Frames per segment: " + ", ".join(str(f) if f else "auto" for f in segs))
        else:
            col.label(text="Frames per segment: as fast as possible (set in the list)", icon='TIME')
        layout.row().prop(s, "output_mode", expand=True)
        names = sequence.sequence_names(scene)
        ready = len(names) >= 2 and all(names)
        row = layout.row()
        row.scale_y = 1.5
        row.enabled = ready
        row.operator("keypose.generate", text="Generate Motion", icon='PLAY')
        if not ready:
            layout.label(text="Choose a start and an end pose", icon='INFO')
        _draw_report(layout, s.last_report)


def _draw_report(layout, text):
    if not text:
        return
    try:
        rep = json.loads(text)
    except ValueError:
        return
    if not isinstance(rep, dict):
        return
    box = layout.box()
    col = box.column(align=True)
    fps = rep.get("fps") or 30.0
    frames = rep.get("frames")
    head = rep.get("action") or "Last result"
    col.label(text=str(head), icon='ACTION')
    if frames is not None:
        col.label(text=f"Duration: {frames} frames ({frames / float(fps):.2f} s)")
    via = rep.get("via") or rep.get("path_types")
    if via:
        col.label(text="Path: " + " \u2192 ".join(str(v) for v in via))
    uns = rep.get("unspecified_types")
    r = col.row()
    if uns:
        r.alert = True
        r.label(text="Unrequested: " + ", ".join(map(str, uns)) + " (no path avoids it)", icon='ERROR')
    elif uns is not None:
        r.label(text="No unrequested motion", icon='CHECKMARK')
    grid = col.grid_flow(row_major=True, columns=2, even_columns=True, align=True)
    for label, key, fmt in (("Transitions", "transitions", "{}"),
                            ("Max jump", "max_joint_jump_m", "{:.3f} m"),
                            ("Foot skate", "foot_skate_m_s", "{:.3f} m/s"),
                            ("Blended", "blended_share", "{:.0%}"),
                            ("Accel > p99", "accel_over_source_p99_share", "{:.1%}"),
                            ("Pops", "pops", "{}")):
        if key in rep and rep[key] is not None:
            try:
                text = f"{label}: " + fmt.format(rep[key])
                if key == "transitions" and rep.get("transition_cost"):
                    text += f" (cost {float(rep['transition_cost']):g} f)"
                source = (rep.get("quality_vs_source") or {}).get(key)
                if source:
                    text += " (source " + fmt.format(source[1]).split()[0] + ")"
                grid.label(text=text)
            except (TypeError, ValueError):
                grid.label(text=f"{label}: {rep[key]}")


class KEYPOSE_PT_graph(Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_graph"
    bl_label = "Graph"
    bl_parent_id = "KEYPOSE_PT_main"

    def draw_header(self, context):
        self.layout.label(text="", icon='NODETREE')

    def draw(self, context):
        layout = self.layout
        view = state.current_build(context.scene)
        if view is None:
            layout.label(text="Build the motion graph first", icon='INFO')
            return
        icon = _icon_id(state.GRAPH_IMAGE)
        if icon:
            layout.template_icon(icon_value=icon, scale=_icon_scale(context))
        st = view.graph.stats
        layout.label(text=f"{st.get('nodes', 0)} nodes, {st.get('edges', 0)} edges, "
                          f"{st.get('transitions', 0)} transitions")


def _marker_counts(scene):
    counts = {}
    for m in scene.timeline_markers:
        t = key_pose_type(m.name)
        if t:
            counts[t] = counts.get(t, 0) + 1
    return counts


classes = ui_lists.classes + (
    KEYPOSE_PT_main, KEYPOSE_PT_source, KEYPOSE_PT_source_actions, KEYPOSE_PT_source_settings,
    KEYPOSE_PT_latent, KEYPOSE_PT_detail,
    KEYPOSE_PT_generate, KEYPOSE_PT_graph,
)
PANELS = tuple(c for c in classes if issubclass(c, bpy.types.Panel))
_register, _unregister = bpy.utils.register_classes_factory(classes)


@bpy.app.handlers.persistent
def _redraw_after_undo(*_args):
    """Undo / redo bring back an older selection, but the map and graph
    pictures are not part of the undo data: draw them again."""
    scene = bpy.context.scene
    if scene is not None and hasattr(scene, "keypose"):
        state.refresh_images(scene)     # draws nothing without a build, never raises


_HANDLER_LISTS = ("undo_post", "redo_post")


def register():
    _register()
    for name in _HANDLER_LISTS:
        handlers = getattr(bpy.app.handlers, name)
        if _redraw_after_undo not in handlers:
            handlers.append(_redraw_after_undo)


def unregister():
    for name in _HANDLER_LISTS:
        handlers = getattr(bpy.app.handlers, name)
        while _redraw_after_undo in handlers:
            handlers.remove(_redraw_after_undo)
    _unregister()
