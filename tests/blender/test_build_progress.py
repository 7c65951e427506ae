"""The build reports its progress, runs in steps for the panel, and Esc
(cancel) leaves the scene and the cache as they were (background mode: the
steps are driven here the way the modal operator's timer drives them)."""
import importlib

import pytest

bpy = pytest.importorskip("bpy")

from test_cli import SAMPLE, run_cli  # noqa: E402
from test_integration import open_fight, source_checksum  # noqa: E402

STAGES = ["read", "distance", "graph", "map"]


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}") for m in ("build_job", "cache", "compat", "scene_read")}


@pytest.fixture(scope="module")
def fight_blend(tmp_path_factory, addon_module, fight_dir):
    bpy.ops.wm.read_homefile(use_empty=True)
    result = bpy.ops.keypose.import_bvh(directory=str(fight_dir), keyposes=str(fight_dir / "keyposes.json"))
    assert result == {'FINISHED'}
    path = tmp_path_factory.mktemp("progress") / "fight.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _scene_state(mods, scene):
    s = scene.keypose
    return (source_checksum(mods["compat"], list(bpy.data.actions), scene), len(bpy.data.actions),
            [(it.action.name if it.action else None, it.include) for it in s.actions], s.action_index,
            s.armature.name if s.armature else None, len(bpy.data.objects))


def test_the_build_operator_reports_its_stages(mods, fight_blend):
    scene, obj = open_fight(fight_blend)
    assert bpy.ops.keypose.build_graph(force=True) == {'FINISHED'}
    progress = mods["build_job"].last_progress()
    assert [name for name, _ in progress.stages] == STAGES
    assert progress.fraction == 1.0 and all(seconds >= 0 for _, seconds in progress.stages)
    entry = mods["cache"].get(obj)
    assert set(entry.timings) == set(STAGES)


def test_the_panel_build_runs_in_steps_and_builds_the_same_graph(mods, fight_blend):
    scene, obj = open_fight(fight_blend)
    scene.keypose.actions.clear()            # the build fills the list itself
    job = mods["build_job"].start(scene, force=True)
    seen, read_steps = [], 0
    while not job.advance(0.0):              # one step per call: the panel redraws in between
        seen.append(job.progress.name)
        read_steps += job.progress.name == "read"
        assert "%" in job.status()
    assert mods["build_job"].current() is None
    assert read_steps >= len(scene.keypose.actions)     # the read gives control back between actions
    assert [name for name, _ in job.progress.stages] == STAGES
    assert [s for i, s in enumerate(seen) if i == 0 or seen[i - 1] != s] == STAGES
    stepped = job.entry
    assert mods["cache"].get(obj) is stepped
    assert bpy.ops.keypose.build_graph(force=True) == {'FINISHED'}
    synchronous = mods["cache"].get(obj)
    for key in ("nodes", "edges", "transitions", "key_poses_reachable", "threshold", "frames_kept"):
        assert stepped.graph.stats[key] == synchronous.graph.stats[key], key


@pytest.mark.parametrize("stop_in", ["read", "distance", "graph"])
def test_cancel_leaves_scene_and_cache_as_before(mods, fight_blend, stop_in):
    scene, obj = open_fight(fight_blend)
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    before_entry = mods["cache"].get(obj)
    scene.keypose.window = 8                 # the settings changed: the next build is a real one
    scene.keypose.actions.clear()
    before = _scene_state(mods, scene)
    job = mods["build_job"].start(scene)
    while job.progress.name != stop_in:
        assert not job.advance(0.0), f"the build ended before the {stop_in} stage"
    job.cancel()
    assert mods["cache"].wait_for_workers(60), "the worker thread did not stop"
    assert mods["build_job"].current() is None
    assert mods["cache"].get(obj) is before_entry
    assert before_entry.settings["window"] == 6
    assert _scene_state(mods, scene) == before
    assert not mods["cache"].building()
    # and the next build runs normally
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    assert mods["cache"].get(obj).settings["window"] == 8


def test_one_build_at_a_time(mods, fight_blend):
    scene, obj = open_fight(fight_blend)
    job = mods["build_job"].start(scene, force=True)
    try:
        with pytest.raises(ValueError, match="already under way"):
            mods["build_job"].start(scene, force=True)
        assert not bpy.types.KEYPOSE_OT_build_graph.poll(bpy.context)
        assert not bpy.types.KEYPOSE_OT_generate.poll(bpy.context)     # it would build too
    finally:
        job.cancel()
        mods["cache"].wait_for_workers(60)
    assert bpy.types.KEYPOSE_OT_build_graph.poll(bpy.context) and bpy.types.KEYPOSE_OT_generate.poll(bpy.context)


def _progress_lines(proc):
    return [line for line in proc.stderr.splitlines() if line.startswith("keypose progress:")]


def test_cli_prints_one_progress_line_per_stage(fight_dir, tmp_path):
    proc = run_cli("build", "--bvh-dir", fight_dir, "--keyposes", fight_dir / "keyposes.json")
    assert proc.returncode == 0, proc.stderr
    lines = _progress_lines(proc)
    assert [line.split()[2] for line in lines] == ["import"] + STAGES, proc.stderr
    assert all(float(line.split()[3]) >= 0 and line.split()[4] == "s" for line in lines)
    assert "11 actions, 114 markers" in lines[0]
    quiet = run_cli("build", "--blend", SAMPLE, "--quiet")
    assert quiet.returncode == 0 and not _progress_lines(quiet), quiet.stderr
