"""Core ``Motion`` -> a NEW action on the armature (sources are never touched).

Keys are written in bulk: per F-curve one ``keyframe_points.add(n)``, one
``foreach_set('co')`` and one ``foreach_set('interpolation')`` -- about two
orders of magnitude faster than ``keyframe_insert`` per frame (see
tools/bench_blender.py).  Rotations are written in each bone's own rotation
mode (changing a bone's mode would change how the source actions play).
The channels keyed are the ones the source actions animate (scene_controls.py:
on a constrained rig its controls and custom properties, not the deform bones),
so the result plays the same whatever strip is under it.
"""
from __future__ import annotations

import json

import bpy
import numpy as np
from scipy.spatial.transform import Rotation

from . import compat, scene_controls
from .core.euler import continuous_euler
from .scene_read import REPLACED_PROP, REPORT_PROP, is_generated

TRACK_NAME = "KeyPose Results"
STASH_TRACK = "[Action Stash]"

_INTERP = None


def _interpolation_value(name: str) -> int:
    global _INTERP
    if _INTERP is None:
        _INTERP = [i.identifier for i in bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items]
    return _INTERP.index(name)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions (F, 4) lie in one hemisphere
    (no 360-degree spins when Blender interpolates between keys)."""
    q = np.array(q, dtype=np.float64)
    if len(q) < 2:
        return q
    dots = np.einsum("fi,fi->f", q[1:], q[:-1])
    signs = np.concatenate([[1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    return q * signs[:, None]


def bone_channels(mode: str, quats: np.ndarray):
    """(data path suffix, (F, n) values) of scipy quaternions in a Blender
    rotation mode."""
    if mode == 'QUATERNION':
        q = continuous_quaternions(quats)
        return "rotation_quaternion", q[:, [3, 0, 1, 2]]
    rot = Rotation.from_quat(quats)
    if mode == 'AXIS_ANGLE':
        rv = rot.as_rotvec()
        angle = np.linalg.norm(rv, axis=1)
        axis = np.where(angle[:, None] > 1e-12, rv / np.maximum(angle, 1e-12)[:, None], (0.0, 1.0, 0.0))
        return "rotation_axis_angle", np.column_stack([angle, axis])
    # the decomposition nearest the previous frame's: no half-turn flips near gimbal lock
    return "rotation_euler", continuous_euler(quats, mode)


def _key_curve(writer, data_path, index, group, co, values, interp):
    """One F-curve keyed in bulk.  ``co`` (n, 2) float32 holds the frames in
    column 0 and is reused for every curve of an action (column 1 is
    overwritten), ``interp`` is an (n,) int32 array: no per-curve allocations."""
    fc = writer.new(data_path, index, group)
    kp = fc.keyframe_points
    kp.add(len(co))
    co[:, 1] = values
    kp.foreach_set("co", co.ravel())
    kp.foreach_set("interpolation", interp)
    return fc


def write_action(obj, rotations, translations, names, *, name="KeyPose Result", start_frame=1,
                 interpolation='LINEAR', location_joints=None, rotation_joints=None, more=None, keep=None):
    """A new action for ``obj`` keying ``rotations`` (F, J, 4, xyzw) and
    ``translations`` (F, J, 3) of the joints ``names`` (bone names) from
    ``start_frame``.  ``location_joints`` / ``rotation_joints``: (J,) bool,
    which joints get location / rotation curves (default: all).  ``more(key)``
    adds further curves through ``key(data_path, index, group, values)``.
    ``keep`` (a dict): receives the bone curves' keyed values as Blender
    stores them, ``{(bone, channel): {index: (F,) float32}}`` (scene_channels.Keyed).
    Returns ``(action, slot)``; nothing is assigned."""
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    n = rotations.shape[0]
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = start_frame + np.arange(n, dtype=np.float64)
    interp = np.full(n, _interpolation_value(interpolation), dtype=np.int32)
    action, writer = compat.new_action_for(obj, name)
    pose = obj.pose.bones
    kept = []
    # Euler curves of all bones in one rotation mode in one pass
    modes = [pose[b].rotation_mode if b in pose else None for b in names]
    eulers = {}
    for mode in set(modes) - {None, 'QUATERNION', 'AXIS_ANGLE'}:
        cols = [j for j, m in enumerate(modes) if m == mode]
        eulers.update(zip(cols, np.moveaxis(continuous_euler(rotations[:, cols], mode), 1, 0)))
    for j, bone in enumerate(names):
        pb = pose.get(bone)
        if pb is None:
            continue
        base = f'pose.bones["{bpy.utils.escape_identifier(bone)}"].'
        if location_joints is None or location_joints[j]:
            for i in range(3):
                _key_curve(writer, base + "location", i, bone, co, translations[:, j, i], interp)
                if keep is not None:
                    kept.append(((bone, "location"), i, co[:, 1].copy()))
        if rotation_joints is not None and not rotation_joints[j]:
            continue
        if j in eulers:
            suffix, values = "rotation_euler", eulers[j]
        else:
            suffix, values = bone_channels(pb.rotation_mode, rotations[:, j])
        for i in range(values.shape[1]):
            _key_curve(writer, base + suffix, i, bone, co, values[:, i], interp)
            if keep is not None:
                kept.append(((bone, suffix), i, co[:, 1].copy()))
    if kept:
        # one (F, curves) block per action: a thousand takes' keys are a few
        # hundred large arrays, freed as a whole once read, not 138,000 small ones
        block = np.stack([values for _k, _i, values in kept], axis=1)
        for c, (key, i, _values) in enumerate(kept):
            keep.setdefault(key, {})[i] = block[:, c]
    if more is not None:
        more(lambda path, index, group, values: _key_curve(writer, path, index, group, co, values, interp))
    for fc in compat.action_fcurves(action, obj):
        fc.update()
    return action, writer.slot


def _stash(obj, action):
    """Keep a replaced active action alive the way Blender's Action editor
    does: a muted strip on an '[Action Stash]' track (only if it would
    otherwise have no user left)."""
    if action is None or action.use_fake_user or action.users > 1:
        return
    ad = obj.animation_data
    for track in ad.nla_tracks:
        if any(s.action == action for s in track.strips):
            return
    track = ad.nla_tracks.new()
    track.name = STASH_TRACK
    track.mute = True
    start = action.frame_range[0]
    strip = track.strips.new(action.name, int(start), action)
    if compat.SLOTTED_ACTIONS:
        compat._set_slot(strip, compat.object_slot(obj, action))


def keyed_masks(controls, names, root):
    """(location, rotation) (J,) bool of the database joints a result keys:
    the channels the sources key (the root always: the travel lives there);
    none on the evaluated path, where the controls carry everything."""
    if controls is None:
        return None, None
    if controls.bones:
        none = np.zeros(len(names), dtype=bool)
        return none, none
    loc = np.array([n in controls.location for n in names])
    rot = np.array([n in controls.rotation for n in names])
    loc[root] = rot[root] = True
    return loc, rot


def _control_curves(obj, controls, control_motion):
    """``more`` callback of ``write_action``: the keyed controls and scalar
    channels of ``control_motion`` (scene_controls.result_channels)."""
    def add(key):
        bones, scalars = scene_controls.result_channels(controls, control_motion)
        for bone, (quats, loc) in bones.items():
            base = f'pose.bones["{bpy.utils.escape_identifier(bone)}"].'
            if bone in controls.location and not obj.data.bones[bone].use_connect:
                for i in range(3):
                    key(base + "location", i, bone, loc[:, i])
            if bone in controls.rotation:
                suffix, values = bone_channels(obj.pose.bones[bone].rotation_mode, quats)
                for i in range(values.shape[1]):
                    key(base + suffix, i, bone, values[:, i])
        for s, (path, index) in enumerate(controls.scalars):
            key(path, index, "", scalars[:, s])
    return add


def write_result(scene, obj, motion, names, *, name="KeyPose Result", mode='ACTIVE', start_frame=None,
                 report=None, controls=None, control_motion=None, root=0):
    """Write a synthesised ``motion`` as a new action and assign it:
    ``mode='ACTIVE'`` (the armature's active action; a replaced source keeps
    a user and is remembered for marker mapping) or ``'NLA'`` (a new strip on
    the 'KeyPose Results' track at ``start_frame``, default the current
    frame).  The report is stored as JSON in the action's ``keypose_report``.
    ``controls`` (scene_controls.Controls) limits the keys to the channels the
    sources animate; ``control_motion`` is the synthesis of ``controls.db``."""
    if mode not in {'ACTIVE', 'NLA'}:
        raise ValueError(f"output mode must be 'ACTIVE' or 'NLA', not {mode!r}")
    if mode == 'ACTIVE' and obj.animation_data is not None and obj.animation_data.use_tweak_mode:
        # Blender locks the active action while a strip is tweaked: say so
        # before anything is written (no orphan result left behind)
        raise ValueError(f"{obj.name!r} is in NLA tweak mode: leave it (Tab in the NLA editor) to get the result "
                         "as the active action, or set Output to NLA Strip")
    start = int(scene.frame_current if start_frame is None else start_frame)
    loc, rot = keyed_masks(controls, names, root)
    more = _control_curves(obj, controls, control_motion) if control_motion is not None else None
    action, slot = write_action(obj, motion.rotations, motion.translations, names, name=name, start_frame=start,
                                location_joints=loc, rotation_joints=rot, more=more)
    action[REPORT_PROP] = json.dumps(report if report is not None else getattr(motion, "report", {}) or {})
    action.use_fake_user = True   # a result survives being unassigned
    ad = obj.animation_data or obj.animation_data_create()
    if mode == 'ACTIVE':
        previous = ad.action
        if previous is not None:
            replaced = previous.get(REPLACED_PROP, "") if is_generated(previous) else previous.name
            if replaced:
                action[REPLACED_PROP] = replaced
            if not is_generated(previous):
                _stash(obj, previous)
        compat.assign_action(obj, action, slot)
    else:
        track = None
        for t in ad.nla_tracks:
            if t.name == TRACK_NAME:
                end = action.frame_range[1]
                if all(s.frame_end < start or s.frame_start > end for s in t.strips):
                    track = t
                    break
        if track is None:
            track = ad.nla_tracks.new()
            track.name = TRACK_NAME
        strip = compat.add_nla_strip(obj, action, start, track=track, slot=slot)
        # a result strip plays only over its own frames
        strip.extrapolation = 'NOTHING'
    return action
