"""NLA frame mapping, both ways: which action frame a strip plays at a scene
frame, and at which scene frame an action frame of a source plays.

Blender's mapping of an action strip: it starts at ``frame_start``, plays
``action_frame_start .. action_frame_end`` scaled by ``scale``, ``repeat``
times, backwards when ``use_reverse``.  Muted strips and strips on muted
tracks play nothing.  In NLA tweak mode ``animation_data.action`` is the
tweaked strip's action, played through that strip's timing, so it is not
taken as a plain active action.

A source is read on the frames the scene plays it (``clip_timing``): the
strip that places an action (the one ``scene_frame`` maps through) plays it
``scale`` times slower, backwards when reversed; its rows are then one
repetition of that strip frame by frame (the fractional action frames it
plays), so a clip, its markers and a result all keep the timeline's timing.
One repetition, not all: the jump from the last frame back to the first is
no motion of the capture (the graph finds its own way round a loop).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Timing:
    """Row ``r`` of a clip plays action frame ``start + step * r``."""
    start: float
    step: float = 1.0          # action frames per row: 1 / strip scale, negative when reversed
    rows: int = 1
    strip: str = ""            # the strip whose timing it is ("" : the action's own frames)

    @property
    def plain(self) -> bool:
        """The action's own whole frames."""
        return self.step == 1.0 and float(self.start).is_integer()

    def action_frame(self, row) -> float:
        return float(self.start + self.step * row)

    def action_frames(self) -> np.ndarray:
        return self.start + self.step * np.arange(self.rows, dtype=np.float64)

    def row(self, action_frame) -> float:
        return (action_frame - self.start) / self.step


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


class StripIndex:
    """``playing_strips(ad, top_first=True, muted=...)`` for many scene frames:
    the strips and their frame ranges are read once, and ``at(frame, muted)``
    gives the strips that may play at ``frame`` (the ones whose range holds it,
    with the tolerance of ``strip_action_frame``), in the same order.  Mapping
    each of 1,851 markers through all of 1,049 strips was the read's largest
    cost at an hour of capture."""

    def __init__(self, animation_data):
        self._groups = {}
        for muted in (False, True):
            strips = list(playing_strips(animation_data, top_first=True, muted=muted))
            starts = np.array([s.frame_start for s in strips], dtype=np.float64)
            ends = np.array([s.frame_end for s in strips], dtype=np.float64)
            self._groups[muted] = (strips, starts, ends)

    def at(self, frame, muted=False):
        strips, starts, ends = self._groups[muted]
        hit = np.flatnonzero((frame >= starts - 1e-6) & (frame <= ends + 1e-6))
        return [strips[i] for i in hit]


def active_action(animation_data):
    """The action played outside the NLA (None in tweak mode, where
    ``animation_data.action`` plays through the tweaked strip)."""
    if animation_data is None or getattr(animation_data, "use_tweak_mode", False):
        return None
    return animation_data.action


def placing_strip(obj, action_name: str):
    """The strip through which the action ``action_name`` plays on ``obj``
    (the first that plays it, unmuted before muted), None when it is the
    active action or not placed at all."""
    ad = obj.animation_data if obj is not None else None
    active = active_action(ad)
    if active is not None and active.name == action_name:
        return None
    for muted in (False, True):
        for strip in playing_strips(ad, muted=muted):
            if strip.action.name == action_name:
                return strip
    return None


def scene_frame(obj, action_name: str, action_frame: float) -> float:
    """Scene frame at which ``action_frame`` of the action ``action_name``
    plays on ``obj``: the action frame itself when it is the active action or
    not placed at all, else through the first strip that plays it."""
    strip = placing_strip(obj, action_name)
    return float(action_frame) if strip is None else float(strip_scene_frame(strip, action_frame))


def placing_strips(obj) -> dict:
    """``{action name: placing_strip}`` of every action the NLA places, in
    one pass over the strips (``placing_strip`` per action would be quadratic
    in a library of a thousand takes)."""
    ad = obj.animation_data if obj is not None else None
    active = active_action(ad)
    out: dict = {}
    for muted in (False, True):
        for strip in playing_strips(ad, muted=muted):
            name = strip.action.name
            if name not in out and (active is None or active.name != name):
                out[name] = strip
    return out


def clip_timings(obj, actions, rows) -> list:
    """``clip_timing`` of each action (``rows``: each one's ``(first, n)``)."""
    placed = placing_strips(obj)
    return [clip_timing(obj, a, first, n, placed.get(a.name, False)) for a, (first, n) in zip(actions, rows)]


def clip_timing(obj, action, first: int, n: int, strip=None) -> Timing:
    """The frames ``action`` (keyed on action frames ``first .. first + n - 1``)
    is read at: its own when it plays at its own speed and forwards, else one
    repetition of its placing strip on the scene's frames (``strip``: that
    strip when known, False for none)."""
    strip = placing_strip(obj, action.name) if strip is None else (strip or None)
    scale = (abs(strip.scale) or 1.0) if strip is not None else 1.0
    if strip is None or (abs(scale - 1.0) < 1e-6 and not strip.use_reverse):
        return Timing(float(first), 1.0, int(n))
    a0, a1 = float(strip.action_frame_start), float(strip.action_frame_end)
    rows = int(math.floor(max(a1 - a0, 0.0) * scale + 1e-6)) + 1
    if strip.use_reverse:
        return Timing(a1, -1.0 / scale, rows, strip.name)
    return Timing(a0, 1.0 / scale, rows, strip.name)
