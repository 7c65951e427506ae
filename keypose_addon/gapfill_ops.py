"""Continue an animation from the playhead, fill a gap between two frames.

Blender glue around ``core.gapfill``: read the poses (the armature's
evaluated pose at scene frames, or the keyed rows of an action), build or
fetch the graph, fill, write a new action.  Operators
``keypose.generate_from_playhead`` and ``keypose.fill_gap``, the sub-panel
``KEYPOSE_PT_continue`` and its settings ``scene.keypose_continue``.  The
CLI's ``--from-frame`` / ``--to-frame`` call ``generate_between`` here.
"""
from __future__ import annotations

import json

import numpy as np
from scipy.spatial.transform import Rotation

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty, PointerProperty, StringProperty

from . import compat, gui, operators, pipeline, scene_read, scene_write
from .core import timebase
from .core.gapfill import PoseFrames, clip_pose, fill_gap
from .core.gapfill_consensus import CONSENSUS
from .core.progress import Progress
from .core.synthesis import Motion

def context_frames(scene) -> int:
    """Frames before the start pose that are compared with the graph
    (``timebase.DEFAULT_CONTEXT_S``: 10 frames at 30 fps)."""
    return timebase.frames(timebase.DEFAULT_CONTEXT_S, compat.scene_fps(scene), least=2)


# ---------------------------------------------------------------------------
# reading poses
def evaluated_pose(scene, obj, names, frames) -> PoseFrames:
    """The armature's pose (local channels of every bone, as Blender
    evaluates them: active action, NLA, anything) at each scene frame of
    ``frames``; the current frame is restored."""
    bones = obj.pose.bones
    order = [bones.find(n) for n in names]
    connected = np.array([obj.data.bones[n].use_connect for n in names])
    keep = scene.frame_current, scene.frame_subframe
    mats = []
    try:
        for f in frames:
            scene.frame_set(int(f))
            buf = np.empty(len(bones) * 16, dtype=np.float32)
            bones.foreach_get("matrix_basis", buf)
            mats.append(buf.reshape(-1, 4, 4).transpose(0, 2, 1)[order])   # column-major -> rows
    finally:
        scene.frame_set(keep[0], subframe=keep[1])
    m = np.asarray(mats, dtype=np.float64)                                  # (F, J, 4, 4)
    rot3 = m[..., :3, :3]
    rot3 = rot3 / np.maximum(np.linalg.norm(rot3, axis=-2, keepdims=True), 1e-12)   # drop scale
    quat = Rotation.from_matrix(rot3.reshape(-1, 3, 3)).as_quat().reshape(m.shape[:2] + (4,))
    trans = m[..., :3, 3].copy()
    trans[:, connected] = 0.0            # Blender ignores a connected bone's location
    return PoseFrames(quat, trans, f"{obj.name} @ {int(frames[-1])}")


def action_pose(obj, action, frame: int, names, *, before: int = 0, after: int = 0) -> PoseFrames:
    """Keyed rows ``frame - before .. frame + after`` of ``action`` (action
    frames, clamped to its keys) as PoseFrames."""
    rot, trans, first = scene_read.read_action(action, obj, names)
    row = int(frame) - first
    if not 0 <= row < len(rot):
        raise ValueError(f"frame {frame} is outside the keys of action {action.name!r} "
                         f"({first}..{first + len(rot) - 1})")
    a, b = max(0, row - before), min(len(rot), row + after + 1)
    return PoseFrames(rot[a:b], trans[a:b], f"{action.name}:{frame}")


def parse_action_frame(text: str):
    """``ACTION:FRAME`` -> (action, frame); ValueError names what is wrong."""
    name, sep, frame = str(text).rpartition(":")
    if not sep or not name:
        raise ValueError(f"expected ACTION:FRAME, not {text!r}")
    action = bpy.data.actions.get(name)
    if action is None:
        known = ", ".join(sorted(a.name for a in bpy.data.actions)[:8])
        raise ValueError(f"no action named {name!r} (actions: {known or 'none'})")
    try:
        return action, int(frame)
    except ValueError:
        raise ValueError(f"the frame in {text!r} must be a whole number") from None


# ---------------------------------------------------------------------------
# the one code path of the operators and the CLI
def _check_writable(obj, entry):
    if entry.data.evaluated:
        # its deform bones are driven by the rig: keys on them would not play
        raise ValueError(f"{obj.name!r} is read as Blender evaluates it ({'; '.join(entry.data.evaluated)}): "
                         "Continue and Fill cannot write its controls yet; use Generate, or press Bake for "
                         "KeyPose (Source Actions) and work on the baked copy")


def _write(scene, obj, entry, motion, *, name, mode, start_frame, before=None, after=None):
    """Write ``motion`` at ``start_frame``: ``'NLA'`` as a new strip there,
    ``'APPEND'`` as a new active action holding ``before`` (rows keyed up to
    the frame before), the motion, then ``after``; ``'ACTIVE'`` the motion
    alone as the active action."""
    report = dict(motion.report)
    names = entry.db.skeleton.names
    if mode == 'APPEND' and before is not None:
        parts = [before] + [motion] + ([after] if after is not None and len(after.rotations) else [])
        whole = Motion(np.concatenate([p.rotations for p in parts]), np.concatenate([p.translations for p in parts]),
                       motion.fps, report)
        action = scene_write.write_result(scene, obj, whole, names, name=name, mode='ACTIVE',
                                          start_frame=start_frame - len(before.rotations), report=report)
    else:
        action = scene_write.write_result(scene, obj, motion, names, name=name,
                                          mode='NLA' if mode == 'NLA' else 'ACTIVE', start_frame=start_frame,
                                          report=report)
    report["action"] = action.name
    report["start_frame"] = int(start_frame)
    action[scene_read.REPORT_PROP] = json.dumps(report)
    scene.keypose.last_report = json.dumps(report)
    return action, report


def generate_between(scene, obj, start: PoseFrames, end, *, frames=None, place_end=True, mode='NLA',
                     start_frame=None, name=None, before=None, after=None, entry=None):
    """Build (or fetch) the graph of ``obj``, fill from ``start`` to ``end``
    (a key-pose label, or PoseFrames) and write the result.  Returns
    ``(action, report)``; ValueError with a user-facing message.  ``entry``:
    the cache entry the caller fetched for this scene a moment ago."""

    if entry is None:
        entry = pipeline.build_for_scene(scene, obj)
    obj = bpy.data.objects[entry.armature]
    if not isinstance(end, PoseFrames):
        end = pipeline.resolve_key(entry, end)
    settings = scene.keypose
    cs = scene.keypose_continue
    _check_writable(obj, entry)         # before the search: nothing is built for a fill that cannot be written
    db, graph, note = entry.fill_source(cs.use_mirror)
    motion = fill_gap(db, graph, start, end, frames=frames, place_end=place_end,
                      avoid_unspecified=settings.avoid_unspecified, transition_cost=settings.transition_cost,
                      consensus=CONSENSUS if cs.fill_style == 'AGREED' else 1)
    motion.report["mirrored_motion"] = bool(cs.use_mirror and not note)
    if note:
        motion.report["warnings"] = list(motion.report.get("warnings", [])) + [note]
    label = entry.db.key_poses[end].label if isinstance(end, (int, np.integer)) else end.label
    return _write(scene, obj, entry, motion, name=name or f"KeyPose {start.label} > {label}", mode=mode,
                  start_frame=scene.frame_current + 1 if start_frame is None else start_frame,
                  before=before, after=after)


def generate_cli(scene, obj, *, from_frame=None, to_frame=None, from_key=None, to_key=None, frames=None,
                 mode='ACTIVE'):
    """The CLI's ``generate --from-frame ACTION:FRAME`` / ``--to-frame
    ACTION:FRAME`` (each may be replaced by ``--from`` / ``--to`` KEY).  A
    frame end of the same action after the start fills that gap of the
    action in place; a frame of another action is reached as a posture.
    Returns ``(action, report)``."""

    names = scene_read.bone_order(obj)
    start_action = None
    if from_frame:
        start_action, f0 = parse_action_frame(from_frame)
        start = action_pose(obj, start_action, f0, names, before=context_frames(scene) - 1)
        at = f0 + 1
    elif from_key:
        entry = pipeline.build_for_scene(scene, obj)
        kp = entry.db.key_poses[pipeline.resolve_key(entry, from_key)]
        start = clip_pose(entry.db, kp.clip, kp.row, before=context_frames(scene) - 1, label=kp.label)
        at = scene.frame_current + 1
    else:
        raise ValueError("generate needs --from or --from-frame")
    place_end = True
    if to_frame:
        end_action, f1 = parse_action_frame(to_frame)
        end = action_pose(obj, end_action, f1, names)
        place_end = start_action is not None and end_action == start_action and f1 > f0
        if place_end and frames is None:
            frames = f1 - f0 - 1
    elif to_key:
        end = to_key
    else:
        raise ValueError("generate needs --to or --to-frame")
    return generate_between(scene, obj, start, end, frames=frames, place_end=place_end, mode=mode,
                            start_frame=at)


def _action_at(obj, frame):
    """(action, action frame) playing on ``obj`` at a scene frame, any action."""
    action, af, _ = scene_read._playing_at(obj, frame, set(bpy.data.actions))
    return action, af


def continue_from_playhead(scene, obj, *, frames=None, mode='NLA', entry=None):
    """From the pose at the playhead to the chosen end (``scene.keypose_continue``)."""
    cs = scene.keypose_continue
    names = scene_read.bone_order(obj)
    frame = scene.frame_current
    start = evaluated_pose(scene, obj, names, range(frame - context_frames(scene) + 1, frame + 1))
    if cs.end_kind == 'KEY_POSE':
        end = cs.end_key or _sequence_end(scene)
        if not end:
            raise ValueError("Choose the key pose to go to (Continue > To)")
        place_end = True
    else:
        if cs.end_action is None:
            raise ValueError("Choose the action of the end pose (Continue > Action)")
        end = action_pose(obj, cs.end_action, cs.end_frame, names)
        place_end = False
    before = None
    if mode == 'APPEND':
        action, af = _action_at(obj, frame)
        if action is not None:
            rot, trans, first = scene_read.read_action(action, obj, names)
            row = int(round(af)) - first
            rows = slice(0, max(0, min(row + 1, len(rot))))
            before = PoseFrames(rot[rows], trans[rows]) if rows.stop else None
    return generate_between(scene, obj, start, end, frames=frames or None, place_end=place_end, mode=mode,
                            start_frame=frame + 1, name=f"KeyPose Continue {frame}", before=before, entry=entry)


def fill_frames(scene, obj, first: int, last: int, *, mode='NLA', entry=None):
    """Fill the frames strictly between scene frames ``first`` and ``last``
    of the armature's animation with motion from the graph, exactly that many."""
    first, last = int(first), int(last)
    if last - first < 2:
        raise ValueError(f"nothing to fill between frames {first} and {last}: the end must be at least 2 "
                         "frames after the start")
    names = scene_read.bone_order(obj)
    start = evaluated_pose(scene, obj, names, range(first - context_frames(scene) + 1, first + 1))
    end = evaluated_pose(scene, obj, names, [last])
    start.label, end.label = f"frame {first}", f"frame {last}"
    before = after = None
    if mode == 'APPEND':
        action, _ = _action_at(obj, first)
        if action is None:
            raise ValueError(f"no action plays on {obj.name!r} at frame {first}: use Output NLA Strip")
        rot, trans, a0 = scene_read.read_action(action, obj, names)
        r0, r1 = first - a0, last - a0
        before = PoseFrames(rot[:max(r0 + 1, 1)], trans[:max(r0 + 1, 1)]) if r0 >= 0 else None
        if r1 + 1 < len(rot):
            after = PoseFrames(rot[r1 + 1:], trans[r1 + 1:])
    return generate_between(scene, obj, start, end, frames=last - first - 1, place_end=True, mode=mode,
                            start_frame=first + 1, name=f"KeyPose Fill {first}-{last}", before=before, after=after,
                            entry=entry)


def _sequence_end(scene):
    seq = scene.keypose.sequence
    return seq[len(seq) - 1].marker if len(seq) else ""


# ---------------------------------------------------------------------------
# settings, operators, panel
class KEYPOSE_PG_continue(bpy.types.PropertyGroup):
    end_kind: EnumProperty(name="To", default='KEY_POSE', items=(
        ('KEY_POSE', "Key Pose", "Go to a marked key pose (wherever it lands on the floor)"),
        ('FRAME', "Frame", "Go to the pose of a frame of an action (any action)"),
    ))
    end_key: StringProperty(name="Key Pose", default="",
                            description="Marker name or type of the key pose to go to (empty: the end of "
                                        "the Generate sequence)")
    end_action: PointerProperty(type=bpy.types.Action, name="Action", description="Action of the end pose")
    end_frame: IntProperty(name="Frame", default=1, description="Frame of the end pose in that action")
    frames: IntProperty(name="Frames", default=0, min=0, soft_max=600,
                        description="Frames between the playhead and the end pose (0: as the graph plays)")
    output: EnumProperty(name="Output", default='NLA', items=(
        ('NLA', "NLA Strip", "A new strip starting at the frame after the playhead (or the gap's start)"),
        ('APPEND', "New Action", "A new active action: the keys of the current action up to the playhead, "
                                 "then the generated frames (the original action is kept unchanged)"),
    ))
    use_preview_range: BoolProperty(name="Use Preview Range", default=True,
                                    description="Fill between the ends of the timeline's preview range "
                                                "(when it is on) instead of the frames below")
    gap_start: IntProperty(name="From", default=1, description="Frame before the gap")
    gap_end: IntProperty(name="To", default=31, description="Frame after the gap")
    fill_style: EnumProperty(name="Fill", default='AGREED', items=(
        ('AGREED', "Agreed", "The motion the best candidate fills agree on (closest to the missing frames on "
                             "average; where they disagree it stays near the straight blend)"),
        ('PLAYED', "One Take", "The best candidate as it was captured (every detail of one take; a guess "
                               "where the two poses say little)"),
    ), description="How a gap of exact length to a pose is filled")
    use_mirror: BoolProperty(name="Mirrored Motion", default=True,
                             description="Also fill from the mirror image of every take (left and right "
                                         "swapped: a walk to the left for a walk to the right; the source "
                                         "actions are not changed)")


def _armature(context):
    s = getattr(context.scene, "keypose", None)
    return s.armature if s is not None else None


def _run(op, work, message):
    """Run an operator's work; every failure becomes one reported line."""
    try:
        action, report = work()
    except Exception as exc:  # noqa: BLE001 - every failure becomes a report
        return operators._fail(op, exc)
    op.report({'INFO'}, message(action, report))
    for warning in report.get("warnings", []):
        op.report({'WARNING'}, warning)
    return {'FINISHED'}


class _MirrorFirst(operators.ModalProgress):
    """From the panel, a fill that searches the mirrored takes (Mirrored
    Motion) when they are not built yet builds them first in a worker thread,
    with progress in the status bar, the window still answering, and Esc to
    cancel (nothing changes); then it runs ``execute``.  Scripts, the CLI
    and background mode run ``execute`` directly, which builds them in place."""

    POLL_SECONDS = 0.05

    def invoke(self, context, event):
        scene = context.scene
        if bpy.app.background or context.window is None or not scene.keypose_continue.use_mirror:
            return self.execute(context)
        try:
            entry = pipeline.build_for_scene(scene, _armature(context))
            _check_writable(bpy.data.objects[entry.armature], entry)
        except Exception:  # noqa: BLE001 - execute runs the same and reports it
            return self.execute(context)
        self._progress = Progress()
        self._worker = entry.start_mirror(self._progress)
        if self._worker is None:
            self._entry = entry        # fetched just now: execute need not read the scene's keys again
            return self.execute(context)
        self._begin(context, self.POLL_SECONDS, "KeyPose: mirroring the takes for Continue and Fill (Esc: cancel)")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self.cancel(context)
            self.report({'INFO'}, "Cancelled while mirroring the takes; nothing changed")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if self._worker.is_alive():
            p = self._progress
            context.window_manager.progress_update(int(100 * p.fraction))
            self._status(context, f"KeyPose: mirroring the takes for Continue and Fill: {p.name or 'mirror'} "
                                  f"{100 * p.fraction:.0f}% (Esc: cancel)")
            return {'PASS_THROUGH'}
        self._end(context)
        return self.execute(context)

    def cancel(self, context):
        """Esc, or Blender ends the operator (file loaded, window closed)."""
        self._progress.cancel()
        self._end(context)

    def _fetched(self):
        """The entry invoke fetched right before calling execute, once (after
        the wait for the mirror the scene may have changed: execute fetches it)."""
        entry, self._entry = getattr(self, "_entry", None), None
        return entry


def _gap(scene):
    cs = scene.keypose_continue
    if cs.use_preview_range and scene.use_preview_range:
        return scene.frame_preview_start, scene.frame_preview_end
    return cs.gap_start, cs.gap_end


class KEYPOSE_OT_generate_from_playhead(_MirrorFirst, bpy.types.Operator):
    """Continue the armature's animation from the pose at the playhead to the chosen pose, through the motion graph"""
    bl_idname = "keypose.generate_from_playhead"
    bl_label = "From Playhead"
    bl_options = {'REGISTER', 'UNDO'}

    frames: IntProperty(name="Frames", default=-1, min=-1,
                        description="Frames after the playhead (-1: the panel's setting, 0: natural)")

    @classmethod
    def poll(cls, context):
        return operators._poll_armature(cls, context)

    def execute(self, context):
        scene = context.scene
        cs = scene.keypose_continue
        frames = cs.frames if self.frames < 0 else self.frames
        entry = self._fetched()
        return _run(self, lambda: continue_from_playhead(scene, _armature(context), frames=frames, mode=cs.output,
                                                         entry=entry),
                    lambda action, r: f"{action.name!r}: {r['frames']} frames from frame {r['start_frame']}, "
                                      f"{r['transitions']} transitions")


class KEYPOSE_OT_fill_gap(_MirrorFirst, bpy.types.Operator):
    """Fill the frames between two frames of the armature's animation with motion from the graph, exactly that many"""
    bl_idname = "keypose.fill_gap"
    bl_label = "Fill Gap"
    bl_options = {'REGISTER', 'UNDO'}

    start: IntProperty(name="From", default=-1, description="Frame before the gap (-1: the panel's setting)")
    end: IntProperty(name="To", default=-1, description="Frame after the gap (-1: the panel's setting)")

    @classmethod
    def poll(cls, context):
        return operators._poll_armature(cls, context)

    def execute(self, context):
        scene = context.scene
        a, b = _gap(scene)
        a = a if self.start < 0 else self.start
        b = b if self.end < 0 else self.end
        entry = self._fetched()
        return _run(self, lambda: fill_frames(scene, _armature(context), a, b, mode=scene.keypose_continue.output,
                                              entry=entry),
                    lambda action, r: f"{action.name!r}: frames {a + 1}..{b - 1} filled "
                                      f"({r['transitions']} transitions)")


class KEYPOSE_PT_continue(gui.Sidebar, bpy.types.Panel):
    bl_idname = "KEYPOSE_PT_continue"
    bl_label = "Continue and Fill"
    bl_parent_id = "KEYPOSE_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        cs = scene.keypose_continue
        layout.prop(cs, "output")
        layout.prop(cs, "use_mirror")
        box = layout.box()
        box.prop(cs, "end_kind", expand=True)
        if cs.end_kind == 'KEY_POSE':
            box.prop(cs, "end_key")
        else:
            box.prop(cs, "end_action")
            box.prop(cs, "end_frame")
        box.prop(cs, "frames")
        box.operator(KEYPOSE_OT_generate_from_playhead.bl_idname, icon='PLAY')
        box = layout.box()
        box.prop(cs, "use_preview_range")
        col = box.column(align=True)
        col.enabled = not (cs.use_preview_range and scene.use_preview_range)
        col.prop(cs, "gap_start")
        col.prop(cs, "gap_end")
        a, b = _gap(scene)
        box.label(text=f"Fills frames {a + 1}..{b - 1} ({max(b - a - 1, 0)} frames)")
        box.prop(cs, "fill_style", expand=True)
        box.operator(KEYPOSE_OT_fill_gap.bl_idname, icon='IPO_BEZIER')


classes = (KEYPOSE_PG_continue, KEYPOSE_OT_generate_from_playhead, KEYPOSE_OT_fill_gap, KEYPOSE_PT_continue)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.keypose_continue = PointerProperty(type=KEYPOSE_PG_continue)


def unregister():
    del bpy.types.Scene.keypose_continue
    _unregister()
