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


def _runs(on):
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def test_planted_feet_stay_within_a_centimetre(clean_scene, mods, fight_dir):
    """A toe is *planted* on a frame when the output's contact flag says so
    and the foot lock is fully on there (``Motion.held``; the frames a lock
    eases in or out, or slides between two plants, are not planted).  Every
    planted run of every motion played stays within 1 cm on the evaluated
    armature, and most contact frames are planted."""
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
    point_leg = mods["core.contacts"].foot_contacts(db).point_leg
    toe_cols = [int(np.flatnonzero(point_leg == f)[-1]) for f in range(2)]
    held, planted_frames, contact_frames = [], 0, 0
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
        for f, col in enumerate(toe_cols):
            planted = motion.contact_points[:, col] & motion.held[:, f]
            contact_frames += int(motion.contact_points[:, col].sum())
            planted_frames += int(planted.sum())
            for s, e in _runs(planted):
                xy = frames[s:e, f, :2]
                held.append((np.linalg.norm(xy - xy[0], axis=1).max(), start, end, f, s, e))
    spread = np.asarray([h[0] for h in held])
    assert len(held) >= 8 and planted_frames >= 100
    worst = max(held)
    print(f"\n{len(held)} planted toe runs, {planted_frames} of {contact_frames} contact frames planted, "
          f"largest slide {1000 * worst[0]:.2f} mm")
    assert spread.max() <= CM, f"planted toe slid {100 * worst[0]:.1f} cm: {worst[1:]}"
    assert planted_frames / contact_frames >= 0.75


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
