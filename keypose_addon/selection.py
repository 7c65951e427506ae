"""Selection operators: the start / end / sequence list, the map filter and
the detail (nearby posture) selection.

Every button of the panel that changes what is selected is one of these
operators, so it is scriptable, undoable and found by F3 search.  Key poses
are referred to by timeline-marker name (``scene.keypose.sequence[i].marker``);
item 0 of the sequence is the start, the last item the end.

After each change the map image is redrawn (``state.refresh_images``) so
the panel and the picker overlay show the new selection; drawing code never
writes data.  The sequence itself is kept by ``sequence.py``.
"""
import bpy
from bpy.props import (CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       PointerProperty, StringProperty)

from . import posing, sequence, state


def _refresh(context):
    state.refresh_images(context.scene)
    state.tag_redraw(context)


def _marker_or_active(self, context):
    """The operator's ``marker`` argument, or the key pose active in the list.
    Returns ``None`` (after reporting) when there is none or it does not exist."""
    scene = context.scene
    name = self.marker or sequence.active_marker_name(scene)
    if not name:
        self.report({'ERROR'}, "No key pose chosen: select one in the key-pose list or pass marker=")
        return None
    if name not in scene.timeline_markers and not _is_built_key_pose(scene, name):
        self.report({'ERROR'}, f"No timeline marker named {name!r}")
        return None
    return name


def _is_built_key_pose(scene, name):
    # key poses can also come from pose markers of the source actions
    # (listed as "Action:name"): accept every label of the built graph
    view = state.current_build(scene)
    return view is not None and view.key_pose_index(name) is not None


def key_pose_scene_frame(scene, name):
    """Scene frame showing key pose ``name`` (None if unknown)."""
    view = state.current_build(scene)
    if view is not None:
        k = view.key_pose_index(name)
        if k is not None:
            kp = view.db.key_poses[k]
            return int(round(view.scene_frame(kp.clip, kp.row)))
    marker = scene.timeline_markers.get(name)
    return marker.frame if marker is not None else None


_MARKER_PROP = StringProperty(name="Key Pose", default="",
                              description="Timeline marker name of the key pose (empty: the one active in the list)")


class _MarkerToSequence:
    """Shared by the three operators that put one key pose (a marker name, or
    the one active in the key-pose list) into the sequence."""
    bl_options = {'REGISTER', 'UNDO'}

    marker: _MARKER_PROP

    @classmethod
    def poll(cls, context):
        return context.scene is not None and len(context.scene.timeline_markers) > 0

    def execute(self, context):
        name = _marker_or_active(self, context)
        if name is None:
            return {'CANCELLED'}
        type(self).apply(context.scene, name)
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_sequence_set_start(_MarkerToSequence, bpy.types.Operator):
    """Use the key pose as the start of the generated motion"""
    bl_idname = "keypose.sequence_set_start"
    bl_label = "Set Start Pose"
    apply = staticmethod(sequence.set_start)


class KEYPOSE_OT_sequence_set_end(_MarkerToSequence, bpy.types.Operator):
    """Use the key pose as the end of the generated motion"""
    bl_idname = "keypose.sequence_set_end"
    bl_label = "Set End Pose"
    apply = staticmethod(sequence.set_end)


class KEYPOSE_OT_sequence_append(_MarkerToSequence, bpy.types.Operator):
    """Append the key pose to the sequence (it becomes the new end; the old end is passed through)"""
    bl_idname = "keypose.sequence_append"
    bl_label = "Append Pose"
    apply = staticmethod(sequence.append)


def _has_sequence(context):
    return context.scene is not None and len(context.scene.keypose.sequence) > 0


class KEYPOSE_OT_sequence_remove(bpy.types.Operator):
    """Remove a pose from the sequence"""
    bl_idname = "keypose.sequence_remove"
    bl_label = "Remove Pose"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Index", default=-1, description="Item to remove (-1: the active item)")

    @classmethod
    def poll(cls, context):
        return _has_sequence(context)

    def execute(self, context):
        s = context.scene.keypose
        i = s.sequence_index if self.index < 0 else self.index
        if not 0 <= i < len(s.sequence):
            self.report({'ERROR'}, f"No sequence item {i} (the sequence has {len(s.sequence)})")
            return {'CANCELLED'}
        s.sequence.remove(i)
        s.sequence_index = min(i, len(s.sequence) - 1) if len(s.sequence) else 0
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_sequence_move(bpy.types.Operator):
    """Move the active pose up or down in the sequence"""
    bl_idname = "keypose.sequence_move"
    bl_label = "Move Pose"
    bl_options = {'REGISTER', 'UNDO'}

    direction: EnumProperty(name="Direction", items=(
        ('UP', "Up", "Visit this pose earlier"),
        ('DOWN', "Down", "Visit this pose later"),
    ))

    @classmethod
    def poll(cls, context):
        return context.scene is not None and len(context.scene.keypose.sequence) > 1

    @classmethod
    def description(cls, context, props):
        return "Visit the active pose earlier" if props.direction == 'UP' else "Visit the active pose later"

    def execute(self, context):
        s = context.scene.keypose
        i = s.sequence_index
        j = i - 1 if self.direction == 'UP' else i + 1
        if not (0 <= i < len(s.sequence) and 0 <= j < len(s.sequence)):
            self.report({'WARNING'}, "The pose is already at that end of the sequence")
            return {'CANCELLED'}
        s.sequence.move(i, j)
        s.sequence_index = j
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_sequence_swap(bpy.types.Operator):
    """Swap start and end: play the sequence backwards"""
    bl_idname = "keypose.sequence_swap"
    bl_label = "Swap Start and End"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and len(context.scene.keypose.sequence) > 1

    def execute(self, context):
        s = context.scene.keypose
        names = [it.marker for it in s.sequence]
        # reverse the whole list: the poses in between are then visited in
        # the reverse order too, which is what "backwards" means.  Frame
        # counts belong to the segment ending at an item, so they stay with
        # their position.
        for item, name in zip(s.sequence, reversed(names)):
            item.marker = name
        s.sequence_index = len(s.sequence) - 1 - s.sequence_index
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_sequence_clear(bpy.types.Operator):
    """Remove every pose from the sequence"""
    bl_idname = "keypose.sequence_clear"
    bl_label = "Clear Sequence"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _has_sequence(context)

    def execute(self, context):
        s = context.scene.keypose
        s.sequence.clear()
        s.sequence_index = 0
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_set_map_type(bpy.types.Operator):
    """Show only key poses of one type on the map (empty: all types)"""
    bl_idname = "keypose.set_map_type"
    bl_label = "Filter Map by Type"
    bl_options = {'REGISTER', 'UNDO'}

    type: StringProperty(name="Type", default="", description="Key-pose type to show (empty: all)")

    def execute(self, context):
        s = context.scene.keypose
        if s.map_type != self.type:
            # another map: the zoomed view of the last one means nothing there
            s.map_type = self.type
            s.map_zoom = 1.0
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_select_key_pose(bpy.types.Operator):
    """Make a key pose the active one in the list and show it on the armature"""
    bl_idname = "keypose.select_key_pose"
    bl_label = "Show Key Pose"
    bl_options = {'REGISTER', 'UNDO'}

    marker: StringProperty(name="Key Pose", default="", description="Timeline marker name")

    def execute(self, context):
        scene = context.scene
        i = scene.timeline_markers.find(self.marker)
        if i < 0:
            self.report({'ERROR'}, f"No timeline marker named {self.marker!r}")
            return {'CANCELLED'}
        scene.keypose.key_pose_index = i
        scene.keypose.route_candidate = self.marker     # the viewport previews its route (route_view.py)
        view = state.current_build(scene)
        k = view.key_pose_index(self.marker) if view is not None else None
        if k is not None:
            kp = view.db.key_poses[k]
            posing.show_posture(scene, view, kp.clip, kp.row)
        else:
            scene.frame_set(scene.timeline_markers[i].frame)
        _refresh(context)
        return {'FINISHED'}


# -- detail: nearby postures / postures reaching a body-part target ---------

DETAIL_MODES = (
    ('NEARBY', "Similar Postures", "Postures close to the selected key pose"),
    ('TARGET', "Body-Part Target", "Postures in which a body part reaches the target (Empty or 3D cursor)"),
)


class KEYPOSE_PG_detail_item(bpy.types.PropertyGroup):
    """One posture found by the detail query (a frame of a source action)."""
    clip: IntProperty(name="Clip", default=0)
    clip_name: StringProperty(name="Action", default="")
    row: IntProperty(name="Row", default=0, description="Row of the clip (0-based)")
    scene_frame: IntProperty(name="Scene Frame", default=0)
    distance: FloatProperty(name="Distance", default=0.0, precision=4,
                            description="Posture distance to the selected key pose, or target distance (m)")
    # COLOR_GAMMA: the value is an sRGB display colour (the map's), so the
    # list swatch shows exactly the colour of the ghost and the map ring
    color: FloatVectorProperty(name="Colour", subtype='COLOR_GAMMA', size=3, min=0.0, max=1.0,
                               default=(1.0, 1.0, 1.0))


def _detail_index_changed(self, context):
    # selecting a row in the list previews that posture (update callbacks,
    # not draw, are where data may change)
    if 0 <= self.index < len(self.items):
        _preview_detail(context, self.items[self.index])
    state.tag_redraw(context)


class KEYPOSE_PG_detail(bpy.types.PropertyGroup):
    """Result of the last detail query, shown as a list and as ghosts."""
    mode: EnumProperty(name="Find", default='NEARBY', items=DETAIL_MODES)
    source: StringProperty(name="Key Pose", default="", description="Key pose the query was run for")
    items: CollectionProperty(type=KEYPOSE_PG_detail_item)
    index: IntProperty(name="Posture", default=-1, update=_detail_index_changed)


# Colours of the ghosts, shared by the viewport and the map (colour-blind
# friendly "tab10"-like palette).
PALETTE = (
    (0.12, 0.47, 0.71), (1.00, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50),
    (0.74, 0.74, 0.13), (0.09, 0.75, 0.81), (0.68, 0.78, 0.91), (1.00, 0.73, 0.47),
    (0.60, 0.87, 0.54), (1.00, 0.60, 0.59), (0.77, 0.69, 0.84), (0.77, 0.61, 0.58),
)


def _preview_detail(context, item):
    scene = context.scene
    view = state.current_build(scene)
    if view is None or item.clip >= len(view.db.clips):
        if item.scene_frame != scene.frame_current:
            scene.frame_set(item.scene_frame)
        return
    posing.show_posture(scene, view, item.clip, item.row)


class KEYPOSE_OT_detail_find(bpy.types.Operator):
    """Find postures similar to the selected key pose, or postures in which the
    chosen body part reaches the target (an Empty, or the 3D cursor)"""
    bl_idname = "keypose.detail_find"
    bl_label = "Find Postures"
    bl_options = {'REGISTER', 'UNDO'}

    mode: EnumProperty(name="Find", default='NEARBY', items=DETAIL_MODES)
    marker: _MARKER_PROP

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def invoke(self, context, event):
        self.mode = context.scene.keypose_detail.mode
        return self.execute(context)

    def execute(self, context):
        scene = context.scene
        s = scene.keypose
        build = state.current_build(scene)
        if build is None:
            self.report({'ERROR'}, "Build the motion graph first (KeyPose > Source > Build)")
            return {'CANCELLED'}
        try:
            if self.mode == 'NEARBY':
                name = _marker_or_active(self, context)
                if name is None:
                    return {'CANCELLED'}
                k = build.key_pose_index(name)
                if k is None:
                    self.report({'ERROR'}, f"Key pose {name!r} is not part of the built graph; rebuild")
                    return {'CANCELLED'}
                found = build.nearby(k, s.detail_count)
                source = name
            else:
                target = (s.target_object.matrix_world.translation if s.target_object is not None
                          else scene.cursor.location)
                if not s.target_bone:
                    self.report({'ERROR'}, "Choose the body part (bone) that should reach the target")
                    return {'CANCELLED'}
                if s.armature is None:
                    self.report({'ERROR'}, "Choose the source armature first")
                    return {'CANCELLED'}
                here = posing.armature_positions(s.armature, build.db.skeleton.names)
                found = build.for_target(s.target_bone, tuple(target), s.detail_count, here)
                source = f"{s.target_bone} \u2192 " + (s.target_object.name if s.target_object else "3D cursor")
        except (KeyError, ValueError) as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        det = scene.keypose_detail
        det.mode = self.mode
        det.items.clear()
        det.source = source
        for n, (clip, row, dist, colour) in enumerate(found):
            it = det.items.add()
            it.clip = clip
            it.clip_name = build.db.clips[clip].name
            it.row = row
            it.scene_frame = int(round(build.scene_frame(clip, row)))
            it.distance = dist
            # the core's result colours: render_map rings matched key poses
            # in the same colour, so ghost and map agree
            it.color = tuple(colour[:3]) if colour is not None else PALETTE[n % len(PALETTE)]
        # no update callback storm: set the index without previewing, the
        # user's choice (list click / detail_select) previews
        det["index"] = -1
        if not found:
            self.report({'WARNING'}, "No posture found")
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_detail_select(bpy.types.Operator):
    """Select one of the found postures and show it on the armature"""
    bl_idname = "keypose.detail_select"
    bl_label = "Select Posture"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Index", default=0, min=0)

    @classmethod
    def poll(cls, context):
        return context.scene is not None and len(context.scene.keypose_detail.items) > 0

    def execute(self, context):
        det = context.scene.keypose_detail
        if not 0 <= self.index < len(det.items):
            self.report({'ERROR'}, f"No posture {self.index} (found {len(det.items)})")
            return {'CANCELLED'}
        det.index = self.index  # update callback previews
        _refresh(context)
        return {'FINISHED'}


class KEYPOSE_OT_detail_clear(bpy.types.Operator):
    """Forget the found postures (hides their ghosts)"""
    bl_idname = "keypose.detail_clear"
    bl_label = "Clear Postures"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and len(context.scene.keypose_detail.items) > 0

    def execute(self, context):
        det = context.scene.keypose_detail
        det.items.clear()
        det["index"] = -1
        det.source = ""
        _refresh(context)
        return {'FINISHED'}


classes = (
    KEYPOSE_PG_detail_item, KEYPOSE_PG_detail,
    KEYPOSE_OT_sequence_set_start, KEYPOSE_OT_sequence_set_end, KEYPOSE_OT_sequence_append,
    KEYPOSE_OT_sequence_remove, KEYPOSE_OT_sequence_move, KEYPOSE_OT_sequence_swap,
    KEYPOSE_OT_sequence_clear, KEYPOSE_OT_set_map_type, KEYPOSE_OT_select_key_pose,
    KEYPOSE_OT_detail_find, KEYPOSE_OT_detail_select, KEYPOSE_OT_detail_clear,
)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    # detail results live beside scene.keypose (their own group, so the
    # shared settings group stays as the team defined it)
    bpy.types.Scene.keypose_detail = PointerProperty(type=KEYPOSE_PG_detail)


def unregister():
    del bpy.types.Scene.keypose_detail
    _unregister()
