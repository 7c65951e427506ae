"""F-curves -> local channels of the bones, on the frames a clip is read at.

Reading is bulk: an F-curve keyed on every frame of its action (the usual
case for mocap) is read with one ``foreach_get``; anything else (sparse keys,
F-curve modifiers, the fractional action frames of a strip played slower or
faster, ``nla.Timing``) is sampled with ``fcurve.evaluate``.  Rotations in
every mode (quaternion, the six Euler orders, axis-angle) become scipy
quaternions.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from . import compat
from .core.euler import euler_quats

BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(location|rotation_quaternion|rotation_euler|'
                       r'rotation_axis_angle)$')
_CHANNELS = {"location": 3, "rotation_quaternion": 4, "rotation_euler": 3, "rotation_axis_angle": 4}
_DEFAULTS = {"location": (0.0, 0.0, 0.0), "rotation_quaternion": (1.0, 0.0, 0.0, 0.0),
             "rotation_euler": (0.0, 0.0, 0.0), "rotation_axis_angle": (0.0, 0.0, 1.0, 0.0)}


def unescape(name: str) -> str:
    return name.replace('\\"', '"').replace("\\\\", "\\")


def bone_curves(action, obj):
    """{(bone, channel): {index: fcurve}} for the action's curves on obj's bones."""
    bones = obj.pose.bones
    out: dict = {}
    for fc in compat.action_fcurves(action, obj):
        m = BONE_PATH.match(fc.data_path)
        if not m or fc.mute:
            continue
        bone = unescape(m.group(1))
        if bone in bones:
            out.setdefault((bone, m.group(2)), {})[fc.array_index] = fc
    return out


def action_rows(action):
    """(first_frame, n_frames): integer action frames covered by the action."""
    start, end = action.frame_range
    first = int(math.floor(start + 1e-6))
    last = int(math.ceil(end - 1e-6))
    return first, max(last - first + 1, 1)


_FRAMES: dict = {}      # (first, n) -> float32 frames first .. first+n-1, shared by every curve of a clip


def _whole_frames(first, n):
    key = (first, n)
    frames = _FRAMES.get(key)
    if frames is None:
        if len(_FRAMES) > 4096:
            _FRAMES.clear()
        frames = _FRAMES[key] = np.arange(first, first + n, dtype=np.float32)
    return frames


def sample(fc, first, n, at=None):
    """Values of one F-curve on frames first .. first+n-1, or on the action
    frames ``at`` (an (n,) array) when given."""
    if at is not None:
        evaluate = fc.evaluate
        return np.fromiter((evaluate(float(f)) for f in at), dtype=np.float64, count=len(at))
    count = len(fc.keyframe_points)
    if count == n and not len(fc.modifiers):
        co = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        if (co[0::2] == _whole_frames(first, n)).all():
            return co[1::2].astype(np.float64)
    evaluate = fc.evaluate
    return np.fromiter((evaluate(f) for f in range(first, first + n)), dtype=np.float64, count=n)


def _channel(curves, key, n, first, at, get=sample):
    size = _CHANNELS[key[1]]
    default = _DEFAULTS[key[1]]
    out = np.empty((n, size))
    by_index = curves.get(key, {})
    for i in range(size):
        fc = by_index.get(i)
        out[:, i] = default[i] if fc is None else get(fc, first, n, at)
    return out


@dataclass
class Keyed:
    """The keys an action was just written with (scene_write.write_action's
    ``keep``): ``curves`` {(bone, channel): {index: (n,) float32 values}} on
    frames ``first .. first + n - 1`` -- the very numbers Blender stores, so
    reading them gives what reading the F-curves back would give."""
    first: int
    n: int
    curves: dict = field(default_factory=dict)


def _kept(values, first, n, at):
    return values.astype(np.float64)


def _quaternion_rows(wxyz):
    q = wxyz[..., [1, 2, 3, 0]]
    bad = np.linalg.norm(q, axis=-1) < 1e-12
    q[bad] = (0.0, 0.0, 0.0, 1.0)
    return q


def _axis_angle_quats(aa):
    axis = aa[..., 1:]
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = np.where(norm > 1e-12, axis / np.maximum(norm, 1e-12), 0.0)
    rotvec = axis * aa[..., :1]
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(rotvec.shape[:-1] + (4,))


_ROTATION_PATH = {'QUATERNION': "rotation_quaternion", 'AXIS_ANGLE': "rotation_axis_angle"}


def read_action(action, obj, names, timing=None, keyed=None):
    """Rotations (F, J, 4), translations (F, J, 3), first_frame of one action:
    its own frames, or the rows of ``timing`` (``nla.Timing``: the action
    frames a strip plays on the scene's frames).  ``keyed`` (``Keyed``): the
    keys the action was written with in this process, read instead of its
    F-curves when they cover exactly the frames to read (after an import,
    the build need not fetch 138,000 curves back from Blender).

    The channels are sampled curve by curve, then converted to quaternions
    for all bones of one rotation mode at once (one scipy call per mode, not
    per bone: at a thousand takes the per-call cost was most of the read)."""
    if timing is None or timing.plain:
        first, n = action_rows(action) if timing is None else (int(timing.start), timing.rows)
        at = None
    else:
        at = timing.action_frames()
        first, n = int(round(timing.start)), timing.rows
    if keyed is not None and at is None and (keyed.first, keyed.n) == (first, n):
        curves, get = keyed.curves, _kept
    else:
        curves, get = bone_curves(action, obj), sample
    pose = obj.pose.bones
    bones = obj.data.bones
    rotations = np.empty((n, len(names), 4))
    translations = np.zeros((n, len(names), 3))
    by_mode: dict = {}
    for j, name in enumerate(names):
        mode = pose[name].rotation_mode
        path = _ROTATION_PATH.get(mode, "rotation_euler")
        by_mode.setdefault(mode, []).append((j, _channel(curves, (name, path), n, first, at, get)))
        # Blender ignores the location of a connected bone
        if not bones[name].use_connect and (name, "location") in curves:
            translations[:, j] = _channel(curves, (name, "location"), n, first, at, get)
    for mode, columns in by_mode.items():
        cols = [j for j, _v in columns]
        values = np.stack([v for _j, v in columns], axis=1)      # (F, k, channels)
        if mode == 'QUATERNION':
            rotations[:, cols] = _quaternion_rows(values)
        elif mode == 'AXIS_ANGLE':
            rotations[:, cols] = _axis_angle_quats(values)
        else:
            # Euler angles stored as (x, y, z); Blender's 'XYZ' applies X, then Y,
            # then Z about fixed axes (scipy's extrinsic 'xyz', which euler_quats matches)
            rotations[:, cols] = euler_quats(values, mode)
    if not (np.isfinite(rotations).all() and np.isfinite(translations).all()):
        _raise_not_finite(action, names, rotations, translations, first)
    return rotations, translations, first


def _raise_not_finite(action, names, rotations, translations, first):
    """The first bone (in ``names`` order, rotation before location) with a
    value that is not a finite number, as the user-facing error."""
    for j, name in enumerate(names):
        for what, values in (("rotation", rotations[:, j]), ("location", translations[:, j])):
            bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
            if len(bad):
                raise ValueError(f"Action {action.name!r}: bone {name!r} has {what} values that are not "
                                 f"finite numbers (NaN or infinite) at frame {first + int(bad[0])}"
                                 f"{f' and {len(bad) - 1} more' if len(bad) > 1 else ''}; "
                                 f"fix those keys or exclude the action")
