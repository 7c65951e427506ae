"""Seconds -> frames: the time-like settings at any frame rate, and today's
graphs at 30 fps."""
import numpy as np
import pytest

from keypose_addon.core import timebase
from keypose_addon.core.database import Clip, MotionDatabase, Skeleton
from keypose_addon.core.graph import GraphOptions, build_motion_graph
from keypose_addon.core.search import DEFAULT_TRANSITION_COST, default_transition_cost


def test_defaults_are_the_former_frame_defaults_at_30_fps():
    assert timebase.graph_options(30.0) == GraphOptions()
    assert timebase.frames(timebase.DEFAULT_WINDOW_S, 30) == GraphOptions().window == 6
    assert timebase.transition_cost_frames(timebase.DEFAULT_TRANSITION_COST_S, 30) == DEFAULT_TRANSITION_COST
    assert timebase.frames(timebase.DEFAULT_CONTEXT_S, 30) == 10


@pytest.mark.parametrize("fps, window, cost", [(24, 5, 16.0), (25, 5, 50 / 3), (60, 12, 40.0), (120, 24, 80.0),
                                               (100, 20, 200 / 3), (29.97, 6, 19.98)])
def test_the_same_durations_at_other_rates(fps, window, cost):
    assert timebase.graph_options(fps).window == window
    assert timebase.transition_cost_frames(timebase.DEFAULT_TRANSITION_COST_S, fps) == pytest.approx(cost, abs=1e-4)
    # a window is never shorter than 2 frames, whatever the rate
    assert timebase.graph_options(8.0, window_s=0.05).window == 2


def test_neighbourhood_sizes_in_seconds():
    opts = timebase.graph_options(60.0, window_s=0.25, radius_s=0.05, gap_s=0.5, segment_s=0.1, threshold=0.03)
    assert (opts.window, opts.radius, opts.gap, opts.segment, opts.threshold) == (15, 3, 30, 6, 0.03)
    # left out: the fractions of the window GraphOptions defines
    assert timebase.graph_options(60.0).radius is None


def test_blend_and_errors():
    assert timebase.blend_frames(None, 30) is None and timebase.blend_frames(0.0, 30) is None
    assert timebase.blend_frames(0.1, 60) == 6
    assert timebase.describe(0.2, 120) == "0.2 s (24 frames)"
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="seconds"):
            timebase.frames(bad, 30)
    with pytest.raises(ValueError, match="frame rate"):
        timebase.frames(1.0, 0)
    with pytest.raises(ValueError, match="seconds"):
        timebase.transition_cost_frames(-0.5, 30)


def test_database_fps_refuses_mixed_rates():
    skel = Skeleton(names=["a"], parents=[-1], offsets=np.zeros((1, 3)))
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (5, 1, 1))
    db = MotionDatabase(skel, [Clip("x", rot, fps=30.0), Clip("y", rot, fps=30.0)])
    assert timebase.database_fps(db) == 30.0
    assert default_transition_cost(db) == 20.0
    db60 = MotionDatabase(skel, [Clip("x", rot, fps=60.0)])
    assert default_transition_cost(db60) == 40.0
    mixed = MotionDatabase(skel, [Clip("x", rot, fps=30.0), Clip("y", rot, fps=60.0)])
    with pytest.raises(ValueError, match="30, 60 fps"):
        timebase.database_fps(mixed)


def test_fight_set_at_30_fps_builds_todays_graph(fight_db):
    """The seconds defaults at the set's 30 fps give the very graph of the
    frame defaults: every node and edge array equal."""
    fps = timebase.database_fps(fight_db)
    new = build_motion_graph(fight_db, timebase.graph_options(fps))
    old = build_motion_graph(fight_db, window=6)
    for name in ("node_clip", "node_frame", "edge_src", "edge_dst", "edge_kind", "edge_length", "edge_clip",
                 "edge_start", "edge_end", "edge_to_clip", "edge_to_frame", "edge_align", "edge_distance",
                 "key_pose_edge", "key_pose_offset"):
        np.testing.assert_array_equal(getattr(new, name), getattr(old, name), err_msg=name)
    assert new.threshold == old.threshold and new.window == 6


def test_rates_of_short_frame_times_are_whole():
    # BVH "Frame Time: 0.0333333" and "0.0083333"
    assert timebase.nominal_fps(1 / 0.0333333) == 30.0 and timebase.nominal_fps(1 / 0.0083333) == 120.0
    assert timebase.nominal_fps(30000 / 1001) == pytest.approx(29.97003)
    assert timebase.transition_cost_frames(timebase.DEFAULT_TRANSITION_COST_S, 1 / 0.0333333) == 20.0
