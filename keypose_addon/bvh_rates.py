"""The frame rate of a BVH import: which rate, and every clip brought to it.

A scene plays every action at its one rate, so clips captured at another
rate would play too fast or too slow.  ``choose_rate`` picks the rate on
purpose (the scene's, the most common of the files, or one given) and
changes the scene's only when asked or when the scene has no animation yet;
the importers then resample every other file in the core
(``core.resample``: slerp for rotations, linear for translations) -- the
add-on's importer before keying, Blender's importer by re-keying its action
(``resample_action``).  ``report`` says what was done.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import compat, scene_read, scene_write
from .core.bvh import BVHError, read_frame_rate
from .core.resample import Resampled, common_rate, nominal_fps, resample_arrays, same_rate


def _set_scene_fps(scene, fps):
    """Set the scene rate as the importer's update_scene_fps sets it (a whole
    ``fps`` and the ``fps_base`` that makes the exact rate)."""
    fps = float(fps)
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / fps


@dataclass
class Rates:
    """The rate every clip is brought to and the files whose rate differs
    (path -> their rate until imported, then the ``Resampled`` record)."""
    fps: float
    why: str
    source: dict
    changes: dict


RATE_CHOICES = ('AUTO', 'SCENE', 'FILES')


def _scene_is_empty(scene) -> bool:
    """No animated object: a new scene, whose rate nobody chose."""
    return not any(o.animation_data is not None and (o.animation_data.action is not None
                                                     or len(o.animation_data.nla_tracks))
                   for o in scene.objects)


def choose_rate(scene, paths, fps) -> Rates:
    """The rate of the import (see ``import_bvh``); sets the scene's when chosen."""
    source = {}
    for p in paths:
        try:
            source[p] = nominal_fps(read_frame_rate(p))
        except BVHError:        # unreadable header: the importer says why, in its own words
            source[p] = None
    known = [r for r in source.values() if r is not None]
    files = common_rate(known) if known else nominal_fps(compat.scene_fps(scene))
    choice = fps.upper() if isinstance(fps, str) else None
    if choice is not None and choice not in RATE_CHOICES:
        raise ValueError(f"fps must be one of {', '.join(RATE_CHOICES)} or a number, not {fps!r}")
    if choice == 'AUTO':
        choice = 'FILES' if _scene_is_empty(scene) else 'SCENE'
        empty = choice == 'FILES'
    else:
        empty = False
    if choice == 'SCENE':
        rate, why = nominal_fps(compat.scene_fps(scene)), "the scene's rate, unchanged"
    elif choice == 'FILES':
        rate = files
        why = "the most common rate of the files" + (", taken by a scene without animation" if empty else "")
    else:
        rate = float(fps)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"fps must be a positive number, not {fps!r}")
        why = "as asked"
    old = compat.scene_fps(scene)
    if choice != 'SCENE' and not same_rate(old, rate):
        _set_scene_fps(scene, rate)
        why += f"; the scene was at {old:g} fps"
    changes = {p: r for p, r in source.items() if r is not None and not same_rate(r, rate)}
    return Rates(rate, why, source, changes)


def resample_action(obj, action, rates, path, name):
    """A new action on ``obj``: ``action``'s channels re-timed from the file's
    rate to the scene's (slerp / linear, in the core)."""
    names = [b.name for b in obj.data.bones]
    rotations, translations, _first = scene_read.read_action(action, obj, names)
    rot, trans = resample_arrays(rotations, translations, rates.changes[path], rates.fps)
    curves = scene_read.bone_curves(action, obj)
    has_loc = np.array([(n, "location") in curves for n in names])
    has_rot = np.array([any((n, k) in curves for k in ("rotation_euler", "rotation_quaternion",
                                                        "rotation_axis_angle")) for n in names])
    rates.changes[path] = Resampled(name, rates.changes[path], rates.fps, len(rotations), len(rot))
    return scene_write.write_action(obj, rot, trans, names, name=name, start_frame=1, location_joints=has_loc,
                                    rotation_joints=has_rot)


def report(result, rates, paths):
    """The import result's rate, its reason and the resampled files."""
    result.fps = rates.fps
    result.resampled = [rates.changes[p] for p in paths if p in rates.changes]
    text = f"{rates.fps:g} fps ({rates.why})"
    if result.resampled:
        shown = "; ".join(r.describe() for r in result.resampled[:5])
        more = f"; and {len(result.resampled) - 5} more" if len(result.resampled) > 5 else ""
        text += f"; resampled {len(result.resampled)} of {len(paths)} files: {shown}{more}"
    else:
        text += "; no file resampled"
    result.rate = text
