"""A key pose no threshold can bring onto the graph is explained as such."""
import numpy as np
import pytest

from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton
from keypose_addon.core.paths import PathError
from keypose_addon.core.search import find_path
from tests.builders import random_motion
from tests.core.test_search import make_graph


def _db(short_frames=5):
    sk = Skeleton(names=["root", "a", "b", "c"], parents=[-1, 0, 1, 2], offsets=[[0, 0, 1], [0, 0, .3], [0, 0, .3],
                                                                               [0, 0, .3]])
    rot, trans = random_motion(60, 4, seed=1)
    long = Clip("long", rot, trans)
    n = short_frames
    short = Clip("short", rot[:n], trans[:n])
    kps = [KeyPose(0, 10, "a", "a"), KeyPose(0, 50, "b", "b"), KeyPose(1, n // 2, "c", "c")]
    return MotionDatabase(sk, [long, short], kps)


def test_clip_too_short_for_the_window_says_so():
    db = _db(short_frames=5)
    g = make_graph(db, [(0, 40, 0, 20)], window=4, drop_nodes=[(1, 0), (1, 5)])
    with pytest.raises(PathError, match="too few for transitions of 4 frames.*cannot help"):
        find_path(g, db, 0, 2)
