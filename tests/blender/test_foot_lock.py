"""Foot locking as Blender plays it: a generated action on the fight set,
the evaluated armature's toes measured frame by frame while planted."""
import importlib
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

CM = 0.01


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}") for m in ("scene_read", "cache", "core.contacts")}


def _planted_runs(on, shortest=5):
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
    return [(s, e) for s, e in zip(edges[::2], edges[1::2]) if e - s >= shortest]


def test_planted_feet_stay_within_a_centimetre(clean_scene, mods, fight_dir):
    result = bpy.ops.keypose.import_bvh(directory=str(fight_dir), keyposes=str(fight_dir / "keyposes.json"))
    assert result == {'FINISHED'}
    scene = bpy.context.scene
    obj = scene.keypose.armature
    settings = scene.keypose
    assert settings.foot_lock is True                       # on by default
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    entry = mods["cache"].get(obj)
    db = entry.db
    names = db.skeleton.names
    toes = [names.index("Toes_L"), names.index("Toes_R")]
    held, planted_frames = [], 0
    for start, end in (("stance", "kick"), ("punch", "left"), ("backward", "slash")):
        scene.frame_set(3000)
        assert bpy.ops.keypose.generate(from_key=start, to_key=end, output='ACTIVE') == {'FINISHED'}
        report = json.loads(settings.last_report)
        assert report["foot_lock"] is True and report["feet"] == ["Foot_L", "Foot_R"]
        motion = entry.last_motion
        first = report["start_frame"]
        depsgraph = bpy.context.evaluated_depsgraph_get()
        frames = np.empty((motion.n_frames, 2, 3))
        for i in range(motion.n_frames):
            scene.frame_set(first + i)
            ev = obj.evaluated_get(depsgraph)
            mw = ev.matrix_world
            frames[i] = [tuple(mw @ ev.pose.bones[names[j]].head) for j in toes]
        # the toe contact point of each leg: its last point
        point_leg = mods["core.contacts"].foot_contacts(db).point_leg
        toe_cols = [int(np.flatnonzero(point_leg == f)[-1]) for f in range(2)]
        for f, col in enumerate(toe_cols):
            for s, e in _planted_runs(motion.contact_points[:, col]):
                xy = frames[s:e, f, :2]
                held.append(np.linalg.norm(xy - xy[0], axis=1).max())
                planted_frames += e - s
    held = np.asarray(held)
    assert len(held) >= 8 and planted_frames >= 100
    # planted toes stay put: within 1 cm over their whole contact in most
    # contacts (a foot dragged more than the lock's limit slides)
    assert np.median(held) <= CM
    assert np.mean(held <= CM) >= 0.6


def test_foot_lock_switch_and_blend_mode_reach_the_core(clean_scene, mods, fight_dir):
    assert bpy.ops.keypose.import_bvh(directory=str(fight_dir), keyposes=str(fight_dir / "keyposes.json")) \
        == {'FINISHED'}
    scene = bpy.context.scene
    s = scene.keypose
    assert s.blend_mode == 'INERTIALIZE'
    s.foot_lock = False
    s.blend_mode = 'CROSSFADE'
    assert bpy.ops.keypose.generate(from_key="stance", to_key="punch", output='ACTIVE') == {'FINISHED'}
    report = json.loads(s.last_report)
    assert report["foot_lock"] is False and report["blend_mode"] == "crossfade"
    skate_vs_source = report["quality_vs_source"]["foot_skate_m_s"]
    assert len(skate_vs_source) == 2 and skate_vs_source[1] > 0
