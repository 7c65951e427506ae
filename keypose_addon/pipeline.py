"""Build and generate for a scene: the one code path of the operators, the
panel and the CLI.

``build_for_scene`` reads the armature's included actions and markers and
builds (or fetches from ``cache``) the motion graph and the latent map;
``generate_for_scene`` resolves the requested key poses, searches,
synthesises and writes the result as a new action with its report.  Key
poses are named by marker label, by type (its first key pose) or by index
(``resolve_key``, over ``MotionDatabase.key_pose_index``).  ``scene_frame``
says where a clip row plays on the armature (``SceneData.scene_frame``: its
timing, then ``nla.scene_frame``).
"""
from __future__ import annotations

import json
import time

import bpy
import numpy as np

from . import cache, placement_scene, scene_controls, scene_read, scene_write
from .core import timebase
from .core.placement_search import placed_motion
from .core.search import plan_sequence
from .core.synthesis import synthesize

MAX_SEGMENT_S = 20000 / 30.0   # the longest segment generated at once: 11 minutes (20,000 frames at 30 fps)


def build_for_scene(scene, obj=None, *, progress=None, force=False, keyed=None):
    """Sync the action list if needed and build (or fetch) the graph
    (``keyed``: the import's keys, see ``scene_read.read_clips_steps``)."""
    settings, obj = _source(scene, obj)
    return cache.build(scene, obj, settings, progress=progress, force=force, keyed=keyed)


def build_for_scene_steps(scene, obj=None, *, progress=None, force=False):
    """``build_for_scene`` as main-thread steps with the graph and map built
    in a worker thread (``cache.build_steps``; ``progress`` must not touch
    bpy: it is called from that thread too).  A generator: yields fractions
    (None while waiting for the thread), returns the entry."""
    settings, obj = _source(scene, obj)
    return (yield from cache.build_steps(scene, obj, settings, progress=progress, force=force, threaded=True))


def _source(scene, obj):
    settings = scene.keypose
    obj = obj or settings.armature
    if obj is None:
        raise ValueError("Choose an armature first (KeyPose panel > Armature)")
    if settings.armature != obj:
        settings.armature = obj
    if not len(settings.actions):
        scene_read.sync_actions(settings, obj)
    return settings, obj


def resolve_key(entry, key) -> int:
    """Key-pose index of a marker label, or of the first key pose of a type."""
    db = entry.db
    if not db.key_poses:
        raise ValueError(cache.NO_KEY_POSES)
    if isinstance(key, int):
        try:
            return db.key_pose_index(key)
        except IndexError:
            raise ValueError(f"Key pose index {key} is out of range (0..{len(db.key_poses) - 1})") from None
    text = str(key).strip()
    try:
        return db.key_pose_index(text)
    except KeyError:
        types = ", ".join(db.types)
        raise ValueError(f"Unknown key pose {text!r}: not a marker name nor a type (types: {types})") from None


def result_name(entry, keys) -> str:
    """Name of the generated action: the key poses it goes through."""
    labels = [entry.db.key_poses[resolve_key(entry, k)].label for k in keys]
    return "KP " + " > ".join(labels)


def scene_frame(entry, clip, row) -> float:
    """Scene frame at which row ``row`` of clip ``clip`` plays on the
    armature (through its NLA strip; the action frame when it is the active
    action or not placed at all)."""
    return entry.data.scene_frame(bpy.data.objects.get(entry.armature), clip, row)


def generate(entry, keys, *, frames=None, avoid_unspecified=True, blend=None, transition_cost=None,
             foot_lock=True, blend_mode=None, placement=None):
    """Search and synthesise the motion through ``keys`` (marker labels,
    types or indices; at least two).  Returns ``(motion, paths, timings)``;
    raises ValueError (core PathError included) with the user-facing reason.
    ``placement``: core.placement.Placement (start, end targets; the report gains ``placement``)."""
    indices = [resolve_key(entry, k) for k in keys]
    if len(indices) < 2:
        raise ValueError("Pick at least two key poses (a start and an end)")
    # The timed search and the output grow with the frame count: refuse a
    # request that no animator means (a typo of a few zeros) before allocating.
    most = timebase.frames(MAX_SEGMENT_S, timebase.database_fps(entry.db))
    for n in ([] if frames is None else np.atleast_1d(frames)):
        if n and int(n) > most:
            raise ValueError(f"{int(n)} frames for one segment is more than the {most} "
                             f"this add-on generates at once; split the request into a sequence")
    timings = {}
    if placement is not None:
        paths, motion = placed_motion(entry.db, entry.graph, indices, placement, frames=frames,
                                      avoid_unspecified=avoid_unspecified, transition_cost=transition_cost,
                                      blend=blend, blend_mode=blend_mode, foot_lock=foot_lock, timings=timings)
        entry.last_paths, entry.last_motion = paths, motion
        return motion, paths, timings
    t = time.perf_counter()
    paths = plan_sequence(entry.graph, entry.db, indices, avoid_unspecified=avoid_unspecified, frames=frames,
                          transition_cost=transition_cost)
    timings["search"] = time.perf_counter() - t
    t = time.perf_counter()
    motion = synthesize(entry.db, entry.graph, paths, blend=blend, blend_mode=blend_mode, foot_lock=foot_lock)
    timings["synthesis"] = time.perf_counter() - t
    entry.last_paths = paths
    entry.last_motion = motion
    return motion, paths, timings


def generate_for_scene(scene, keys, *, obj=None, frames=None, avoid_unspecified=None, blend=None, mode=None,
                       start_frame=None, progress=None, name=None, transition_cost=None, foot_lock=None,
                       blend_mode=None, start_at=None, end_target=None):
    """Build if needed, search, synthesise and write the result action.
    ``start_at`` ('source' / 'here') and ``end_target`` (core.placement.Target)
    override the panel's placement.  Returns ``(action, report, entry)``."""
    settings = scene.keypose
    entry = build_for_scene(scene, obj, progress=progress)
    obj = bpy.data.objects[entry.armature]
    avoid = settings.avoid_unspecified if avoid_unspecified is None else bool(avoid_unspecified)
    if blend is None:
        blend = settings.blend_frames or None
    cost = settings.transition_cost if transition_cost is None else float(transition_cost)
    lock = settings.foot_lock if foot_lock is None else bool(foot_lock)
    mixing = (settings.blend_mode if blend_mode is None else str(blend_mode)).lower()
    indices = [resolve_key(entry, k) for k in keys]
    placement = placement_scene.placement_for(
        scene, entry.db, indices, start_at=start_at, end_target=end_target,
        item_targets=[it.marker for it in settings.sequence] == [str(k) for k in keys]) if len(indices) >= 2 else None
    motion, paths, timings = generate(entry, keys, frames=frames, avoid_unspecified=avoid, blend=blend,
                                      transition_cost=cost, foot_lock=lock, blend_mode=mixing, placement=placement)
    report = dict(motion.report)
    report["transition_cost"] = cost
    report["transition_cost_s"] = round(cost / motion.fps, 4)
    report["reading"] = entry.data.reading
    t = time.perf_counter()
    controls = entry.data.controls
    control_motion = None
    if controls is not None and controls.db is not None:
        # a transition between takes that switch the rig differently (IK/FK) cannot be
        # reproduced by blending its channels: the user is told before anything is written
        report["rig_warning"] = scene_controls.switch_warning(scene_controls.blended_switches(controls, paths))
        if not report["rig_warning"]:
            del report["rig_warning"]
        # the keyed controls and custom properties, blended along the same paths
        control_motion = synthesize(controls.db, entry.graph, paths, blend=blend, blend_mode=mixing,
                                    foot_lock=lock)
    action = scene_write.write_result(scene, obj, motion, entry.db.skeleton.names,
                                      name=name or result_name(entry, keys),
                                      mode=mode or settings.output_mode, start_frame=start_frame,
                                      report=report, controls=controls, control_motion=control_motion,
                                      root=entry.db.root)
    timings["write"] = time.perf_counter() - t
    report["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
    report["action"] = action.name
    report["start_frame"] = int(action.frame_range[0])
    action[scene_read.REPORT_PROP] = json.dumps(report)
    settings.last_report = json.dumps(report)
    return action, report, entry


def sequence_keys(settings):
    """(marker names, frames per segment or None) of the panel's sequence."""
    keys = [item.marker for item in settings.sequence if item.marker]
    frames = [item.frames or None for item in list(settings.sequence)[1:]]
    if all(f is None for f in frames):
        frames = None
    return keys, frames
