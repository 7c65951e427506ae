"""NLA strip scale and repeat honoured for timing, not only for markers: a
source played by a strip scaled 2 is read at the speed the timeline plays it
(twice the frames), a repeated strip as one repetition whose markers in any
repetition land on the same rows; poses at the marker frames are the ones
Blender shows there.  Also on the evaluated path (an IK rig)."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.blender import _scene_guard as guard  # noqa: E402
from tests.blender import rigs  # noqa: E402

MM = 1e-3


@pytest.fixture
def mods(addon_module):
    return rigs.addon_modules(addon_module, ("scene_read", "compat", "pipeline"))


def _on_own_track(obj, compat, action, start, **settings):
    ad = obj.animation_data or obj.animation_data_create()
    track = ad.nla_tracks.new()
    strip = compat.add_nla_strip(obj, action, start, track=track)
    strip.extrapolation = 'NOTHING'       # no held pose over the other strip
    for key, value in settings.items():
        setattr(strip, key, value)
    return strip


def test_scaled_and_repeated_strips_are_read_as_the_timeline_plays_them(clean_scene, mods):
    compat, scene_read = mods["compat"], mods["scene_read"]
    obj, (walk0, walk1), _ = guard.make_walker(compat, clean_scene, markers=None, layout="ACTIVE")
    obj.animation_data.action = None
    slow = _on_own_track(obj, compat, walk0, 1, scale=2.0)
    looped = _on_own_track(obj, compat, walk1, 400, repeat=3.0)
    assert slow.frame_end == 1 + 2 * 119 and looped.frame_end == 400 + 3 * 119
    # frames 21 and 76 of the slow strip are action frames 11 and 38.5; 415 and 549
    # are frame 15 of walk1's first repetition and frame 30 of its second
    marks = {"a": 21, "b": 76, "c": 415, "c.001": 549}
    for name, frame in marks.items():
        clean_scene.timeline_markers.new(name, frame=frame)
    data = scene_read.read_scene(clean_scene, obj, actions=[walk0, walk1])
    db = data.db
    assert [c.n_frames for c in db.clips] == [2 * 119 + 1, 120]
    rows = {kp.label: (kp.clip, kp.row) for kp in db.key_poses}
    assert rows == {"a": (0, 20), "b": (0, 75), "c": (1, 15), "c.001": (1, 30)}, rows
    names = db.skeleton.names
    for name, frame in marks.items():
        c, row = rows[name]
        blender = rigs.evaluated_heads(clean_scene, obj, names, frame)
        assert np.abs(db.positions(c)[row] - blender).max() < MM, name
        if name != "c.001":       # a row plays first in the first repetition
            assert data.scene_frame(obj, c, row) == frame
    # every row of the slow clip is the pose the timeline shows at its frame
    for row in (0, 1, 99, 238):
        blender = rigs.evaluated_heads(clean_scene, obj, names, 1 + row)
        assert np.abs(db.positions(0)[row] - blender).max() < MM, row
    # the built graph keeps the played timing: scene frames of key poses agree
    clean_scene.keypose.armature = obj
    entry = mods["pipeline"].build_for_scene(clean_scene, obj)
    k = entry.db.key_pose_index("b")
    assert mods["pipeline"].scene_frame(entry, entry.db.key_poses[k].clip, entry.db.key_poses[k].row) == 76


def test_evaluated_rig_on_a_scaled_strip(clean_scene, mods):
    compat, scene_read = mods["compat"], mods["scene_read"]
    obj, action = rigs.ik_walker(compat, frames=60)
    obj.animation_data.action = None
    _on_own_track(obj, compat, action, 10, scale=1.5)
    clean_scene.timeline_markers.new("stance", frame=40)
    data = scene_read.read_scene(clean_scene, obj, actions=[action])
    assert data.evaluated
    db = data.db
    assert db.clips[0].n_frames == int(59 * 1.5) + 1
    assert (db.key_poses[0].clip, db.key_poses[0].row) == (0, 30)
    names = db.skeleton.names
    for row in (0, 7, 30, 88):
        blender = rigs.evaluated_heads(clean_scene, obj, names, 10 + row)
        assert np.abs(db.positions(0)[row] - blender).max() < MM, row
