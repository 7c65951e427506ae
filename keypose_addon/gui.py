"""The KeyPose tab of the 3D viewport sidebar (N panel).

Panels (all ``bl_category = "KeyPose"``, children of KEYPOSE_PT_main):

* Source         armature, included actions, marker summary, Mark Key Pose,
                 Build with graph stats and a "stale" warning
* Latent Space   the map image, type filter, picker, the start/end/sequence
                 list and the list of all key poses (timeline markers)
* Detail         nearby postures of a key pose, or postures that put a body
                 part on a target (Empty or 3D cursor), drawn as ghosts
* Generate       path options, output, Generate, the last result
* Graph          the motion-graph picture with the last path highlighted

Draw code only reads.  The images (map, graph) are written by
``refresh_images`` which operators and update callbacks call after the data
or the selection changed; the panel shows them through the image preview
(``template_icon``), which works without ``gpu`` so the images also exist in
background mode (scripts, tests).
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from . import selection

MAP_IMAGE = ".KeyPose Map"
GRAPH_IMAGE = ".KeyPose Graph"
CATEGORY = "KeyPose"


# ---------------------------------------------------------------------------
# what is built (adapter over cache.py, so the panels read one small API)
# ---------------------------------------------------------------------------
class BuildView:
    """Read-only view of the built motion graph of the scene's armature."""

    def __init__(self, entry, scene):
        self.entry = entry
        self.scene = scene
        self.db = entry.db
        self.graph = entry.graph
        self._names = [kp.label for kp in self.db.key_poses]
        self._index = {n: k for k, n in enumerate(self._names)}

    # key poses ---------------------------------------------------------
    def key_pose_index(self, name):
        return self._index.get(name)

    def key_pose_name(self, k):
        return self._names[k] if 0 <= k < len(self._names) else ""

    def latent_map(self, types=None):
        from . import cache
        return cache.latent_map(self.entry, types)

    def scene_frame(self, clip, row):
        from . import cache
        return cache.scene_frame(self.entry, clip, row)

    def reachable(self):
        return [k for k in range(len(self._names)) if int(self.graph.key_pose_edge[k]) >= 0]

    # detail queries --------------------------------------------------------
    def nearby(self, k, count):
        from .core import latent
        found = latent.nearby_postures(self.db, k, count=count, graph=self.graph)
        return [(p.clip, p.row, p.distance, p.colour) for p in found]

    def for_target(self, bone, target_world, count, reference_positions):
        """Postures whose ``bone`` best reaches a world-space point, the
        point taken in the character frame of ``reference_positions`` (the
        armature's current posture, (J, 3) world)."""
        from .core import latent
        j = self.db.skeleton.index(bone)
        local = latent.to_character_frame(self.db, np.asarray(reference_positions)[None],
                                          np.asarray(target_world, dtype=np.float64)[None])[0]
        found = latent.postures_for_target(self.db, j, local, count=count,
                                           frames=latent.graph_frames(self.graph, self.db))
        return [(m.clip, m.row, m.distance, m.colour) for m in found]


def current_build(scene):
    """BuildView of the scene's armature, or None when nothing is built."""
    try:
        from . import cache
    except ImportError:  # cache.py not there (partial install)
        return None
    s = scene.keypose
    if s.armature is None:
        return None
    entry = cache.get(s.armature)
    if entry is None:
        return None
    return BuildView(entry, scene)


def is_stale(scene):
    """True when the armature's actions, markers or settings changed since
    the build (the graph on screen no longer matches the scene)."""
    try:
        from . import cache
        return bool(cache.is_stale(scene))
    except (ImportError, AttributeError):
        return False


# ---------------------------------------------------------------------------
# images (written by operators / update callbacks, never in draw)
# ---------------------------------------------------------------------------
def _ensure_image(name, width, height):
    img = bpy.data.images.get(name)
    if img is not None and tuple(img.size) != (width, height):
        img.scale(width, height)
    if img is None:
        img = bpy.data.images.new(name, width, height, alpha=True)
        img.use_fake_user = False
    return img


_PIXELS = {}   # image name -> (version, rgba top-down): the picker's texture source


def last_pixels(name):
    """(version, (H, W, 4) uint8) of the last picture written to ``name``;
    the version grows with every write.  (0, None) when never drawn."""
    return _PIXELS.get(name, (0, None))


def set_image_pixels(name, rgba_top_down):
    """Write an (H, W, 4) uint8 picture (row 0 at the top, as the rasteriser
    draws it) into the image ``name`` and refresh its preview icon."""
    rgba = np.asarray(rgba_top_down)
    _PIXELS[name] = (_PIXELS.get(name, (0, None))[0] + 1, rgba)
    h, w = rgba.shape[:2]
    img = _ensure_image(name, w, h)
    # Blender's pixel rows go bottom to top
    flat = (np.ascontiguousarray(rgba[::-1], dtype=np.float32) / 255.0).reshape(-1)
    img.pixels.foreach_set(flat)
    img.update()
    _refresh_preview(img, rgba)
    return img


def _refresh_preview(img, rgba_top_down):
    """The preview icon of a generated image is not rebuilt when its pixels
    change; write the preview's own pixel buffer (works on 3.4 and 4.x, and
    in background where the icon system has no renderer)."""
    prev = img.preview_ensure() if hasattr(img, "preview_ensure") else img.preview
    if prev is None:
        return
    h, w = rgba_top_down.shape[:2]
    # at most 512 px: the icon fills a wide sidebar and the map's small
    # labels stay readable
    step = max(1, int(np.ceil(max(w, h) / 512)))
    small = np.ascontiguousarray(rgba_top_down[::step, ::step][::-1])
    ph, pw = small.shape[:2]
    try:
        prev.image_size = (pw, ph)
        prev.image_pixels_float.foreach_set((small.astype(np.float32) / 255.0).reshape(-1))
    except (AttributeError, RuntimeError, TypeError, ValueError):
        # fall back to the regular reload path
        try:
            prev.reload()
        except (AttributeError, RuntimeError):
            pass


def _selection_indices(scene, view):
    names = selection.sequence_names(scene)
    idx = [view.key_pose_index(n) if n else None for n in names]
    start = idx[0] if idx else None
    end = idx[-1] if len(idx) >= 2 else None
    via = [k for k in idx[1:-1] if k is not None]
    return start, end, via


def map_types(scene):
    t = scene.keypose.map_type
    return [t] if t else None


def map_view(scene):
    """The part of the latent map the panel and the picker show (core MapView)."""
    from .core.latent import MapView
    s = scene.keypose
    return MapView.around(tuple(s.map_centre), s.map_zoom)


def refresh_map(scene):
    """Redraw the latent map image from the built data and the selection."""
    from .core import raster
    view = current_build(scene)
    s = scene.keypose
    if view is None or not len(view.db.key_poses):
        return None
    try:
        lmap = view.latent_map(map_types(scene))
    except ValueError:
        lmap = view.latent_map(None)
    start, end, via = _selection_indices(scene, view)
    hover = view.key_pose_index(s.hover_marker) if s.hover_marker else None
    kwargs = dict(size=s.map_size, start=start, end=end, sequence=via, hover=hover,
                  reachable=view.reachable(), view=map_view(scene))
    highlights = _detail_highlights(scene, view)
    if highlights:
        kwargs["highlights"] = highlights
    try:
        rgba = raster.render_map(lmap, view.db, **kwargs)
    except TypeError:
        kwargs.pop("highlights", None)
        rgba = raster.render_map(lmap, view.db, **kwargs)
    return set_image_pixels(MAP_IMAGE, rgba)


def _detail_highlights(scene, view):
    """{key pose index: rgba} of detail results that are key poses, so the
    map shows the ghosts' colours."""
    det = getattr(scene, "keypose_detail", None)
    if det is None:
        return {}
    out = {}
    offsets = view.db.clip_offsets
    kp_frame = {int(offsets[kp.clip] + kp.frame): k for k, kp in enumerate(view.db.key_poses)}
    for item in det.items:
        k = kp_frame.get(int(offsets[item.clip] + item.frame)) if item.clip < len(offsets) - 1 else None
        if k is not None:
            out[k] = tuple(item.color) + (1.0,)
    return out


def refresh_graph(scene):
    """Redraw the motion-graph picture with the last generated path."""
    from .core import raster
    view = current_build(scene)
    if view is None:
        return None
    path = None
    try:
        from . import cache
        path = cache.last_paths(view.entry)
    except (ImportError, AttributeError):
        path = None
    # near-square: the panel shows it through a (square) preview icon
    rgba = raster.render_graph(view.graph, view.db, size=(800, 720), path=path)
    return set_image_pixels(GRAPH_IMAGE, rgba)


def refresh_images(scene, *, graph=True):
    """Called by every operator that changes the data or the selection
    (``graph=False``: the map alone, for a change of the map's view)."""
    try:
        refresh_map(scene)
        if graph:
            refresh_graph(scene)
    except Exception as exc:  # a picture must never break an operator
        print(f"KeyPose: could not redraw the map ({type(exc).__name__}: {exc})")


def tag_redraw(context):
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type == 'VIEW_3D':
            area.tag_redraw()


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
# UI lists
# ---------------------------------------------------------------------------
class KEYPOSE_UL_actions(bpy.types.UIList):
    """Source actions with include toggles."""
    bl_idname = "KEYPOSE_UL_actions"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "include", text="")
        if item.action is not None:
            row.label(text=item.action.name, icon='ACTION')
            lo, hi = item.action.frame_range
            sub = row.row()
            sub.alignment = 'RIGHT'
            sub.label(text=f"{int(hi - lo) + 1} f")
        else:
            row.label(text="(missing action)", icon='ERROR')


class KEYPOSE_UL_sequence(bpy.types.UIList):
    """The chosen poses in play order: start, via..., end."""
    bl_idname = "KEYPOSE_UL_sequence"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        n = len(data.sequence)
        if index == 0:
            role, ricon = "Start", 'PLAY'
        elif index == n - 1:
            role, ricon = "End", 'FF'
        else:
            role, ricon = f"Via {index}", 'DOT'
        row = layout.row(align=True)
        split = row.split(factor=0.28, align=True)
        split.label(text=role, icon=ricon)
        if item.marker and item.marker not in context.scene.timeline_markers:
            split.label(text=f"{item.marker} (missing)", icon='ERROR')
        else:
            split.label(text=item.marker or "\u2014 pick \u2014")
        if index > 0:
            sub = row.row(align=True)
            sub.scale_x = 0.8
            sub.prop(item, "frames", text="Frames")


class KEYPOSE_UL_key_poses(bpy.types.UIList):
    """All key poses (scene.timeline_markers) with a type filter."""
    bl_idname = "KEYPOSE_UL_key_poses"

    filter_type: bpy.props.StringProperty(name="Type", default="",
                                          description="Only show key poses of this type")

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        from .core.database import key_pose_type
        scene = context.scene
        names = selection.sequence_names(scene)
        mark = 'NONE'
        if names and item.name == names[0]:
            mark = 'PLAY'
        elif len(names) >= 2 and item.name == names[-1]:
            mark = 'FF'
        elif item.name in names:
            mark = 'DOT'
        row = layout.row(align=True)
        row.label(text=item.name, icon='MARKER_HLT' if item.select else 'MARKER')
        sub = row.row(align=True)
        sub.alignment = 'RIGHT'
        kind = key_pose_type(item.name)
        if kind != item.name:          # "punch.003": say its type; "punch" says it already
            sub.label(text=kind or "(no type)")
        sub.label(text=f"f {item.frame}")
        sub.label(text="", icon=mark)

    def draw_filter(self, context, layout):
        row = layout.row(align=True)
        row.prop(self, "filter_name", text="", icon='VIEWZOOM')
        row.prop(self, "filter_type", text="", icon='FILTER')
        row.prop(self, "use_filter_sort_alpha", text="", icon='SORTALPHA')

    def filter_items(self, context, data, propname):
        from .core.database import key_pose_type
        markers = getattr(data, propname)
        helper = bpy.types.UI_UL_list
        flags = [self.bitflag_filter_item] * len(markers)
        if self.filter_name:
            flags = helper.filter_items_by_name(self.filter_name, self.bitflag_filter_item,
                                                markers, "name")
            if not flags:
                flags = [0] * len(markers)
        if self.filter_type:
            want = self.filter_type.strip().lower()
            flags = [f if key_pose_type(m.name).lower() == want else 0
                     for f, m in zip(flags, markers)]
        if self.use_filter_sort_alpha:
            order = helper.sort_items_by_name(markers, "name")
        else:
            # timeline order: by frame, then name
            ranked = sorted(range(len(markers)), key=lambda i: (markers[i].frame, markers[i].name))
            order = [0] * len(markers)
            for pos, i in enumerate(ranked):
                order[i] = pos
        return flags, order


class KEYPOSE_UL_detail(bpy.types.UIList):
    """Postures found by the detail query, with their ghost colour."""
    bl_idname = "KEYPOSE_UL_detail"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        sw = row.row()
        sw.scale_x = 0.35
        sw.prop(item, "color", text="")
        row.label(text=f"{item.clip_name}  f{item.scene_frame}")
        sub = row.row()
        sub.alignment = 'RIGHT'
        sub.label(text=f"{item.distance:.3f}")


# ---------------------------------------------------------------------------
# panels
# ---------------------------------------------------------------------------
class _Sidebar:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = CATEGORY


class KEYPOSE_PT_main(_Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_main"
    bl_label = "KeyPose Motion Graph"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.keypose
        view = current_build(scene)
        row = layout.row()
        if s.armature is None:
            row.label(text="Choose the source armature below", icon='INFO')
        elif view is None:
            row.label(text=f"{s.armature.name}: not built yet", icon='INFO')
        elif is_stale(scene):
            row.alert = True
            row.label(text=f"{s.armature.name}: inputs changed, rebuild", icon='ERROR')
        else:
            st = view.graph.stats
            row.label(text=f"{s.armature.name}: {st.get('key_poses_reachable', '?')} key poses ready",
                      icon='CHECKMARK')


class KEYPOSE_PT_source(_Sidebar, bpy.types.Panel):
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
        view = current_build(scene)
        stale = view is not None and is_stale(scene)
        row = box.row()
        row.scale_y = 1.4
        if stale:
            row.alert = True
        text = "Rebuild Motion Graph" if view is not None else "Build Motion Graph"
        row.operator("keypose.build_graph", text=text, icon='NODETREE')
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
        kp, reach = st.get("key_poses", 0), st.get("key_poses_reachable", 0)
        r = box.row()
        if reach < kp:
            r.alert = True
            r.label(text=f"Key poses reachable: {reach} of {kp}", icon='ERROR')
        else:
            r.label(text=f"Key poses reachable: {reach} of {kp}", icon='CHECKMARK')


class KEYPOSE_PT_source_actions(_Sidebar, bpy.types.Panel):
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
        row.column().operator("keypose.sync_actions", text="", icon='FILE_REFRESH')


class KEYPOSE_PT_source_settings(_Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_source_settings"
    bl_label = "Graph Settings"
    bl_parent_id = "KEYPOSE_PT_source"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        s = context.scene.keypose
        col = layout.column(align=True)
        col.prop(s, "window")
        r = col.row(align=True)
        r.prop(s, "auto_threshold", text="Auto Threshold")
        sub = r.row(align=True)
        sub.active = not s.auto_threshold
        sub.prop(s, "threshold", text="")
        layout.prop(s, "map_size")


class KEYPOSE_PT_latent(_Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_latent"
    bl_label = "Latent Space"
    bl_parent_id = "KEYPOSE_PT_main"

    def draw_header(self, context):
        self.layout.label(text="", icon='STICKY_UVS_LOC')

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.keypose
        view = current_build(scene)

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
        icon = _icon_id(MAP_IMAGE)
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
        name = selection.active_marker_name(scene)
        if name:
            layout.operator("keypose.select_key_pose", text=f"Show {name}", icon='HIDE_OFF').marker = name


class KEYPOSE_PT_detail(_Sidebar, bpy.types.Panel):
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
            name = selection.active_marker_name(scene)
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


class KEYPOSE_PT_generate(_Sidebar, bpy.types.Panel):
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
        col.prop(s, "transition_cost")
        col.prop(s, "blend_frames")
        row = col.row(align=True)
        row.prop(s, "foot_lock")
        row.prop(s, "blend_mode", text="")
        segs = [it.frames for it in s.sequence][1:]
        if any(segs):
            col.label(text="Frames per segment: " + ", ".join(str(f) if f else "auto" for f in segs))
        else:
            col.label(text="Frames per segment: as fast as possible (set in the list)", icon='TIME')
        layout.row().prop(s, "output_mode", expand=True)
        names = selection.sequence_names(scene)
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
        r.label(text="Unrequested: " + ", ".join(map(str, uns)), icon='ERROR')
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


class KEYPOSE_PT_graph(_Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_graph"
    bl_label = "Graph"
    bl_parent_id = "KEYPOSE_PT_main"

    def draw_header(self, context):
        self.layout.label(text="", icon='NODETREE')

    def draw(self, context):
        layout = self.layout
        view = current_build(context.scene)
        if view is None:
            layout.label(text="Build the motion graph first", icon='INFO')
            return
        icon = _icon_id(GRAPH_IMAGE)
        if icon:
            layout.template_icon(icon_value=icon, scale=_icon_scale(context))
        st = view.graph.stats
        layout.label(text=f"{st.get('nodes', 0)} nodes, {st.get('edges', 0)} edges, "
                          f"{st.get('transitions', 0)} transitions")


def _marker_counts(scene):
    from .core.database import key_pose_type
    counts = {}
    for m in scene.timeline_markers:
        t = key_pose_type(m.name)
        if t:
            counts[t] = counts.get(t, 0) + 1
    return counts


classes = (
    KEYPOSE_UL_actions, KEYPOSE_UL_sequence, KEYPOSE_UL_key_poses, KEYPOSE_UL_detail,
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
        refresh_images(scene)     # draws nothing without a build, never raises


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
