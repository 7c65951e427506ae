"""The fingerprint of a scene's inputs to the graph: a hash of everything
``scene_read.read_scene`` and the build depend on, so the cache knows when a
built graph still matches the scene (and a result written, or a strip
tweaked, does not count as a change)."""
from __future__ import annotations

import hashlib

import numpy as np

from . import compat, scene_evaluate
from .core.progress import drain
from .scene_read import REPLACED_PROP, included_actions, is_generated


def scene_fingerprint(scene, obj, settings, actions=None, extra=()) -> str:
    """Hash of everything ``read_scene`` and the graph depend on: included
    actions' keys, rotation modes, rest pose, object transform, NLA layout,
    markers, and the graph settings in ``extra``."""
    return drain(scene_fingerprint_steps(scene, obj, settings, actions=actions, extra=extra))


def scene_fingerprint_steps(scene, obj, settings, actions=None, extra=()):
    """``scene_fingerprint`` in steps: yields fractions after every action,
    returns the hash."""
    h = hashlib.sha1()

    def put(*items):
        for it in items:
            h.update(repr(it).encode())

    if actions is None:
        actions = included_actions(settings, obj)
    put(scene_evaluate.placement_key(obj), scene_evaluate.rig_key(obj), compat.scene_fps(scene), tuple(extra))
    for bone in obj.data.bones:
        put(bone.name, bone.parent.name if bone.parent else "", bone.use_connect,
            tuple(map(tuple, bone.matrix_local)), obj.pose.bones[bone.name].rotation_mode)
    for i, action in enumerate(actions):
        put(action.name, tuple(action.frame_range))
        for fc in compat.action_fcurves(action, obj):
            n = len(fc.keyframe_points)
            co = np.empty(2 * n, dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            put(fc.data_path, fc.array_index, fc.mute, len(fc.modifiers), n)
            h.update(co.tobytes())
        put(sorted((m.name, m.frame) for m in action.pose_markers))
        yield 0.9 * (i + 1) / len(actions)
    put(sorted((m.name, m.frame) for m in scene.timeline_markers))
    ad = obj.animation_data
    if ad is not None:
        # results are not inputs: writing one must not invalidate the graph;
        # tweaking a strip is not either (its action still plays through it)
        active = None if getattr(ad, "use_tweak_mode", False) else ad.action
        if active is not None and is_generated(active):
            put(active.get(REPLACED_PROP, ""))   # the source it replaced, as if still active
        else:
            put(active.name if active else "")
        for track in ad.nla_tracks:
            strips = [s for s in track.strips if not is_generated(s.action)]
            if strips:
                put(track.name, track.mute)
            for s in strips:
                put(s.action.name if s.action else "", s.frame_start, s.frame_end, s.action_frame_start,
                    s.action_frame_end, s.scale, s.repeat, s.use_reverse, s.mute)
    return h.hexdigest()
