"""Time-like settings in seconds, turned into frames at a frame rate.

Every setting a user gives as a duration (the transition window, the blend
length, the neighbourhood sizes of the transition search, the transition
cost of the path search, the lead-in of a continued take) is defined here in
seconds and converted with the frame rate of the clips it applies to.  The
core's own options (``graph.GraphOptions``, ``search.find_path``,
``synthesis.synthesize``) stay in frames; the glue, the CLI and the tools
call ``graph_options`` / ``frames`` at their boundary.

The defaults are the former frame defaults at 30 fps (window 6 frames =
0.2 s, transition cost 20 frames = 2/3 s), so a 30 fps set builds exactly
the graph it built before, and a 120 fps set compares and blends over the
same 0.2 s (24 frames) instead of 50 ms.
"""
from __future__ import annotations

import math
from dataclasses import replace

from .graph import GraphOptions
from .resample import nominal_fps, same_rate

# the rate the former frame defaults were chosen at (the fight set's)
REFERENCE_FPS = 30.0
DEFAULT_WINDOW_S = 6 / REFERENCE_FPS             # transition window k
DEFAULT_TRANSITION_COST_S = 20 / REFERENCE_FPS   # extra time a transition counts in the search
DEFAULT_CONTEXT_S = 10 / REFERENCE_FPS           # frames before a continued pose that lead in
DEFAULT_PART_S = 600 / REFERENCE_FPS             # the caps' destination part of a long take
MIN_WINDOW_FRAMES = 2


def frames(seconds, fps, *, least: int = 1) -> int:
    """Whole frames nearest to ``seconds`` at ``fps`` (halves round up), at
    least ``least``."""
    seconds, fps = float(seconds), nominal_fps(fps)
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ValueError(f"a duration must be 0 or more seconds, not {seconds}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"the frame rate must be positive, not {fps}")
    # 1e-9 absorbs the float error of values like 0.2 * 30 = 6.000000000000001
    return max(int(least), int(math.floor(seconds * fps + 0.5 + 1e-9)))


def seconds(n_frames, fps) -> float:
    """Duration of ``n_frames`` frames at ``fps``."""
    return float(n_frames) / float(fps)


def frames_float(seconds_value, fps) -> float:
    """A duration in (fractional) frames, for costs that need no whole number;
    rounded to 1e-4 frames, below what a setting stored in single precision
    holds, so that 2/3 s at 30 fps is exactly 20."""
    return round(float(seconds_value) * nominal_fps(fps), 4)


def transition_cost_frames(cost_s, fps) -> float:
    """The search's transition cost (``search.find_path(transition_cost=)``)
    for a cost given in seconds."""
    cost = float(cost_s)
    if not (math.isfinite(cost) and cost >= 0):
        raise ValueError(f"the transition cost must be 0 or more seconds, not {cost_s!r}")
    return frames_float(cost, fps)


def blend_frames(blend_s, fps):
    """Frames of each blend (``synthesis.synthesize(blend=)``) for a length in
    seconds; ``None`` or 0 means the whole transition window (None)."""
    if blend_s is None or float(blend_s) <= 0:
        return None
    return frames(blend_s, fps)


def graph_options(fps, *, window_s: float = DEFAULT_WINDOW_S, radius_s=None, gap_s=None, segment_s=None,
                  base: GraphOptions | None = None, **changes) -> GraphOptions:
    """``GraphOptions`` for clips at ``fps`` with the time-like options in
    seconds: the window (at least 2 frames), and optionally the local-minimum
    radius, the self-match gap and the cap segment (None: their fractions of
    the window, as ``GraphOptions`` defines them); the caps' part of a long
    take is 20 s at any rate.  ``changes`` set other
    options (threshold, caps, ...) as ``build_motion_graph`` takes them."""
    window = frames(window_s, fps, least=MIN_WINDOW_FRAMES)
    timed = {"window": window, "part": frames(DEFAULT_PART_S, fps)}
    for name, value in (("radius", radius_s), ("gap", gap_s), ("segment", segment_s)):
        if value is not None:
            timed[name] = frames(value, fps)
    return replace(base or GraphOptions(), **timed, **changes)


def database_fps(db) -> float:
    """The frame rate shared by every clip of ``db``.  A graph compares
    windows frame by frame, so its clips must share one rate: ValueError
    naming the rates otherwise (``resample.resample_clip`` brings them to one)."""
    rates = [float(c.fps) for c in db.clips]
    if all(same_rate(r, rates[0]) for r in rates):
        return nominal_fps(rates[0])
    found = sorted({round(nominal_fps(r), 3) for r in rates})
    raise ValueError(f"the clips have different frame rates ({', '.join(f'{r:g}' for r in found)} fps); "
                     "bring them to one rate first (the BVH import does)")


def describe(seconds_value, fps) -> str:
    """``0.2 s (6 frames)``: a duration as the panel and the CLI show it."""
    n = frames(seconds_value, fps)
    return f"{float(seconds_value):.3g} s ({n} frame{'s' if n != 1 else ''})"
