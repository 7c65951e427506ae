"""NLA frame mapping, both ways: which action frame a strip plays at a scene
frame, and at which scene frame an action frame of a source plays.

Blender's mapping of an action strip: it starts at ``frame_start``, plays
``action_frame_start .. action_frame_end`` scaled by ``scale``, ``repeat``
times, backwards when ``use_reverse``.  Muted strips and strips on muted
tracks play nothing.  In NLA tweak mode ``animation_data.action`` is the
tweaked strip's action, played through that strip's timing, so it is not
taken as a plain active action.
"""
from __future__ import annotations

import math


def strip_action_frame(strip, frame):
    """Action frame an NLA action strip plays at scene ``frame`` (strip start,
    scale, repeat, reverse), or None outside the strip."""
    if frame < strip.frame_start - 1e-6 or frame > strip.frame_end + 1e-6:
        return None
    a0, a1 = strip.action_frame_start, strip.action_frame_end
    length = a1 - a0
    scale = abs(strip.scale) or 1.0
    local = (frame - strip.frame_start) / scale
    if length <= 0:
        r = 0.0
    elif frame >= strip.frame_end - 1e-6:
        r = length
    else:
        r = math.fmod(local, length)
    return a1 - r if strip.use_reverse else a0 + r


def strip_scene_frame(strip, action_frame) -> float:
    """Scene frame at which ``strip`` first plays ``action_frame`` (the first
    repetition; the inverse of ``strip_action_frame`` there)."""
    scale = abs(strip.scale) or 1.0
    if strip.use_reverse:
        return strip.frame_start + (strip.action_frame_end - action_frame) * scale
    return strip.frame_start + (action_frame - strip.action_frame_start) * scale


def playing_strips(animation_data, *, top_first: bool = False, muted: bool = False):
    """The action strips that play: unmuted, on unmuted tracks, with an
    action; bottom track first, or with ``top_first`` the track that wins.
    With ``muted`` the muted ones instead (a source the user muted to see a
    result over it is still a source: its markers still mean its frames)."""
    if animation_data is None:
        return
    tracks = list(animation_data.nla_tracks)
    for track in (reversed(tracks) if top_first else tracks):
        for strip in track.strips:
            if strip.action is None or getattr(strip, "type", 'CLIP') != 'CLIP':
                continue
            if (getattr(track, "mute", False) or strip.mute) == muted:
                yield strip


def active_action(animation_data):
    """The action played outside the NLA (None in tweak mode, where
    ``animation_data.action`` plays through the tweaked strip)."""
    if animation_data is None or getattr(animation_data, "use_tweak_mode", False):
        return None
    return animation_data.action


def scene_frame(obj, action_name: str, action_frame: float) -> float:
    """Scene frame at which ``action_frame`` of the action ``action_name``
    plays on ``obj``: the action frame itself when it is the active action or
    not placed at all, else through the first strip that plays it."""
    ad = obj.animation_data if obj is not None else None
    active = active_action(ad)
    if active is not None and active.name == action_name:
        return float(action_frame)
    for muted in (False, True):
        for strip in playing_strips(ad, muted=muted):
            if strip.action.name == action_name:
                return float(strip_scene_frame(strip, action_frame))
    return float(action_frame)
