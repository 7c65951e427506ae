"""Mixed frame rates in Blender: a BVH set at two rates imports onto one
armature at one chosen rate (both importers), every clip keeps its duration,
the key-pose markers their moments, the scene's own rate is kept unless
asked, and the settings in seconds become frames at the scene rate."""
import importlib
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


@pytest.fixture(scope="module")
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}")
            for m in ("bvh_import", "compat", "pipeline", "scene_read", "cli")}


@pytest.fixture(scope="module")
def mixed_dir(tmp_path_factory, fight_dir):
    """The fight set as BVH, even clips at 30 fps, odd clips resampled to 60."""
    from keypose_addon.core.bvh import load_motion_set
    from tests.builders import write_resampled_set

    db = load_motion_set(fight_dir, fight_dir / "keyposes.json")
    folder = tmp_path_factory.mktemp("mixed")
    write_resampled_set(folder, db, lambda c: 30.0 if c % 2 == 0 else 60.0)
    return folder, db


def mods_fps(scene):
    return scene.render.fps / scene.render.fps_base


@pytest.mark.parametrize("importer", ["KEYPOSE", "BLENDER"])
def test_mixed_set_imports_at_one_rate(mods, clean_scene, mixed_dir, importer):
    folder, source = mixed_dir
    paths = sorted(folder.glob("*.bvh"))
    if importer == "BLENDER":          # Blender's importer is slow: one clip of each rate
        paths = paths[:2]
    scene = clean_scene
    result = mods["bvh_import"].import_bvh(scene, paths, keyposes=folder / "keyposes.json", importer=importer)
    # the empty scene took the most common rate of the files (6 clips at 30, 5 at 60)
    assert mods_fps(scene) == pytest.approx(30.0) and result.fps == pytest.approx(30.0)
    assert len(result.resampled) == len(paths) // 2
    assert f"resampled {len(paths) // 2} of {len(paths)} files" in result.rate
    assert all(round(r.from_fps) == 60 and round(r.to_fps) == 30 for r in result.resampled)
    # one armature; every clip lasts as long in seconds as its source (within one frame)
    assert [o.type for o in bpy.data.objects] == ['ARMATURE']
    by_name = {c.name: c for c in source.clips}
    for name, start, end in result.strips:
        clip = by_name[name]
        seconds = (end - start) / mods_fps(scene)
        assert abs(seconds - (clip.n_frames - 1) / clip.fps) <= 1.0 / mods_fps(scene) + 1e-6, name
    # the markers sit on the source's key-pose frames (the 60 fps ones mapped back)
    want = sorted(result.markers)
    assert len(want) == sum(1 for kp in source.key_poses if f"{source.clips[kp.clip].name}.bvh"
                            in {p.name for p in paths})
    starts = {name: int(start) for name, start, _ in result.strips}
    frames = sorted(m.frame for m in scene.timeline_markers)
    expected = sorted(starts[source.clips[kp.clip].name] + kp.row for kp in source.key_poses
                      if source.clips[kp.clip].name in starts)
    assert frames == expected


def test_generation_on_the_mixed_set(mods, clean_scene, mixed_dir):
    folder, source = mixed_dir
    scene = clean_scene
    result = mods["bvh_import"].import_bvh(scene, folder, keyposes=folder / "keyposes.json")
    settings = scene.keypose
    settings.armature = result.armature
    mods["scene_read"].sync_actions(settings, result.armature)
    entry = mods["pipeline"].build_for_scene(scene)
    st = entry.graph.stats
    assert st["window"] == 6 and st["key_poses"] == 114 and st["key_poses_reachable"] >= 0.95 * 114
    unrequested = []
    for a, b in (("stance", "punch"), ("kick", "guard"), ("walk", "slash")):
        if a not in entry.db.types or b not in entry.db.types:
            continue
        _action, report, _ = mods["pipeline"].generate_for_scene(scene, [a, b], mode='NLA')
        assert report["frames"] > 2 and report["transition_cost"] == 20.0
        unrequested.append(len(report["unspecified_types"]))
    assert unrequested and np.mean(unrequested) <= 0.1


def test_the_scene_rate_is_kept_unless_asked(mods, clean_scene, fight_dir):
    scene = clean_scene
    scene.render.fps, scene.render.fps_base = 60, 1.0
    # something animated: the user's scene, whose rate is theirs
    bpy.ops.object.empty_add()
    empty = bpy.context.object
    empty.keyframe_insert("location", frame=1)
    path = fight_dir / "dataset-1_punch_normal_001.bvh"
    result = mods["bvh_import"].import_bvh(scene, [path])
    assert (scene.render.fps, scene.render.fps_base) == (60, 1.0)
    assert "the scene's rate, unchanged" in result.rate and len(result.resampled) == 1
    name, start, end = result.strips[0]
    frames_30 = result.resampled[0].from_frames
    assert result.resampled[0].to_frames == end - start + 1 == 2 * (frames_30 - 1) + 1
    # asked for: the scene takes the rate
    other = mods["bvh_import"].import_bvh(scene, [path], fps=24)
    assert mods_fps(scene) == pytest.approx(24.0) and "as asked" in other.rate
    with pytest.raises(ValueError, match="fps must be"):
        mods["bvh_import"].import_bvh(scene, [path], fps="often")


def test_settings_in_seconds_show_frames_at_the_scene_rate(mods, clean_scene):
    scene = clean_scene
    s = scene.keypose
    scene.render.fps, scene.render.fps_base = 30, 1.0
    assert s.window == 6 and s.transition_cost == pytest.approx(20.0) and s.blend_frames == 0
    scene.render.fps = 120
    assert s.window == 24 and s.transition_cost == pytest.approx(80.0, abs=1e-3)
    s.window = 12                      # the frame view writes seconds
    assert s.window_s == pytest.approx(0.1)
    s.blend_s = 0.05
    assert s.blend_frames == 6


def test_cli_fps_and_seconds_options(mods, clean_scene, fight_dir, tmp_path, capsys):
    report = tmp_path / "r.json"
    files = [str(fight_dir / "dataset-1_punch_normal_001.bvh"), str(fight_dir / "dataset-1_kick_normal_001.bvh")]
    code = mods["cli"].main(["import-bvh", *files, "--fps", "60", "--report", str(report), "--quiet"])
    assert code == 0
    rep = json.loads(report.read_text())
    assert rep["import"]["fps"] == 60.0 and len(rep["import"]["resampled"]) == 2
    assert mods_fps(bpy.context.scene) == pytest.approx(60.0)
    assert mods["cli"].main(["import-bvh", *files, "--fps", "-3"]) == 2
    assert "--fps must be auto, scene, files or a positive number, not '-3'" in capsys.readouterr().err
    keys = ["--bvh-dir", str(fight_dir), "--keyposes", str(fight_dir / "keyposes.json")]
    assert mods["cli"].main(["build", *keys, "--window-s", "5", "--quiet"]) == 2
    assert "--window must be 2 to 60 frames, not 5 s = 150 frames at 30 fps" in capsys.readouterr().err
    # seconds become frames at the set's 30 fps; the former frame options still work
    code = mods["cli"].main(["generate", *keys, "--from", "stance", "--to", "punch", "--window-s", "0.3",
                             "--transition-cost-s", "0.2", "--report", str(report), "--quiet"])
    assert code == 0
    rep = json.loads(report.read_text())
    assert rep["graph"]["window"] == 9
    assert rep["motions"][0]["transition_cost"] == 6.0 and rep["motions"][0]["transition_cost_s"] == 0.2
    code = mods["cli"].main(["build", *keys, "--window", "8", "--report", str(report), "--quiet"])
    assert code == 0 and json.loads(report.read_text())["graph"]["window"] == 8


def test_a_file_saved_with_frame_settings_keeps_them(mods, clean_scene, tmp_path):
    """A .blend of the former version stored the window, cost and blend in
    frames: opened now, they are the same frame counts, kept in seconds."""
    scene = clean_scene
    scene.render.fps, scene.render.fps_base = 60, 1.0
    s = scene.keypose
    s["window"], s["transition_cost"], s["blend_frames"] = 8, 12.0, 4     # as the former version saved them
    path = tmp_path / "former.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    s = bpy.context.scene.keypose
    assert (s.window, s.transition_cost, s.blend_frames) == (8, pytest.approx(12.0, abs=1e-3), 4)
    assert s.window_s == pytest.approx(8 / 60) and "window" not in s.keys()
