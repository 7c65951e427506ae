"""Placement in Blender: the route preview equals the generated motion, the
end key pose lands on an Empty, the motion starts where the armature stands,
and the CLI's placement options."""
import importlib
import json
import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_cli import SAMPLE, error_lines, run_cli  # noqa: E402

MM = 0.001


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}")
            for m in ("cache", "pipeline", "sequence", "route_view", "placement_scene", "core.placement")}


def _evaluated_joints(obj, names, frame):
    scene = bpy.context.scene
    scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mw = ev.matrix_world
    return np.array([tuple(mw @ ev.pose.bones[n].head) for n in names])


def _fight_scene(fight_dir):
    assert bpy.ops.keypose.import_bvh(directory=str(fight_dir), keyposes=str(fight_dir / "keyposes.json")) \
        == {'FINISHED'}
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    return bpy.context.scene


def test_route_preview_equals_the_generated_motion(clean_scene, mods, fight_dir):
    """Start at the armature's place, end at an Empty: the preview's ghost is
    the generated end pose within 1 mm, its trajectory the root's path."""
    scene = _fight_scene(fight_dir)
    s = scene.keypose
    obj = s.armature
    entry = mods["cache"].get(obj)
    db = entry.db
    label = lambda key: db.key_poses[mods["pipeline"].resolve_key(entry, key)].label  # noqa: E731
    mods["sequence"].set_start(scene, label("stance"))
    mods["sequence"].set_end(scene, label("kick"))
    scene.frame_set(200)
    here = mods["placement_scene"].armature_floor_pose(obj, db)
    bpy.ops.object.empty_add(location=(here[1] + 0.6, here[2] - 0.4, 0.0), rotation=(0.0, 0.0, math.radians(70)))
    empty = bpy.context.active_object
    bpy.context.view_layer.objects.active = obj
    s.start_at, s.place_target, s.place_object = 'HERE', 'OBJECT', empty
    r = mods["route_view"].route(scene, mods["sequence"].sequence_names(scene))
    assert r is not None, mods["route_view"].last_error()
    assert bpy.ops.keypose.generate(output='ACTIVE') == {'FINISHED'}
    report = json.loads(s.last_report)
    pl = report["placement"]
    assert pl["start_mode"] == "here" and pl["target"]["name"] == empty.name
    assert report["frames"] == len(r.track)
    first = report["start_frame"]
    names = db.skeleton.names
    end = _evaluated_joints(obj, names, first + report["frames"] - 1)
    assert np.abs(end - r.ghost).max() < MM
    root = np.array([_evaluated_joints(obj, [names[db.root]], first + i)[0] for i in range(report["frames"])])
    assert np.abs(root[:, :2] - r.track[:, :2]).max() < MM
    # the motion starts where the armature stood, facing its way
    start_pose = mods["core.placement"].floor_poses(db, _evaluated_joints(obj, names, first)[None])[0]
    assert np.allclose(start_pose[1:], here[1:], atol=MM)
    assert abs(math.remainder(start_pose[0] - here[0], 2 * math.pi)) < 1e-3
    # and ends on the Empty, unless the report says it cannot
    end_pose = mods["core.placement"].floor_poses(db, end[None])[0]
    if not pl["unreachable"]:
        assert np.hypot(end_pose[1] - empty.location.x, end_pose[2] - empty.location.y) < 0.05
        assert abs(math.degrees(math.remainder(end_pose[0] - math.radians(70), 2 * math.pi))) < 5.0
    assert abs(r.distance - pl["travel"]["distance_m"]) < 1e-3
    # the source actions are untouched: a new action
    assert obj.animation_data.action.name.startswith("KP ")
    # a key pose shown from the key-pose list is previewed as a pick (mode End) would make it
    s.pick_mode = 'END'
    other = label("punch")
    assert bpy.ops.keypose.select_key_pose(marker=other) == {'FINISHED'}
    names = mods["route_view"].preview_names(scene)
    assert names == [label("stance"), other]
    assert mods["route_view"].route(scene) is not None


def test_via_target_of_a_sequence_item_and_source_start(clean_scene, mods, fight_dir):
    scene = _fight_scene(fight_dir)
    s = scene.keypose
    entry = mods["cache"].get(s.armature)
    db = entry.db
    keys = [db.key_poses[mods["pipeline"].resolve_key(entry, t)].label for t in ("stance", "punch", "left")]
    for k in keys:
        mods["sequence"].append(scene, k)
    start = mods["core.placement"].key_pose_floor_pose(db, mods["pipeline"].resolve_key(entry, keys[0]))
    bpy.ops.object.empty_add(location=(start[1] + 0.3, start[2] + 0.2, 0.0))
    s.sequence[1].target = bpy.context.active_object
    bpy.context.view_layer.objects.active = s.armature
    assert bpy.ops.keypose.generate(output='ACTIVE') == {'FINISHED'}
    pl = json.loads(s.last_report)["placement"]
    assert pl["start_mode"] == "source"
    assert pl["segments"][0]["target"]["name"] == s.sequence[1].target.name
    assert pl["segments"][1]["target"] is None


def test_cli_target_and_start_options(tmp_path):
    if not SAMPLE.exists():
        pytest.skip(f"{SAMPLE} not found")
    out = tmp_path / "r.json"
    proc = run_cli("generate", "--blend", SAMPLE, "--from", "stance", "--to", "kick", "--start-at", "source",
                   "--target", "0.5", "-0.3", "45", "--report", out)
    assert proc.returncode == 0, proc.stderr
    pl = json.loads(out.read_text())["motions"][0]["placement"]
    assert pl["target"]["position"] == [0.5, -0.3] and pl["target"]["heading_deg"] == 45.0
    assert set(pl) >= {"start", "end", "target", "error_before_warp", "correction", "unreachable"}
    assert pl["correction"]["largest_step_cm"] <= pl["bound"]["step_cm_per_frame"] + 1e-6
    if not pl["unreachable"]:
        assert np.hypot(pl["end"]["position"][0] - 0.5, pl["end"]["position"][1] + 0.3) < 0.05
    # a target far beyond the bound: flagged, and the summary says by how much it is missed
    far = run_cli("generate", "--blend", SAMPLE, "--from", "stance", "--to", "kick", "--target", "40", "0",
                  "--report", out)
    assert far.returncode == 0, far.stderr
    pl = json.loads(out.read_text())["motions"][0]["placement"]
    assert pl["unreachable"] == [0] and pl["missed"]["distance_cm"] > 1000.0
    assert f"missed by {pl['missed']['distance_cm']:.1f} cm" in far.stdout
    bad = run_cli("generate", "--blend", SAMPLE, "--from", "stance", "--to", "kick", "--target", "1")
    assert bad.returncode == 2 and "--target takes X Y [HEADING_DEG]" in error_lines(bad)[0]
    missing = run_cli("generate", "--blend", SAMPLE, "--from", "stance", "--to", "kick", "--target-empty", "Nope")
    assert missing.returncode == 2 and "no object named 'Nope'" in error_lines(missing)[0]
