"""Settings and selections, stored per scene so they are saved with the .blend.

``scene.keypose`` holds everything the panel and the operators share.  Key
poses are referred to by marker name (stable across save/reload); the
sequence list is the chosen path: item 0 is the start, the last item the end,
the items between are visited in order.
"""
import bpy
from bpy.app.handlers import persistent
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)

from . import compat, scene_read, state
from .core import timebase
from .core.synthesis import DEFAULT_BLEND_MODE


def _is_armature(_self, obj):
    return obj.type == 'ARMATURE'


def _scene_fps(settings) -> float:
    scene = settings.id_data
    return compat.scene_fps(scene) if isinstance(scene, bpy.types.Scene) else timebase.REFERENCE_FPS


def _frames_view(seconds_name, least, *, whole=True):
    """get/set of a setting kept in seconds, seen in frames at the scene rate
    (the former frame settings: scripts and the CLI's frame options)."""
    def get(self):
        value = getattr(self, seconds_name)
        if whole:
            return 0 if least == 0 and value <= 0 else timebase.frames(value, _scene_fps(self), least=max(least, 1))
        return timebase.frames_float(value, _scene_fps(self))

    def set(self, value):
        setattr(self, seconds_name, max(float(value), float(least)) / _scene_fps(self))
    return get, set


_WINDOW = _frames_view("window_s", 2)
_COST = _frames_view("transition_cost_s", 0, whole=False)
_BLEND = _frames_view("blend_s", 0)


def _armature_changed(self, context):
    """Another armature: its own actions are listed at once (no Refresh)."""
    if self.armature is not None:
        scene_read.sync_actions(self, self.armature)
    else:
        self.actions.clear()


def _is_empty(_self, obj):
    return obj.type == 'EMPTY'


def _redraw_map(_self, context):
    state.refresh_images(context.scene, graph=False)
    state.tag_redraw(context)


class KEYPOSE_PG_action_item(bpy.types.PropertyGroup):
    """One source action of the armature, with an include toggle."""
    action: PointerProperty(type=bpy.types.Action, name="Action")
    include: BoolProperty(name="Include", default=True,
                          description="Use this action as source motion for the motion graph")


class KEYPOSE_PG_pose_ref(bpy.types.PropertyGroup):
    """A chosen key pose (by marker name) with an optional frame count for the
    segment that ends at it."""
    marker: StringProperty(name="Key pose", description="Name of the timeline marker of the key pose")
    frames: IntProperty(name="Frames", default=0, min=0, soft_max=600,
                        description="Reach this key pose after exactly this many frames (0: as fast as possible)")
    target: PointerProperty(type=bpy.types.Object, name="Target", poll=_is_empty,
                            description="Empty where this key pose must be reached (its X axis: the facing); "
                                        "none: wherever the motion arrives (the last key pose: the panel's target)")


class KEYPOSE_PG_settings(bpy.types.PropertyGroup):
    armature: PointerProperty(type=bpy.types.Object, name="Armature", poll=_is_armature,
                              description="Armature whose actions are the source motion", update=_armature_changed)
    actions: CollectionProperty(type=KEYPOSE_PG_action_item)
    action_index: IntProperty(default=0)

    # motion graph
    window_s: FloatProperty(name="Transition Window", default=timebase.DEFAULT_WINDOW_S, min=0.01, max=4.0,
                            precision=3, step=1, unit='TIME_ABSOLUTE',
                            description="Seconds compared (and blended) at a transition; in frames of the "
                                        "scene rate, at least 2")
    window: IntProperty(name="Transition Window (frames)", min=2, max=60, get=_WINDOW[0], set=_WINDOW[1],
                        description="The transition window in frames at the scene rate")
    auto_threshold: BoolProperty(name="Automatic Threshold", default=True,
                                 description="Derive the transition threshold from the data")
    threshold: FloatProperty(name="Threshold", default=0.05, min=0.0, soft_max=5.0, precision=4,
                             description="Largest windowed posture distance accepted for a transition")

    # generation
    avoid_unspecified: BoolProperty(name="Avoid Unrequested Motion", default=True,
                                    description="Prefer paths that pass no key poses of types you did not ask for")
    transition_cost_s: FloatProperty(name="Transition Cost", default=timebase.DEFAULT_TRANSITION_COST_S, min=0.0,
                                     soft_max=1.0, precision=3, step=1, unit='TIME_ABSOLUTE',
                                     description="Count every transition as this much extra time: higher values "
                                                 "take longer runs of the original motion instead of many short "
                                                 "blends (0: shortest time, as in the paper)")
    transition_cost: FloatProperty(name="Transition Cost (frames)", min=0.0, soft_max=30.0, precision=1,
                                   get=_COST[0], set=_COST[1],
                                   description="The transition cost in frames at the scene rate")
    foot_lock: BoolProperty(name="Foot Lock", default=True,
                            description="Hold planted feet where they were planted (leg IK); the requested key "
                                        "poses keep their exact pose")
    blend_mode: EnumProperty(name="Blend", default=DEFAULT_BLEND_MODE.upper(), items=(
        ('CROSSFADE', "Cross-fade", "Mix the two takes over the transition (Kovar et al.)"),
        ('INERTIALIZE', "Inertialize", "Switch to the incoming take at once; the difference decays smoothly"),
    ))
    blend_s: FloatProperty(name="Blend", default=0.0, min=0.0, max=2.0, precision=3, step=1, unit='TIME_ABSOLUTE',
                           description="Seconds blended at each transition (0: the transition window)")
    blend_frames: IntProperty(name="Blend Frames", min=0, max=60, get=_BLEND[0], set=_BLEND[1],
                              description="Frames blended at each transition at the scene rate (0: the window)")
    # placement (core/placement.py): where the motion starts and where its end key pose lands
    start_at: EnumProperty(name="Start At", default='SOURCE', items=(
        ('SOURCE', "Source", "The start key pose where it was captured"),
        ('HERE', "Here", "Where the armature stands at the playhead, facing the way it faces"),
    ))
    place_target: EnumProperty(name="End Target", default='NONE', items=(
        ('NONE', "None", "The motion ends wherever its path takes it"),
        ('OBJECT', "Empty", "The end key pose is reached at the chosen Empty (its X axis: the facing)"),
        ('CURSOR', "3D Cursor", "The end key pose is reached at the 3D cursor (its X axis: the facing)"),
    ))
    place_object: PointerProperty(type=bpy.types.Object, name="Target Empty", poll=_is_empty,
                                  description="Empty where the end key pose must be reached")
    place_use: EnumProperty(name="Match", default='BOTH', items=(
        ('BOTH', "Both", "Reach the target's position and facing"),
        ('POSITION', "Position", "Reach the target's position, facing as the path arrives"),
        ('FACING', "Facing", "Face the target's direction, wherever the path arrives"),
    ))
    show_route: BoolProperty(name="Show Route", default=True,
                             description="Draw the route the motion would take (root trajectory and a ghost of "
                                         "the end pose) while picking")
    output_mode: EnumProperty(name="Output", default='ACTIVE', items=(
        ('ACTIVE', "Active Action", "Assign the generated action as the armature's active action"),
        ('NLA', "NLA Strip", "Add the generated action as a new NLA strip at the current frame"),
    ))
    sequence: CollectionProperty(type=KEYPOSE_PG_pose_ref)
    sequence_index: IntProperty(default=0)
    pick_mode: EnumProperty(name="Pick", default='START', items=(
        ('START', "Start", "A click sets the start pose"),
        ('END', "End", "A click sets the end pose"),
        ('APPEND', "Append", "A click appends a pose to the sequence"),
    ))

    # latent map
    map_type: StringProperty(name="Map", default="",
                             description="Key-pose type shown on the map (empty: all types)")
    map_size: IntProperty(name="Map Size", default=512, min=256, max=1024)
    map_zoom: FloatProperty(name="Map Zoom", default=1.0, min=1.0, max=16.0, update=_redraw_map,
                            description="Magnification of the latent map (mouse wheel in the picker)")
    map_centre: FloatVectorProperty(name="Map Centre", size=2, default=(0.5, 0.5), min=0.0, max=1.0,
                                    update=_redraw_map,
                                    description="Map point (u, v) at the centre of the zoomed view")
    key_pose_index: IntProperty(name="Key Pose", default=0)
    hover_marker: StringProperty(default="", options={'SKIP_SAVE'})
    # the key pose last shown from the key-pose list: its route is previewed as a pick would make it
    route_candidate: StringProperty(default="", options={'SKIP_SAVE'})

    # detail
    mark_type: StringProperty(name="Type", default="punch",
                              description="Type of the key pose marked by Mark Key Pose")
    target_object: PointerProperty(type=bpy.types.Object, name="Target",
                                   description="Empty whose position is the body-part target (none: 3D cursor)")
    target_bone: StringProperty(name="Body Part", default="",
                                description="Bone that should reach the target")
    detail_count: IntProperty(name="Count", default=6, min=1, max=16)
    show_ghosts: BoolProperty(name="Show Ghosts", default=True)

    # last result (JSON of the core report; also stored on the generated action)
    last_report: StringProperty(default="")


classes = (KEYPOSE_PG_action_item, KEYPOSE_PG_pose_ref, KEYPOSE_PG_settings)
_register, _unregister = bpy.utils.register_classes_factory(classes)


# settings a former version kept in frames, now in seconds: (its frame name, the seconds setting)
FORMER_FRAME_SETTINGS = (("window", "window_s"), ("transition_cost", "transition_cost_s"),
                         ("blend_frames", "blend_s"))


def migrate_frame_settings(scene):
    """A .blend saved when these settings were frames keeps its values: the
    stored frame count becomes seconds at the scene's rate."""
    settings = scene.keypose
    for frames_name, seconds_name in FORMER_FRAME_SETTINGS:
        if frames_name in settings.keys():
            value = settings[frames_name]
            del settings[frames_name]
            if seconds_name not in settings.keys():
                setattr(settings, frames_name, value)


@persistent
def _migrate_on_load(_file):
    for scene in bpy.data.scenes:
        migrate_frame_settings(scene)


def register():
    _register()
    bpy.types.Scene.keypose = PointerProperty(type=KEYPOSE_PG_settings)
    bpy.app.handlers.load_post.append(_migrate_on_load)


def unregister():
    if _migrate_on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_migrate_on_load)
    del bpy.types.Scene.keypose
    _unregister()
