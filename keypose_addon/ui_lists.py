"""The UI lists of the KeyPose tab: source actions, the start/end sequence,
all key poses (timeline markers, with a type filter) and the detail results."""
import bpy

from . import sequence
from .core.database import key_pose_type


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
        scene = context.scene
        names = sequence.sequence_names(scene)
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


classes = (KEYPOSE_UL_actions, KEYPOSE_UL_sequence, KEYPOSE_UL_key_poses, KEYPOSE_UL_detail)
