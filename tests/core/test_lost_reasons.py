"""A key pose no threshold can bring onto the graph is explained as such."""
import numpy as np
import pytest

from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton
from keypose_addon.core.paths import PathError
from keypose_addon.core.search import find_path
from tests.builders import random_motion
from tests.core.test_search import make_graph


def _db(short_frames=5, still=False):
    sk = Skeleton(names=["root", "a", "b", "c"], parents=[-1, 0, 1, 2], offsets=[[0, 0, 1], [0, 0, .3], [0, 0, .3],
                                                                               [0, 0, .3]])
    rot, trans = random_motion(60, 4, seed=1)
    long = Clip("long", rot, trans)
    n = short_frames
    srot = np.tile([0, 0, 0, 1.0], (n, 4, 1)) if still else rot[:n]
    short = Clip("short", srot, trans[:n] * (0 if still else 1))
    kps = [KeyPose(0, 10, "a", "a"), KeyPose(0, 50, "b", "b"), KeyPose(1, n // 2, "c", "c")]
    return MotionDatabase(sk, [long, short], kps)


def test_clip_too_short_for_the_window_says_so():
    db = _db(short_frames=5)
    g = make_graph(db, [(0, 40, 0, 20)], window=4, drop_nodes=[(1, 0), (1, 5)])
    with pytest.raises(PathError, match="too few for transitions of 4 frames.*cannot help"):
        find_path(g, db, 0, 2)


def test_clip_where_nothing_moves_says_so():
    db = _db(short_frames=30, still=True)
    g = make_graph(db, [(0, 40, 0, 20)], window=4, drop_nodes=[(1, 0), (1, 30)])
    with pytest.raises(PathError, match="no bone moves"):
        find_path(g, db, 0, 2)
