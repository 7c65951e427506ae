"""Where the motion would go, shown before Generate, and the Placement sub-panel.

While picking, the route of the motion that a click would ask for (the
panel's sequence with the key pose under the picker's cursor, or the one
last shown from the key-pose list, put in as the pick mode says) is planned and played by the generator's own core function
(``core.placement_search.placed_motion``, without foot locking, which keeps
the key poses and moves the pelvis only vertically); the viewport draws its
root's floor trajectory from the start and a ghost of the end pose where
the motion would end.  POST_VIEW drawing only with a window (never in
background mode).  With *Start At: Here* the picker holds the armature's
floor pose from when it started, since hovering moves the playhead.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import bpy
import numpy as np

from . import drawing, gui, placement_scene, sequence, state
from .core import placement as pl
from .core.paths import PathError
from .core.placement_search import placed_motion

ROUTE_COLOUR = (1.0, 0.55, 0.1, 0.95)     # the floor trajectory
GHOST_COLOUR = (0.2, 0.85, 1.0, 0.9)      # the end pose where the motion would end
_STATE = {"here": None, "routes": {}, "error": ""}
CACHED_ROUTES = 8      # the hovered routes and the panel's own, without replanning on every redraw
_HANDLES = {}


@dataclass
class Route:
    names: list             # marker names of the previewed sequence
    track: np.ndarray       # (F, 3) root floor trajectory, world
    ghost: np.ndarray       # (J, 3) end pose, world
    distance: float         # metres, start key pose -> end key pose (root on the floor)
    turn: float             # degrees, start facing -> end facing
    placement: dict         # the generator's placement report


def preview_names(scene):
    """Marker names of the route to preview: the sequence, with the key pose
    under the picker's cursor (else the one last shown from the key-pose
    list) applied as a click in the pick mode would."""
    s = scene.keypose
    names = list(sequence.sequence_names(scene))
    hover = s.hover_marker or s.route_candidate
    if hover:
        if s.pick_mode == 'START':
            names = [hover] + names[1:]
        elif s.pick_mode == 'END' and len(names) >= 2:
            names = names[:-1] + [hover]
        else:
            names = names + [hover]
    return names if len(names) >= 2 and all(names) else None


def begin_picking(scene):
    """Hold the armature's floor pose now (the picker's hover moves the playhead)."""
    view = state.current_build(scene)
    arm = scene.keypose.armature
    _STATE["here"] = None
    if view is not None and arm is not None and arm.type == 'ARMATURE':
        try:
            _STATE["here"] = placement_scene.armature_floor_pose(arm, view.db)
        except ValueError:
            _STATE["here"] = None


def end_picking():
    _STATE["here"] = None


def _matrix_key(obj):
    return None if obj is None else (obj.name, tuple(round(v, 5) for row in obj.matrix_world for v in row))


def route(scene, names=None):
    """The Route the generator would take for ``names`` (default: ``preview_names``), or None."""
    view = state.current_build(scene)
    names = preview_names(scene) if names is None else list(names)
    if view is None or not names:
        return None
    s = scene.keypose
    here = _STATE["here"]
    if here is None and s.start_at == 'HERE' and s.armature is not None:
        here = placement_scene.armature_floor_pose(s.armature, view.db)
    items = [_matrix_key(it.target) for it in s.sequence]
    key = (id(view.entry), tuple(names), s.start_at, s.place_target, s.place_use, _matrix_key(s.place_object),
           tuple(round(v, 5) for row in scene.cursor.matrix for v in row), tuple(items),
           None if here is None else tuple(np.round(here, 6)), s.avoid_unspecified, s.transition_cost,
           s.blend_frames, s.blend_mode, tuple(it.frames for it in s.sequence))
    routes = _STATE["routes"]
    if key in routes:
        found, _STATE["error"] = routes[key]
        return found
    if len(routes) >= CACHED_ROUTES:
        routes.pop(next(iter(routes)))
    _STATE["error"] = ""
    try:
        indices = [view.key_pose_index(n) for n in names]
        if any(i is None or i < 0 for i in indices):
            raise ValueError("a key pose of the route is not in the built graph")
        placement = placement_scene.placement_for(scene, view.db, indices, here=here,
                                                  item_targets=names == sequence.sequence_names(scene))
        frames = [it.frames or None for it in list(s.sequence)[1:]] if names == sequence.sequence_names(scene) \
            else None
        _, motion = placed_motion(view.db, view.entry.graph, indices, placement,
                                  frames=None if not frames or not any(frames) else frames,
                                  avoid_unspecified=s.avoid_unspecified, transition_cost=s.transition_cost,
                                  blend=s.blend_frames or None, blend_mode=s.blend_mode.lower(), foot_lock=False)
    except (PathError, ValueError) as exc:
        routes[key] = (None, str(exc))
        _STATE["error"] = str(exc)
        return None
    track, ghost, dist, turn = pl.route(view.db, motion)
    routes[key] = (Route(names, track, ghost, dist, turn, motion.report.get("placement") or {}), "")
    return routes[key][0]


def last_error():
    return _STATE["error"]


def _draw_route():
    gpu, _, batch_for_shader = drawing.gpu_modules()
    scene = bpy.context.scene
    if scene is None or not scene.keypose.show_route or not (scene.keypose.hover_marker
                                                              or scene.keypose.route_candidate):
        return
    r = route(scene)
    if r is None:
        return
    view = state.current_build(scene)
    shader = drawing.shader("UNIFORM_COLOR")
    gpu.state.blend_set('ALPHA')
    gpu.state.depth_test_set('NONE')
    gpu.state.line_width_set(3.0)
    shader.bind()
    shader.uniform_float("color", ROUTE_COLOUR)
    batch_for_shader(shader, 'LINE_STRIP', {"pos": [tuple(p) for p in r.track]}).draw(shader)
    lines = []
    for j, p in enumerate(view.db.skeleton.parents):
        if p >= 0:
            lines += [tuple(r.ghost[p]), tuple(r.ghost[j])]
    gpu.state.line_width_set(2.5)
    shader.uniform_float("color", GHOST_COLOUR)
    batch_for_shader(shader, 'LINES', {"pos": lines}).draw(shader)
    gpu.state.point_size_set(5.0)
    batch_for_shader(shader, 'POINTS', {"pos": [tuple(v) for v in r.ghost]}).draw(shader)
    gpu.state.line_width_set(1.0)
    gpu.state.point_size_set(1.0)
    gpu.state.blend_set('NONE')


_draw_route_safe = drawing.safe(_draw_route)


def _placement_line(rep):
    """One line about the last generated motion's placement, or ''."""
    if not rep or not rep.get("target"):
        return ""
    corr = rep.get("correction") or {}
    if rep.get("unreachable"):
        miss = rep.get("missed") or {}
        return (f"Target missed by {miss.get('distance_cm', 0):.0f} cm, {abs(miss.get('turn_deg', 0)):.0f}\u00b0 "
                f"(at most {rep['bound']['step_cm_per_frame']:g} cm, {rep['bound']['turn_deg_per_frame']:g}\u00b0 "
                f"a frame): pick closer poses or a nearer target")
    return (f"Placed: moved {corr.get('distance_cm', 0):.0f} cm, turned {corr.get('turn_deg', 0):.0f}\u00b0 "
            f"(at most {corr.get('largest_step_cm', 0):.1f} cm, {corr.get('largest_turn_deg', 0):.1f}\u00b0 a frame)")


class KEYPOSE_PT_placement(gui.Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_placement"
    bl_label = "Placement"
    bl_parent_id = "KEYPOSE_PT_generate"
    bl_options = {'DEFAULT_CLOSED'}

    def draw_header(self, context):
        r = route(context.scene, sequence.sequence_names(context.scene)) \
            if len(sequence.sequence_names(context.scene)) >= 2 else None
        text = "" if r is None else f"{r.distance:.2f} m, turn {r.turn:+.0f}\u00b0"
        self.layout.label(text=text, icon='ORIENTATION_GIMBAL')

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        s = scene.keypose
        layout.row().prop(s, "start_at", expand=True)
        layout.row().prop(s, "place_target", expand=True)
        col = layout.column()
        if s.place_target == 'OBJECT':
            col.prop(s, "place_object")
        if s.place_target != 'NONE' or any(it.target for it in s.sequence):
            col.row().prop(s, "place_use", expand=True)
        if 0 <= s.sequence_index < len(s.sequence) and s.sequence_index > 0:
            item = s.sequence[s.sequence_index]
            col.prop(item, "target", text=f"{item.marker or 'Key pose'} at")
        layout.prop(s, "show_route")
        names = sequence.sequence_names(scene)
        r = route(scene, names) if len(names) >= 2 and all(names) else None
        if r is not None:
            layout.label(text=f"Start to end: {r.distance:.2f} m, turn {r.turn:+.0f}\u00b0", icon='TRACKING')
        elif last_error():
            layout.label(text=last_error(), icon='ERROR')
        line = _placement_line(_last_placement(s))
        if line:
            layout.label(text=line, icon='CHECKMARK' if "Placed" in line else 'ERROR')


def _last_placement(s):
    try:
        return json.loads(s.last_report).get("placement") if s.last_report else None
    except ValueError:
        return None


classes = (KEYPOSE_PT_placement,)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    if not bpy.app.background:
        _HANDLES["route"] = bpy.types.SpaceView3D.draw_handler_add(_draw_route_safe, (), 'WINDOW', 'POST_VIEW')


def unregister():
    handle = _HANDLES.pop("route", None)
    if handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(handle, 'WINDOW')
    _unregister()
