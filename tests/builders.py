"""Test builders shared by every tier and the tools: a BVH writer, an
armature builder, random motion and a random motion database.

Plain Python and numpy at import time, so the bpy-free core tests use it
too; ``make_armature`` imports bpy when it is called.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

ROOT_CHANNELS = "Xposition Yposition Zposition Zrotation Xrotation Yrotation"
JOINT_CHANNELS = "Zrotation Xrotation Yrotation"


def _number(v) -> str:
    return f"{v:g}"


def bvh_text(joints, rows, *, end_sites=None, frame_time="0.0333333", positions=False, number=_number) -> str:
    """A BVH file's text.

    ``joints``: ``(name, parent name or None, offset)`` in file order, the
    root first (6 channels, position then ZXY rotation; 3 rotation channels
    for the others, or 6 for every joint with ``positions``).  ``end_sites``:
    ``{leaf joint: offset}``.  ``rows``: one sequence of channel values per
    frame, written with ``number``."""
    end_sites = end_sites or {}
    children = {}
    for name, parent, _ in joints:
        children.setdefault(parent, []).append(name)
    offsets = {name: offset for name, _, offset in joints}
    out = ["HIERARCHY"]

    def emit(name, depth, root):
        pad = "  " * depth
        out.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}  OFFSET {' '.join(_number(v) for v in offsets[name])}")
        six = root or positions
        out.append(f"{pad}  CHANNELS {6 if six else 3} {ROOT_CHANNELS if six else JOINT_CHANNELS}")
        for child in children.get(name, []):
            emit(child, depth + 1, False)
        if name in end_sites:
            out.append(f"{pad}  End Site")
            out.append(f"{pad}  {{")
            out.append(f"{pad}    OFFSET {' '.join(_number(v) for v in end_sites[name])}")
            out.append(f"{pad}  }}")
        out.append(f"{pad}}}")

    emit(joints[0][0], 0, True)
    out += ["MOTION", f"Frames: {len(rows)}", f"Frame Time: {frame_time}"]
    out += [" ".join(number(v) for v in row) for row in rows]
    return "\n".join(out) + "\n"


def make_armature(name, bones, *, scene=None, select=False, connect=False):
    """A new armature object ``name`` linked to ``scene`` (default: the
    context's), made active.  ``bones``: ``(name, parent or None, head,
    tail[, roll[, connected]])``, parents first.  ``connect`` for bones that
    say nothing: False, True, or ``"touching"`` (connected where the
    parent's tail is the bone's head)."""
    import bpy   # here: the core tests import this module without Blender

    scene = scene or bpy.context.scene
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    if select:
        obj.select_set(True)
    bpy.ops.object.mode_set(mode='EDIT')
    for bone in bones:
        bname, parent, head, tail = bone[:4]
        eb = data.edit_bones.new(bname)
        eb.head, eb.tail = head, tail
        if len(bone) > 4:
            eb.roll = float(bone[4])
        if parent:
            eb.parent = data.edit_bones[parent]
            if len(bone) > 5:
                eb.use_connect = bool(bone[5])
            elif connect == "touching":
                eb.use_connect = tuple(data.edit_bones[parent].tail) == tuple(head)
            elif connect:
                eb.use_connect = True
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def random_motion(n_frames, n_joints, seed=0, *, rotation_step=0.08, translation_step=0.01):
    """(rotations (F, J, 4) xyzw, translations (F, J, 3)): smooth random
    walks, ``rotation_step`` radians and ``translation_step`` per frame."""
    rng = np.random.default_rng(seed)
    rv = np.cumsum(rng.normal(scale=rotation_step, size=(n_frames, n_joints, 3)), axis=0)
    rot = Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat().reshape(n_frames, n_joints, 4)
    trans = np.cumsum(rng.normal(scale=translation_step, size=(n_frames, n_joints, 3)), axis=0)
    return rot, trans


def clip_bvh_text(skeleton, clip, *, scale=1.0, end_sites=None) -> str:
    """A BVH file's text of a core clip on its skeleton (as ``core.bvh``
    reads it back): every joint with 6 channels (position, then ZXY
    rotation), lengths divided by ``scale`` (0.01: metres back to
    centimetres), the frame time ``1 / clip.fps``.  ``end_sites``:
    ``{joint index: (n, 3) offsets}`` in scaled units (``BVHFile.end_sites``;
    the first of each joint is written)."""
    names = list(skeleton.names)
    offsets = np.asarray(skeleton.offsets) / scale
    joints = [(n, names[p] if p >= 0 else None, offsets[j]) for j, (n, p) in enumerate(zip(names, skeleton.parents))]
    n_frames, n_joints = clip.rotations.shape[:2]
    pos = (np.asarray(clip.translations) + np.asarray(skeleton.offsets)) / scale
    euler = Rotation.from_quat(clip.rotations.reshape(-1, 4)).as_euler("ZXY", degrees=True)
    rows = np.concatenate([pos, euler.reshape(n_frames, n_joints, 3)], axis=2).reshape(n_frames, -1)
    sites = {names[j]: np.atleast_2d(v)[0] / scale for j, v in (end_sites or {}).items()}
    return bvh_text(joints, rows, end_sites=sites, frame_time=f"{1.0 / float(clip.fps):.10f}", positions=True,
                    number=lambda v: f"{v:.6f}")


def write_resampled_set(folder, db, fps_of_clip, keyposes_path="keyposes.json", *, scale=0.01):
    """Write ``db``'s clips as BVH files in ``folder``, clip ``c`` resampled to
    ``fps_of_clip(c)`` (slerp in time), with a key-pose JSON whose frames are
    each file's own.  Returns the JSON's path."""
    import json
    import pathlib

    from keypose_addon.core.resample import resample_clip, resample_row

    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    table = {}
    for c, clip in enumerate(db.clips):
        fps = float(fps_of_clip(c))
        out, _ = resample_clip(clip, fps)
        fname = f"{clip.name}.bvh"
        (folder / fname).write_text(clip_bvh_text(db.skeleton, out, scale=scale), encoding="utf-8")
        rows = [kp for kp in db.key_poses if kp.clip == c]
        table[fname] = [{"frame": int(resample_row(kp.row, clip.fps, fps, out.n_frames)), "type": kp.type}
                        for kp in rows]
    path = folder / keyposes_path
    path.write_text(json.dumps(table), encoding="utf-8")
    return path
