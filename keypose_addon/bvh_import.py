"""Several BVH files (or a folder) onto ONE armature, clips as NLA strips.

Two importers give the same armature and the same channels:

* 'KEYPOSE' (default, bvh_armature.py): the core's strict reader, one
  armature built the way Blender's importer builds it, every clip keyed in
  bulk.  Many times faster, and its cost does not grow with the scene.
* 'BLENDER': Blender's importer (``bpy.ops.import_anim.bvh``), one armature
  per file.  The first becomes the target; every further file's action is
  moved onto it when the bone names match (the actions address bones by
  name), and its armature object and data are removed.  For files the
  strict reader refuses.

A file whose bones differ stops the import with the differing names, and
everything this import made is removed again.  Clips are laid out one after another on one NLA track,
actions named after the files; optionally a key-pose JSON
(``{file name: [{"frame": 0-based BVH frame, "type": name}, ...]}``) becomes
timeline markers at strip start + BVH frame, named ``type``, ``type.001``...

Every clip plays at one rate, chosen on purpose (``bvh_rates.choose_rate``:
the scene's, the most common of the files, or one given; the scene's rate
changes only when asked or when it has no animation yet); a file at another
rate is resampled in the core before keying (or, with Blender's importer,
re-keyed), and its key-pose frames move to the nearest new frame.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace

import bpy
import numpy as np
from scipy.spatial.transform import Rotation

from . import bvh_armature, bvh_rates, compat, scene_read, scene_write
from .core.bvh import BVHError, check_same_skeleton, read_bvh, read_bvh_file
from .core.bvh_layout import bone_layout
from .core.database import forward_kinematics
from .core.read_ahead import ordered_map
from .core.resample import resample_clip, resample_row

TRACK_NAME = "BVH Clips"


@dataclass
class ImportResult:
    armature: object
    actions: list = field(default_factory=list)       # action names, in strip order
    strips: list = field(default_factory=list)        # (action name, frame_start, frame_end)
    markers: list = field(default_factory=list)       # marker names made
    scale: float = 1.0
    warnings: list = field(default_factory=list)
    importer: str = 'KEYPOSE'                          # which importer read the files
    fps: float = 0.0                                   # the scene rate every clip now plays at
    rate: str = ""                                     # why that rate, and what was resampled
    resampled: list = field(default_factory=list)      # core.resample.Resampled per resampled file
    # action name -> scene_channels.Keyed: the keys as written (the add-on's importer
    # only), for a build in the same run (the CLI's) to skip reading them back
    keyed: dict = field(default_factory=dict)


def bvh_paths(sources) -> list:
    """Expand a folder / file / list of either into sorted .bvh file paths."""
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    paths = []
    for src in sources:
        src = os.fspath(src)
        if os.path.isdir(src):
            found = sorted(os.path.join(src, f) for f in os.listdir(src) if f.lower().endswith(".bvh"))
            if not found:
                raise ValueError(f"No .bvh files in folder {src}")
            paths.extend(found)
        elif os.path.isfile(src):
            if not src.lower().endswith(".bvh"):
                raise ValueError(f"Not a .bvh file: {src}")
            paths.append(src)
        else:
            raise ValueError(f"No such file or folder: {src}")
    if not paths:
        raise ValueError("No BVH files given")
    return paths


def detect_scale(path) -> float:
    """0.01 for centimetre data, else 1.  The rest skeleton's extent decides:
    a human is 1-2 units tall in metres and 100-200 in centimetres."""
    found = _read_strict(path, 1.0)
    skel, clip = found.skeleton, found.clip
    rest = forward_kinematics(skel, np.tile([0.0, 0.0, 0.0, 1.0], (1, skel.n_joints, 1)))[0]
    first = forward_kinematics(skel, clip.rotations[:1], clip.translations[:1])[0]
    extent = max(np.ptp(rest, axis=0).max(), np.ptp(first, axis=0).max())
    return 0.01 if extent > 20.0 else 1.0


def _import_one(path, scale):
    before = set(bpy.data.objects)
    try:
        with compat.bvh_importer_fixed():
            result = bpy.ops.import_anim.bvh(filepath=path, global_scale=scale, frame_start=1,
                                             use_fps_scale=False, update_scene_fps=False,
                                             update_scene_duration=False, rotate_mode='NATIVE',
                                             axis_forward='-Z', axis_up='Y')
    except RuntimeError as exc:   # the importer's own traceback, as an operator error
        result = set()
        detail = str(exc).strip().splitlines()[-1:] or [""]
        print(f"KeyPose: BVH importer failed on {path}: {exc}")
        why = f": {detail[0][:200]}" if detail[0] else ""
    else:
        why = ""
    new = [o for o in bpy.data.objects if o not in before]
    arm = [o for o in new if o.type == 'ARMATURE']
    if 'FINISHED' not in result or len(arm) != 1:
        for o in new:
            _remove_object(o)
        raise ValueError(f"Blender's BVH importer could not read {os.path.basename(path)}{why}")
    return arm[0]


def _remove_object(obj):
    data = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    if data is not None and data.users == 0:
        if isinstance(data, bpy.types.Armature):
            bpy.data.armatures.remove(data)


def _bone_mismatch(reference, other):
    a, b = set(reference.data.bones.keys()), set(other.data.bones.keys())
    parts = []
    if a - b:
        parts.append("missing " + ", ".join(sorted(a - b)))
    if b - a:
        parts.append("extra " + ", ".join(sorted(b - a)))
    if not parts:
        def parent(obj, n):
            p = obj.data.bones[n].parent
            return p.name if p is not None else ""
        moved = [n for n in sorted(a) if parent(reference, n) != parent(other, n)]
        if moved:
            parts.append("different parent for " + ", ".join(moved))
    return "; ".join(parts)


def _rest_differs(reference, other, tol=1e-3):
    worst = 0.0
    for bone in reference.data.bones:
        m1 = np.array(bone.matrix_local)
        m2 = np.array(other.data.bones[bone.name].matrix_local)
        worst = max(worst, float(np.abs(m1 - m2).max()))
    return worst > tol, worst


def retarget_bvh_action(target, first_path, path, scale, name):
    """A new action on ``target`` playing BVH file ``path`` on the skeleton of
    ``first_path`` (the file ``target`` was imported from).

    Needed when the files' rest offsets differ: Blender's importer orients
    each armature's bones from that file's offsets, and pose channels are
    relative to those rest orientations, so moving the action as is would
    twist the bones.  The BVH-level channels (joint rotations; locations
    relative to the file's own offsets) are played on the first file's
    skeleton -- exactly what ``core.bvh.load_motion_set`` does -- and the
    resulting armature-space pose is converted to ``target``'s channels."""
    skel_first, _clip, _ = read_bvh(first_path, scale=scale)
    skel_b, clip, _ = read_bvh(path, scale=scale)
    order = [skel_b.names.index(n) for n in skel_first.names]
    pos, world_rot = forward_kinematics(skel_first, clip.rotations[:, order], clip.translations[:, order],
                                        return_rotations=True)
    m3 = skel_first.world_matrix[:3, :3]
    arm = scene_read.read_skeleton(target)
    bvh_index = {n: i for i, n in enumerate(skel_first.names)}
    bones = target.data.bones
    inv_obj = np.linalg.inv(np.array(target.matrix_world))
    n_frames, n_joints = pos.shape[0], arm.n_joints
    # armature-space pose matrices of the target's bones
    pose = np.zeros((n_frames, n_joints, 4, 4))
    pose[:, :, 3, 3] = 1.0
    for j, bone_name in enumerate(arm.names):
        b = bvh_index[bone_name]
        rest_arm = np.array(bones[bone_name].matrix_local)[:3, :3]
        # a BVH world rotation G (file axes) turns the bone's rest frame by M G M^-1
        pose[:, j, :3, :3] = np.einsum("ab,fbc,cd,de->fae", m3, world_rot[:, b], m3.T, rest_arm)
        pose[:, j, :3, 3] = pos[:, b]
    # world_matrix of skel_first is only the axis conversion: pos is armature space
    rest = Rotation.from_quat(arm.rest_rotations).as_matrix()
    rotations = np.empty((n_frames, n_joints, 4))
    translations = np.empty((n_frames, n_joints, 3))
    for j, p in enumerate(arm.parents):
        parent = pose[:, p] if p >= 0 else np.tile(np.eye(4), (n_frames, 1, 1))
        rel = np.linalg.solve(parent, pose[:, j])           # P_parent^-1 P_j
        local_rot = np.einsum("ba,fbc->fac", rest[j], rel[:, :3, :3])   # R(rest)^-1 ...
        local_loc = (rel[:, :3, 3] - arm.offsets[j]) @ rest[j]          # R(rest)^-1 (t - off)
        rotations[:, j] = Rotation.from_matrix(local_rot).as_quat()
        translations[:, j] = local_loc
    del inv_obj
    action, slot = scene_write.write_action(target, rotations, translations, arm.names, name=name, start_frame=1)
    return action, slot


def _unique_marker_name(existing: set, kind, used):
    """``kind``, ``kind.001``, ... : the next name not in ``existing`` (the
    scene's marker names, kept up to date by the caller: one scan of the
    markers per import, not one per marker)."""
    n = used.get(kind, -1)
    while True:
        n += 1
        name = kind if n == 0 else f"{kind}.{n:03d}"
        if name not in existing:
            used[kind] = n
            existing.add(name)
            return name


def read_keyposes(path) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            table = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ValueError(f"Cannot read key poses from {path}: {exc}") from None
    if not isinstance(table, dict):
        raise ValueError(f"{path}: expected {{file name: [{{frame, type}}, ...]}}")
    for fname, entries in table.items():
        if not isinstance(entries, list) or not all(isinstance(e, dict) and "frame" in e and "type" in e
                                                    for e in entries):
            raise ValueError(f"{path}: entries of {fname!r} must be a list of {{\"frame\", \"type\"}}")
    return table


def _import_files_blender(scene, paths, scale, made_objects, made_actions, progress, rates):
    """Blender's importer, one armature per file; later files' actions move
    onto the first armature (re-keyed when their rest offsets differ), and
    re-keyed at the scene rate when their own differs (``rates``)."""
    target = None
    layout = []  # (action, slot, path)
    for i, path in enumerate(paths):
        obj = _import_one(path, scale)
        made_objects.append(obj)
        action = obj.animation_data.action if obj.animation_data else None
        if action is None:
            raise ValueError(f"{os.path.basename(path)} has no motion")
        made_actions.append(action)
        stem = os.path.splitext(os.path.basename(path))[0]
        action.name = stem
        slot = compat.object_slot(obj, action)
        if target is None:
            target = obj
        else:
            problem = _bone_mismatch(target, obj)
            if problem:
                raise ValueError(f"{os.path.basename(path)}: bones differ from "
                                 f"{os.path.basename(paths[0])} ({problem}); import refused")
            differs, _worst = _rest_differs(target, obj)
            if differs:
                # offsets differ: re-key the motion for the target's rest pose
                ad_b = obj.animation_data
                ad_b.action = None
                made_actions.remove(action)
                bpy.data.actions.remove(action)
                action, slot = retarget_bvh_action(target, paths[0], path, scale, stem)
                made_actions.append(action)
                action.name = stem
        if path in rates.changes:
            old = action
            action, slot = bvh_rates.resample_action(target, old, rates, path, stem)
            if obj.animation_data and obj.animation_data.action == old:
                obj.animation_data.action = None
            made_actions.remove(old)
            bpy.data.actions.remove(old)
            made_actions.append(action)
            action.name = stem
        layout.append((action, slot, path))
        if progress:
            progress((i + 1) / len(paths))
    return target, layout


def _import_files_keypose(scene, paths, scale, made_objects, made_actions, progress, rates):
    """The add-on's own import (bvh_armature.py): one armature from the first
    file, every file's clip keyed on it in bulk, with the importer's channels.
    A file whose offsets differ plays on the first file's rest pose, as the
    Blender path's re-keying does."""
    first = _read_strict(paths[0], scale)
    layout = bone_layout(first)
    # the importer names the object after the file's display name
    target = bvh_armature.build_armature(bpy.context, bpy.path.display_name_from_filepath(paths[0]), layout)
    made_objects.append(target)
    rest = bvh_armature.rest_in_file_axes(target, layout.names)
    placed = []
    # the next files are parsed in a second process while Blender keys this
    # one (core/read_ahead.py); not in Blender's window, where a fork is unsafe
    files = ordered_map(_read_strict, paths[1:], (scale,), ahead=bool(bpy.app.background))
    try:
        for i, path in enumerate(paths):
            bvh = first if i == 0 else next(files)
            if i:
                _check_bones(first, bvh, path, paths[0])
            stem = os.path.splitext(os.path.basename(path))[0]
            if path in rates.changes:
                clip, done = resample_clip(bvh.clip, rates.fps)
                rates.changes[path] = done
                bvh = replace(bvh, clip=clip, frame_time=1.0 / rates.fps)
            action, slot, keyed = bvh_armature.key_clip(target, bvh, layout, rest, stem)
            made_actions.append(action)
            action.name = stem
            placed.append((action, slot, path, keyed))
            if progress:
                progress((i + 1) / len(paths))
    finally:
        files.close()
    return target, placed


def _check_bones(first, bvh, path, first_path):
    try:
        check_same_skeleton(first.skeleton, bvh.skeleton, os.path.basename(path))
    except ValueError as exc:
        detail = str(exc).split("(", 1)[-1].rstrip(")")
        raise ValueError(f"{os.path.basename(path)}: bones differ from "
                         f"{os.path.basename(first_path)} ({detail}); import refused") from None


def _read_strict(path, scale):
    """The core's strict reader; a file it refuses names the line and the way out."""
    try:
        return read_bvh_file(path, scale=scale, y_up=False)
    except BVHError as exc:
        raise BVHError(f"{exc} (Blender's importer may still read it: Importer: Blender, "
                       "or --importer blender)") from None


IMPORTERS = ('KEYPOSE', 'BLENDER')


def import_bvh(scene, sources, *, scale="AUTO", keyposes=None, name=None, progress=None,
               importer='KEYPOSE', fps='AUTO') -> ImportResult:
    """Import BVH files onto one armature (see the module docstring).

    ``scale``: 'AUTO' (centimetre data -> 0.01) or a number.  ``keyposes``:
    path of a key-pose JSON or None.  ``progress(fraction)`` optional.
    ``importer``: 'KEYPOSE' (the add-on's own, bvh_armature.py) or 'BLENDER'
    (Blender's BVH importer, one file at a time).
    ``fps``: the rate every clip is brought to (a file at another rate is
    resampled in the core: slerp for rotations, linear for translations):
    'SCENE' (the scene's rate, unchanged), 'FILES' (the most common rate of
    the files; a tie goes to the first file's; the scene takes it), a number
    (the scene takes it), or 'AUTO' (default): 'FILES' in a scene without
    animation, else 'SCENE'.  ``result.rate`` says which and why,
    ``result.resampled`` what was resampled.
    Raises ValueError with a user-facing message; on error nothing stays."""
    importer = str(importer).upper()
    if importer not in IMPORTERS:
        raise ValueError(f"importer must be one of {', '.join(IMPORTERS)}, not {importer!r}")
    if name is None and isinstance(sources, (str, os.PathLike, list, tuple)):
        single = [sources] if isinstance(sources, (str, os.PathLike)) else list(sources)
        if len(single) == 1 and os.path.isdir(single[0]):
            name = os.path.basename(os.path.normpath(os.fspath(single[0])))
    paths = bvh_paths(sources)
    table = read_keyposes(keyposes) if keyposes else None
    if importer == 'BLENDER':
        compat.ensure_bvh_io()
    if isinstance(scale, str):
        if scale.upper() != "AUTO":
            raise ValueError(f"scale must be 'AUTO' or a number, not {scale!r}")
        try:
            scale = detect_scale(paths[0])
        except ValueError as exc:
            raise ValueError(str(exc)) from None
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be positive, not {scale}")
    if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')

    made_objects, made_actions = [], []
    result = ImportResult(armature=None, scale=scale, importer=importer)
    scene_rate = (scene.render.fps, scene.render.fps_base)
    try:
        rates = bvh_rates.choose_rate(scene, paths, fps)
        run = _import_files_keypose if importer == 'KEYPOSE' else _import_files_blender
        target, layout = run(scene, paths, scale, made_objects, made_actions, progress, rates)
        if importer == 'KEYPOSE':
            keyed = [k for _a, _s, _p, k in layout]
            layout = [(a, s, p) for a, s, p, _k in layout]
        bvh_rates.report(result, rates, paths)

        starts = _lay_out(scene, target, layout, result)
        for obj in made_objects[1:]:
            _remove_object(obj)
        del made_objects[1:]
        if name:
            target.name = name
            target.data.name = name
        if importer == 'KEYPOSE':
            result.keyed = {a.name: k for (a, _s, _p), k in zip(layout, keyed)}
        if table is not None:
            _mark_key_poses(scene, table, layout, starts, result, rates)
        for o in scene.objects:
            if o is not None:
                o.select_set(o == target)
        bpy.context.view_layer.objects.active = target
        return result
    except Exception:
        scene.render.fps, scene.render.fps_base = scene_rate
        for obj in made_objects:
            if obj.name in bpy.data.objects:
                _remove_object(obj)
        for action in made_actions:
            if action.name in bpy.data.actions and action.users == 0:
                bpy.data.actions.remove(action)
        raise


def _lay_out(scene, target, layout, result) -> dict:
    """The clips one after another on one NLA track of the target; the scene
    range covers them.  Returns {file name: scene frame of its first frame}."""
    ad = target.animation_data or target.animation_data_create()
    ad.action = None
    track = ad.nla_tracks.new()
    track.name = TRACK_NAME
    start = 1
    starts = {}
    for action, slot, path in layout:
        strip = compat.add_nla_strip(target, action, start, track=track, name=action.name, slot=slot)
        starts[os.path.basename(path)] = int(round(strip.frame_start))
        result.strips.append((action.name, strip.frame_start, strip.frame_end))
        start = int(math.ceil(strip.frame_end)) + 1
    for action, _slot, _path in layout:
        action.use_fake_user = False
    scene.frame_start = 1
    scene.frame_end = max(int(math.ceil(result.strips[-1][2])), 1)
    result.armature = target
    result.actions = [a.name for a, _s, _p in layout]
    return starts


def _mark_key_poses(scene, table, layout, starts, result, rates):
    """Timeline markers for the key-pose table's entries of the imported files
    (frames of a resampled file move to its nearest new frame)."""
    unknown = sorted(set(table) - set(starts))
    if unknown:
        result.warnings.append(f"Key poses for files that were not imported: {', '.join(unknown)}")
    used: dict = {}
    existing = {m.name for m in scene.timeline_markers}
    for path in [p for _a, _s, p in layout]:
        fname = os.path.basename(path)
        done = rates.changes.get(path)
        for entry in table.get(fname, []):
            kind = str(entry["type"]).strip()
            mname = _unique_marker_name(existing, kind, used)
            frame = int(entry["frame"])
            if done is not None:
                frame = resample_row(frame, done.from_fps, done.to_fps, done.to_frames)
            scene.timeline_markers.new(mname, frame=starts[fname] + frame)
            result.markers.append(mname)
