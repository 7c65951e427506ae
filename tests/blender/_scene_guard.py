"""Reliability helpers: small synthetic scenes and the "nothing lost" checksum.

``scene_checksum(compat)`` hashes every source action's keys (co, handles,
interpolation of every F-curve of every slot), the pose markers and the
timeline markers of every scene; actions the add-on generated (they carry
``keypose_report``) are left out, everything else counts as user data.
It builds on ``test_integration.source_checksum`` (imported, not copied).

``make_walker(...)`` builds a six-bone armature with periodic swinging
actions keyed in bulk (``keyframe_points.add`` + ``foreach_set``), laid out
as NLA strips one after another, and key-pose markers on the strips, so the
motion graph builds in well under a second.
"""
from __future__ import annotations

import hashlib
import math

import bpy
import numpy as np

from test_integration import source_checksum

from tests import builders

REPORT_PROP = "keypose_report"

# name, parent, head, tail
BONES = (
    ("Hips", None, (0.0, 0.0, 1.0), (0.0, 0.0, 1.15)),
    ("Spine", "Hips", (0.0, 0.0, 1.15), (0.0, 0.0, 1.6)),
    ("ThighL", "Hips", (0.12, 0.0, 1.0), (0.12, 0.0, 0.55)),
    ("ShinL", "ThighL", (0.12, 0.0, 0.55), (0.12, 0.0, 0.1)),
    ("ThighR", "Hips", (-0.12, 0.0, 1.0), (-0.12, 0.0, 0.55)),
    ("ShinR", "ThighR", (-0.12, 0.0, 0.55), (-0.12, 0.0, 0.1)),
)
BONE_NAMES = tuple(b[0] for b in BONES)


def is_generated(action) -> bool:
    return action is not None and REPORT_PROP in action.keys()


def source_actions():
    return [a for a in bpy.data.actions if not is_generated(a)]


def scene_checksum(compat) -> str:
    """Hash of all user data the add-on must never change (see module doc)."""
    h = hashlib.sha256()
    scenes = sorted(bpy.data.scenes, key=lambda s: s.name)
    h.update(source_checksum(compat, source_actions(), scenes[0]).encode())
    for scene in scenes[1:]:
        h.update(repr(sorted((m.name, m.frame) for m in scene.timeline_markers)).encode())
    return h.hexdigest()


def make_armature(name="Walker", scene=None):
    return builders.make_armature(name, BONES, scene=scene, select=True, connect="touching")


def _put(writer, path, index, group, frames, values):
    fc = writer.new(path, index, group)
    n = len(frames)
    fc.keyframe_points.add(n)
    fc.keyframe_points.foreach_set("co", np.column_stack([frames, values]).astype(np.float32).ravel())
    fc.update()
    return fc


def swing_angles(frames, period, phase=0.0, amplitude=0.7):
    t = np.arange(frames, dtype=np.float64)
    return amplitude * np.sin(2 * np.pi * t / period + phase)


def key_walk_action(obj, compat, name, frames=120, period=30.0, phase=0.0, speed=0.02, first_frame=1,
                    modes=None, values_hook=None):
    """A walking-like action on ``obj``'s bones: every frame keyed.
    ``modes`` maps bone -> rotation mode (default quaternion);
    ``values_hook(bone, channel, values)`` may edit the key values."""
    modes = modes or {}
    action, writer = compat.new_action_for(obj, name)
    f = first_frame + np.arange(frames, dtype=np.float64)
    ang = swing_angles(frames, period, phase)
    per_bone = {"Hips": 0.1 * ang, "Spine": -0.2 * ang, "ThighL": ang, "ShinL": 0.5 * np.abs(ang),
                "ThighR": -ang, "ShinR": 0.5 * np.abs(-ang)}
    for bone in BONE_NAMES:
        mode = modes.get(bone, 'QUATERNION')
        obj.pose.bones[bone].rotation_mode = mode
        path = f'pose.bones["{bone}"].'
        a = per_bone[bone]
        if mode == 'QUATERNION':
            chan = "rotation_quaternion"
            vals = np.stack([np.cos(a / 2), np.sin(a / 2), 0 * a, 0 * a], axis=1)
        elif mode == 'AXIS_ANGLE':
            chan = "rotation_axis_angle"
            vals = np.stack([a, np.ones_like(a), 0 * a, 0 * a], axis=1)
        else:
            chan = "rotation_euler"
            vals = np.stack([a, 0 * a, 0 * a], axis=1)
        if values_hook is not None:
            vals = values_hook(bone, chan, vals)
        for i in range(vals.shape[1]):
            _put(writer, path + chan, i, bone, f, vals[:, i])
        if bone == "Hips":
            loc = np.zeros((frames, 3))
            loc[:, 2] = speed * np.arange(frames)    # bone Y... along its local axis; travel
            if values_hook is not None:
                loc = values_hook(bone, "location", loc)
            for i in range(3):
                _put(writer, path + "location", i, bone, f, loc[:, i])
    return action, writer.slot


DEFAULT_MARKERS = (
    # (clip index, row, name)
    (0, 20, "punch"), (0, 50, "kick"), (0, 85, "guard"),
    (1, 25, "punch.001"), (1, 60, "kick.001"), (1, 95, "guard.001"),
)


def make_walker(compat, scene=None, *, clips=((120, 30.0, 0.0), (120, 40.0, 1.0)), markers=DEFAULT_MARKERS,
                gap=20, name="Walker", modes=None, values_hook=None, layout="NLA"):
    """Armature + actions ("Walk0", "Walk1", ...) + timeline markers.

    ``layout`` "NLA": one strip per action, one after another (``gap``
    frames between); "ACTIVE": only the first action, as the active action.
    Returns ``(obj, actions, strip_starts)``."""
    scene = scene or bpy.context.scene
    scene.render.fps = 30
    obj = make_armature(name, scene)
    actions, starts = [], []
    start = 1
    track = None
    for c, (frames, period, phase) in enumerate(clips):
        action, slot = key_walk_action(obj, compat, f"Walk{c}", frames=frames, period=period, phase=phase,
                                       modes=modes, values_hook=values_hook)
        actions.append(action)
        if layout == "ACTIVE":
            if c == 0:
                compat.assign_action(obj, action, slot)
                starts.append(1)
            else:
                action.use_fake_user = True
                starts.append(None)
            continue
        if track is None:
            obj.animation_data_create()
            track = obj.animation_data.nla_tracks.new()
            track.name = "Clips"
        compat.add_nla_strip(obj, action, start, track=track, slot=slot)
        starts.append(start)
        start += frames + gap
    for c, row, mname in markers or ():
        if starts[c] is None:
            continue
        scene.timeline_markers.new(mname, frame=int(starts[c] + row))
    settings = scene.keypose
    settings.armature = obj
    settings.actions.clear()
    return obj, actions, starts


def report_of(action):
    import json
    return json.loads(action[REPORT_PROP])


def motion_keys(action, compat):
    """(curve id, co) of every F-curve of a generated action, for comparing results."""
    out = {}
    for fc in compat.all_action_fcurves(action):
        n = len(fc.keyframe_points)
        buf = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", buf)
        out[(fc.data_path, fc.array_index)] = buf
    return out


def degrees(x):
    return math.radians(x)
