"""Bake for KeyPose: the motion a constrained rig plays, keyed on a plain FK
copy of its deform bones (new actions; the sources untouched), by the
operator and by the CLI."""
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.blender import rigs  # noqa: E402
from tests.blender.test_cli import run_cli  # noqa: E402

MM = 1e-3
MARKERS = [("stance", 8), ("stance.001", 38), ("stance.002", 68), ("stance.003", 98),
           ("step", 23), ("step.001", 53), ("step.002", 83)]


@pytest.fixture
def mods(addon_module):
    return rigs.addon_modules(addon_module, ("scene_read", "compat", "pipeline", "scene_bake"))


def _keys(action, compat):
    """Every key of every curve: (data path, index) -> (n, 2) array."""
    out = {}
    for fc in compat.all_action_fcurves(action):
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[(fc.data_path, fc.array_index)] = co.reshape(-1, 2)
    return out


def _walker(scene, compat):
    obj, action = rigs.ik_walker(compat)
    for name, frame in MARKERS:
        scene.timeline_markers.new(name, frame=frame)
    scene.keypose.armature = obj
    return obj, action


def test_bake_plays_the_deform_bones_as_the_rig_does(clean_scene, mods):
    compat, scene_read = mods["compat"], mods["scene_read"]
    obj, source = _walker(clean_scene, compat)
    before = _keys(source, compat)
    deform = [b.name for b in obj.data.bones if b.use_deform]
    assert bpy.ops.keypose.bake_actions() == {'FINISHED'}
    settings = clean_scene.keypose
    rig = settings.armature
    assert rig is not obj and rig.name == "IKWalker (baked)"
    baked = bpy.data.actions["IKWalk (baked)"]
    # the panel now reads the copy, with exactly the baked actions included
    assert [it.action.name for it in settings.actions if it.include] == [baked.name]
    # the sources are untouched: same keys, still the rig's active action, the rig keeps its constraints
    after = _keys(source, compat)
    assert after.keys() == before.keys() and all(np.array_equal(after[k], before[k]) for k in before)
    assert obj.animation_data.action == source
    assert len(obj.pose.bones["Shin.L"].constraints) == 1
    # the copy: the deform bones only, no constraints, keys on every deform bone
    assert sorted(rig.data.bones.keys()) == sorted(deform)
    assert not any(len(pb.constraints) for pb in rig.pose.bones)
    keyed = {path.split('"')[1] for path, _ in _keys(baked, compat)}
    assert keyed == set(deform)
    # played, the copy's deform bones are where Blender puts the rig's, at every frame
    worst = max(np.abs(rigs.evaluated_heads(clean_scene, rig, deform, f)
                       - rigs.evaluated_heads(clean_scene, obj, deform, f)).max() for f in range(1, 121))
    assert worst < MM, worst
    # a build on the baked actions takes the plain FK path, and keeps the walk
    data = scene_read.read_scene(clean_scene, rig, settings)
    assert not data.evaluated and "F-curves" in data.reading, data.reading
    assert len(data.db.key_poses) == len(MARKERS)
    entry = mods["pipeline"].build_for_scene(clean_scene)
    assert entry.graph.stats["key_poses_reachable"] >= len(MARKERS) - 1, entry.graph.stats


def test_bake_keeps_the_nla_timing_and_reuses_the_copy(clean_scene, mods):
    compat = mods["compat"]
    obj, source = _walker(clean_scene, compat)
    ad = obj.animation_data
    track = ad.nla_tracks.new()
    strip = compat.add_nla_strip(obj, source, 200, track=track)
    strip.scale = 2.0
    ad.action = None
    deform = [b.name for b in obj.data.bones if b.use_deform]
    assert bpy.ops.keypose.bake_actions() == {'FINISHED'}
    rig = clean_scene.keypose.armature
    copy = rig.animation_data.nla_tracks[0].strips[0]
    assert (copy.frame_start, copy.frame_end, copy.scale) == (strip.frame_start, strip.frame_end, 2.0)
    for frame in (200, 252, 300, 438):     # the keyed (whole) action frames
        assert np.abs(rigs.evaluated_heads(clean_scene, rig, deform, frame)
                      - rigs.evaluated_heads(clean_scene, obj, deform, frame)).max() < MM, frame
    # baking again from the rig reuses the copy (new actions), and a copy is never baked itself
    clean_scene.keypose.armature = obj
    assert bpy.ops.keypose.bake_actions() == {'FINISHED'}
    assert clean_scene.keypose.armature == rig
    assert len([o for o in bpy.data.objects if o.name.startswith("IKWalker")]) == 2
    assert not bpy.ops.keypose.bake_actions.poll()


def test_cli_bake_and_build_on_the_baked_copy(clean_scene, mods, tmp_path):
    obj, _ = _walker(clean_scene, mods["compat"])
    blend = tmp_path / "ik.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    out, report = tmp_path / "baked.blend", tmp_path / "bake.json"
    proc = run_cli("bake", "--blend", blend, "--out", out, "--report", report)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(report.read_text())["bake"]
    assert rep["rig"] == "IKWalker (baked)" and rep["actions"] == ["IKWalk (baked)"] and rep["frames"] == 120
    assert any("constraints" in r for r in rep["reasons"])
    assert "bake: Baked 1 actions" in proc.stdout
    report2 = tmp_path / "build.json"
    proc = run_cli("build", "--blend", blend, "--bake", "--report", report2)
    assert proc.returncode == 0, proc.stderr
    graph = json.loads(report2.read_text())["graph"]
    assert "F-curves" in graph["reading"] and graph["key_poses"] == len(MARKERS)
