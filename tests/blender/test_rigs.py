"""Production rigs: the add-on reads the motion Blender plays (IK legs,
constraints, an animated parent), not only the F-curves."""
import importlib

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.blender import rigs  # noqa: E402

MM = 1e-3


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {name: importlib.import_module(f"{base}.{name}")
            for name in ("scene_read", "compat", "cache", "pipeline", "scene_evaluate")}


def _markers(scene, names_frames):
    for name, frame in names_frames:
        scene.timeline_markers.new(name, frame=frame)


def _worst(scene, obj, db, clip, rows):
    names = db.skeleton.names
    positions = db.positions(clip)
    first = db.clips[clip].first_frame
    return max(np.abs(rigs.evaluated_heads(scene, obj, names, first + r) - positions[r]).max() for r in rows)


def test_ik_legs_are_read_as_blender_plays_them(clean_scene, mods):
    scene_read, compat, quality = mods["scene_read"], mods["compat"], None
    obj, action = rigs.ik_walker(compat)
    _markers(clean_scene, [("stance", 8), ("stance.001", 38), ("stance.002", 68), ("stance.003", 98),
                           ("step", 23), ("step.001", 53), ("step.002", 83)])
    data = scene_read.read_scene(clean_scene, obj, actions=[action])
    assert data.evaluated and "constraints" in data.reading
    db = data.db
    # the deform bones only: no IK targets or poles in the point cloud
    assert "IK.L" not in db.skeleton.names and "Shin.L" in db.skeleton.names
    assert _worst(clean_scene, obj, db, 0, range(0, 120, 3)) < MM
    # feet found by structure are the skate measure's: it matches Blender's own evaluation
    from keypose_addon.core import quality
    feet, _ = quality.leg_feet(db)
    assert sorted(db.skeleton.names[j] for j in feet) == ["Foot.L", "Foot.R"]
    names = db.skeleton.names
    blender = np.stack([rigs.evaluated_heads(clean_scene, obj, names, 1 + r) for r in range(120)])
    ours, _ = quality.foot_skate(db.positions(0), feet, db.up, db.clips[0].fps)
    theirs, _ = quality.foot_skate(blender, feet, db.up, db.clips[0].fps)
    assert abs(ours - theirs) <= 0.1 * max(theirs, 1e-3), (ours, theirs)
    # the walk is in the graph: its key poses are reachable
    clean_scene.keypose.armature = obj
    entry = mods["pipeline"].build_for_scene(clean_scene, obj)
    graph = entry.graph
    # (the first stance comes before any transition can lead back into the clip)
    assert graph.stats["key_poses_reachable"] >= len(db.key_poses) - 1 == 6, graph.stats
    assert graph.stats["frames_kept"] >= 0.7 * graph.stats["frames"], graph.stats


def test_armature_on_an_animated_empty(clean_scene, mods):
    scene_read, compat, cache = mods["scene_read"], mods["compat"], mods["cache"]
    obj, empty, action = rigs.parented_to_empty(compat)
    _markers(clean_scene, [("a", 5), ("b", 30), ("a.001", 50)])
    data = scene_read.read_scene(clean_scene, obj, actions=[action])
    assert any("parent" in r for r in data.evaluated)
    assert _worst(clean_scene, obj, data.db, 0, range(60)) < MM
    clean_scene.keypose.armature = obj
    mods["pipeline"].build_for_scene(clean_scene, obj)
    for frame in (1, 17, 44):
        clean_scene.frame_set(frame)
        assert not cache.is_stale(clean_scene, max_age=0.0), f"stale after moving to frame {frame}"


def test_plain_fk_rig_keeps_the_fast_path(clean_scene, mods):
    scene_read, compat = mods["scene_read"], mods["compat"]
    obj, empty, action = rigs.parented_to_empty(compat)
    obj.parent = None
    bpy.context.view_layer.update()
    assert mods["scene_evaluate"].evaluation_reasons(obj, [action]) == []
    data = scene_read.read_scene(clean_scene, obj, actions=[action])
    assert not data.evaluated and "F-curves" in data.reading
    assert _worst(clean_scene, obj, data.db, 0, range(0, 60, 7)) < MM
