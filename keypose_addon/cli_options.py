"""The CLI's options that are durations and frame rates, and the fill's.

Durations are given in seconds (``--window-s``, ``--transition-cost-s``,
``--blend-s``) and turned into frames at the scene's rate
(``core.timebase``); the former frame options (``--window``,
``--transition-cost``) keep working.  ``--fps`` chooses the rate of an
import (``bvh_import.import_bvh``), ``--fill`` how an exact gap is filled
(the scene's ``keypose_continue.fill_style``), ``--mirror`` whether it also
uses the takes' mirror images (``keypose_continue.use_mirror``).  Errors are ValueErrors with the
option's name: the CLI prints them as one line and exits with 2.
"""
from __future__ import annotations

import numpy as np

from . import compat
from .core import timebase
from .core.search import DEFAULT_TRANSITION_COST


def add_rate_argument(group):
    group.add_argument("--fps", default="auto", metavar="auto|scene|files|N",
                       help="frame rate of the imported clips: scene (keep the scene's), files (their most "
                            "common rate), a number, or auto (default: the files' in a new scene, else the "
                            "scene's); files at another rate are resampled")


def add_window_arguments(group):
    group.add_argument("--window-s", type=float, default=None, metavar="SECONDS",
                       help=f"transition window in seconds (default {timebase.DEFAULT_WINDOW_S:g}; in frames of "
                            "the scene rate)")
    group.add_argument("--window", type=int, default=None, metavar="FRAMES",
                       help="transition window in frames (the former option; --window-s is the same in seconds)")


def add_generation_time_arguments(parser):
    parser.add_argument("--transition-cost-s", type=float, default=None, metavar="SECONDS",
                        help="count every transition as this much extra time (fewer, longer runs of original "
                             f"motion; default {timebase.DEFAULT_TRANSITION_COST_S:.3g} s, "
                             f"{DEFAULT_TRANSITION_COST:g} frames at 30 fps; 0: shortest time)")
    parser.add_argument("--transition-cost", type=float, default=None, metavar="FRAMES",
                        help="the same in frames (the former option)")
    parser.add_argument("--blend-s", type=float, default=None, metavar="SECONDS",
                        help="seconds blended at each transition (default: the transition window)")
    parser.add_argument("--fill", choices=("agreed", "played"), default=None,
                        help="a gap of exact length between two frames: the motion the best candidates agree "
                             "on (agreed, the default) or the best one as captured (played)")
    parser.add_argument("--mirror", choices=("on", "off"), default=None,
                        help="a continuation or gap fill also uses the mirror image of every take (left and "
                             "right swapped; default on)")


def parse_fps(text):
    """--fps: AUTO, SCENE, FILES or a positive number (bvh_import.import_bvh's ``fps``)."""
    word = str(text).strip().upper()
    if word in ("AUTO", "SCENE", "FILES"):
        return word
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"--fps must be auto, scene, files or a positive number, not {text!r}")
    return value


def apply_time_settings(args, scene, settings):
    """--window-s / --window (seconds or frames at the scene rate) into the
    settings, and the generation's times in seconds into frame arguments."""
    fps = compat.scene_fps(scene)
    window = getattr(args, "window", None)
    seconds = getattr(args, "window_s", None)
    if window is not None and seconds is not None:
        raise ValueError("give --window-s or --window, not both")
    if seconds is not None:
        if not (np.isfinite(seconds) and seconds > 0):
            raise ValueError(f"--window-s must be a positive number of seconds, not {seconds}")
        window = timebase.frames(seconds, fps)
    if window is not None:
        # the setting clamps silently: say so instead of using another window
        lo, hi = settings.bl_rna.properties["window"].hard_min, settings.bl_rna.properties["window"].hard_max
        if not lo <= window <= hi:
            given = f"{seconds:g} s = {window} frames at {fps:g} fps" if seconds is not None else str(window)
            raise ValueError(f"--window must be {lo} to {hi} frames, not {given}")
        settings.window_s = seconds if seconds is not None else window / fps
    cost_s = getattr(args, "transition_cost_s", None)
    if cost_s is not None:
        if getattr(args, "transition_cost", None) is not None:
            raise ValueError("give --transition-cost-s or --transition-cost, not both")
        try:
            args.transition_cost = timebase.transition_cost_frames(cost_s, fps)
        except ValueError as exc:
            raise ValueError(f"--transition-cost-s: {exc}") from None
    blend_s = getattr(args, "blend_s", None)
    if blend_s is not None:
        if not (np.isfinite(blend_s) and blend_s >= 0):
            raise ValueError(f"--blend-s must be 0 or more seconds, not {blend_s}")
        settings.blend_s = blend_s


def apply_fill_setting(args, scene):
    """--fill into the scene's Continue and Fill setting (kept when not given)."""
    fill = getattr(args, "fill", None)
    if fill is not None:
        scene.keypose_continue.fill_style = 'AGREED' if fill == "agreed" else 'PLAYED'
    mirror = getattr(args, "mirror", None)
    if mirror is not None:
        scene.keypose_continue.use_mirror = mirror == "on"
