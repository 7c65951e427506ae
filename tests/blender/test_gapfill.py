"""Continue and Fill on the real fight set: from the playhead of a hand-keyed
action that is not in the graph to a key pose, and a 30-frame gap filled
between two frames of an action."""
import importlib
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import test_integration  # noqa: E402
from test_integration import open_fight, source_checksum  # noqa: E402

MM = 1e-3
# scene frames of the imported fight set whose poses become the hand keys
SOURCE_FRAMES = (40, 300, 620, 900)
KEY_FRAMES = (1, 9, 17, 48)


@pytest.fixture(scope="module")
def fight_blend(tmp_path_factory, addon_module, fight_dir):
    """The fight set imported once and saved (a fixture of this module: bpy 4.2
    crashes at exit when test modules share a module-scoped fixture object)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    test_integration.import_fight(fight_dir)
    saved = tmp_path_factory.mktemp("fight_gapfill") / "fight.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(saved), copy=True)
    return saved


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}")
            for m in ("compat", "scene_read", "cache", "pipeline", "gapfill_ops", "core.quality", "core.alignment")}


def hand_key(scene, obj, mods):
    """A new action with a few keys on every bone (poses copied from the
    fight set's NLA layout), made the active action and left out of the graph."""
    scene_read, gapfill_ops = mods["scene_read"], mods["gapfill_ops"]
    names = scene_read.bone_order(obj)
    poses = gapfill_ops.evaluated_pose(scene, obj, names, SOURCE_FRAMES)
    if obj.animation_data.action is not None:
        obj.animation_data.action = None
    from mathutils import Quaternion
    for i, f in enumerate(KEY_FRAMES):
        for j, name in enumerate(names):
            pb = obj.pose.bones[name]
            x, y, z, w = poses.rotations[i, j]
            q = Quaternion((w, x, y, z))
            if pb.rotation_mode == 'QUATERNION':
                pb.rotation_quaternion = q
                pb.keyframe_insert("rotation_quaternion", frame=f)
            else:
                pb.rotation_euler = q.to_euler(pb.rotation_mode)
                pb.keyframe_insert("rotation_euler", frame=f)
            if not obj.data.bones[name].use_connect:
                pb.location = poses.translations[i, j]
                pb.keyframe_insert("location", frame=f)
    action = obj.animation_data.action
    action.name = "HandKeyed"
    # not a source of the graph
    for item in scene.keypose.actions:
        if item.action == action:
            item.include = False
    return action, names


def heads(scene, obj, names, frame):
    scene.frame_set(frame)
    mw = obj.matrix_world
    return np.array([tuple(mw @ obj.pose.bones[n].head) for n in names])


def action_heads(scene, obj, names, action, frame, mods):
    """World bone heads of ``action`` alone at ``frame`` (the strip's own pose)."""
    compat = mods["compat"]
    ad = obj.animation_data
    keep = ad.action
    mute = [(t, t.mute) for t in ad.nla_tracks]
    for t, _ in mute:
        t.mute = True
    compat.assign_action(obj, action)
    try:
        return heads(scene, obj, names, frame)
    finally:
        compat.assign_action(obj, keep) if keep is not None else setattr(ad, "action", None)
        for t, m in mute:
            t.mute = m


def _body(obj, names):
    # the imported fight set's joint_Root stays at rest in a result: compare the body below it
    return [j for j, n in enumerate(names) if n != "joint_Root"]


def test_from_playhead_of_a_hand_keyed_action_to_a_key_pose(mods, fight_blend):
    scene, obj = open_fight(fight_blend)
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    hand, names = hand_key(scene, obj, mods)
    before = source_checksum(mods["compat"], [hand], scene)
    playhead = KEY_FRAMES[2]
    start_pose = heads(scene, obj, names, playhead)
    cs = scene.keypose_continue
    cs.end_kind, cs.end_key, cs.output, cs.frames = 'KEY_POSE', "punch", 'NLA', 0
    assert bpy.ops.keypose.generate_from_playhead() == {'FINISHED'}
    entry = mods["cache"].get(obj)
    assert "HandKeyed" not in [c.name for c in entry.db.clips]
    report = json.loads(scene.keypose.last_report)
    strip = next(s for t in obj.animation_data.nla_tracks for s in t.strips if s.action.name == report["action"])
    assert int(round(strip.frame_start)) == playhead + 1
    first = action_heads(scene, obj, names, strip.action, playhead + 1, mods)
    body = _body(obj, names)
    p99 = mods["core.quality"].source_stats(entry.db)["source_jump_p99_m"]
    jump = np.linalg.norm(first[body] - start_pose[body], axis=-1).max()
    assert jump < p99, f"the strip's first frame jumps {jump:.3f} m from the playhead pose (p99 {p99:.3f})"
    # it ends on the punch key pose (wherever that lands on the floor)
    last = action_heads(scene, obj, names, strip.action, int(round(strip.frame_end)), mods)
    k = mods["pipeline"].resolve_key(entry, "punch")
    kp = entry.db.key_poses[k]
    want = entry.db.positions(kp.clip)[kp.row][body]
    al = mods["core.alignment"]
    _d, th, x0, z0 = al.posture_distance(last[body], want, np.ones(len(body)), up=entry.db.up)
    assert np.abs(al.apply_floor_transform(want, th, x0, z0, up=entry.db.up) - last[body]).max() < MM
    # the hand-keyed source is unchanged
    assert source_checksum(mods["compat"], [hand], scene) == before


def test_fill_a_30_frame_gap_between_two_frames(mods, fight_blend):
    scene, obj = open_fight(fight_blend)
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    hand, names = hand_key(scene, obj, mods)
    a, b = KEY_FRAMES[2], KEY_FRAMES[3] + 0
    b = a + 31                                 # 30 frames strictly between
    want_a, want_b = heads(scene, obj, names, a), heads(scene, obj, names, b)
    cs = scene.keypose_continue
    cs.output, cs.use_preview_range, cs.gap_start, cs.gap_end = 'APPEND', False, a, b
    assert bpy.ops.keypose.fill_gap() == {'FINISHED'}
    result = obj.animation_data.action
    assert result != hand and mods["scene_read"].is_generated(result)
    report = json.loads(result[mods["scene_read"].REPORT_PROP])
    assert report["gap_frames"] == 30 and report["frames"] == 31
    body = _body(obj, names)
    got = {f: heads(scene, obj, names, f)[body] for f in (a, a + 1, b - 1, b)}
    assert np.abs(got[a] - want_a[body]).max() < MM
    assert np.abs(got[b] - want_b[body]).max() < MM
    entry = mods["cache"].get(obj)
    p99 = mods["core.quality"].source_stats(entry.db)["source_jump_p99_m"]
    assert np.linalg.norm(got[a + 1] - got[a], axis=-1).max() < p99
    assert np.linalg.norm(got[b] - got[b - 1], axis=-1).max() < p99
    # the source keeps its keys; the gap in the new action has a key on every frame
    assert sorted(int(round(k.co[0])) for k in mods["compat"].action_fcurves(hand, obj)[0].keyframe_points) == \
        list(KEY_FRAMES)
    fc = mods["compat"].action_fcurves(result, obj)[0]
    frames = {int(round(k.co[0])) for k in fc.keyframe_points}
    assert set(range(a + 1, b)) <= frames
    # the default fill is the candidates' agreed motion; One Take plays the best one as captured
    assert report["consensus"]["candidates"] > 1 and 0.0 < report["consensus"]["share"] <= 1.0
    obj.animation_data.action = hand
    cs.fill_style = 'PLAYED'
    assert bpy.ops.keypose.fill_gap() == {'FINISHED'}
    played = obj.animation_data.action
    assert played not in (hand, result) and json.loads(played[mods["scene_read"].REPORT_PROP])["consensus"] is None
    assert np.abs(heads(scene, obj, names, b)[body] - want_b[body]).max() < MM
    # the takes' mirror images join the search by default (Blender's imported rig has rolled bones);
    # switched off, the fill comes from the takes as they are, and ends as exactly
    assert report["mirrored_motion"] is True and "warnings" not in report
    obj.animation_data.action = hand
    cs.fill_style, cs.use_mirror = 'AGREED', False
    assert bpy.ops.keypose.fill_gap() == {'FINISHED'}
    plain = json.loads(obj.animation_data.action[mods["scene_read"].REPORT_PROP])
    assert plain["mirrored_motion"] is False
    assert all("(mirrored)" not in s["clip"] for s in plain["segments"])
    assert np.abs(heads(scene, obj, names, b)[body] - want_b[body]).max() < MM


def test_mirrored_takes_built_in_a_worker_thread_once(mods, fight_blend):
    """The panel's first fill builds the mirrored takes in a worker thread
    (Entry.start_mirror); the fill then uses that build instead of repeating
    it, a new Build waits for it, and a cancelled one leaves nothing behind."""
    from importlib import import_module
    Progress = import_module(mods["cache"].__name__.rsplit(".", 1)[0] + ".core.progress").Progress
    scene, obj = open_fight(fight_blend)
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    cache = mods["cache"]
    entry = cache.get(obj)
    stopped = Progress()
    stopped.cancel()                       # Esc before the first block of work
    worker = entry.start_mirror(stopped)
    worker.join(60)
    assert not worker.is_alive() and "mirror" not in entry.derived
    progress = Progress()
    worker = entry.start_mirror(progress)
    assert worker is not None and entry.start_mirror(progress) is worker    # one build at a time
    assert not cache.wait_for_workers(0) or "mirror" in entry.derived      # a Build waits for it
    worker.join(120)
    assert "mirror" in entry.derived and progress.fraction > 0.0
    db, graph, note = entry.derived["mirror"]
    assert note == "" and len(db.clips) == 2 * len(entry.db.clips) and graph.n_nodes > entry.graph.n_nodes
    assert entry.start_mirror(progress) is None
    assert entry.fill_source(True)[1] is graph                             # used, not built again
    assert cache.wait_for_workers(0)


def test_fill_gap_errors_are_reported(mods, fight_blend):
    scene, obj = open_fight(fight_blend)
    cs = scene.keypose_continue
    cs.use_preview_range, cs.gap_start, cs.gap_end = False, 50, 51
    with pytest.raises(RuntimeError, match="nothing to fill"):
        bpy.ops.keypose.fill_gap()
    cs.end_kind, cs.end_key = 'KEY_POSE', "uppercut"
    with pytest.raises(RuntimeError, match="uppercut"):
        bpy.ops.keypose.generate_from_playhead()


def test_cli_fills_between_two_frames_of_an_action(tmp_path):
    from test_cli import ROOT as CLI_ROOT, error_lines, run_cli
    blend = CLI_ROOT / "sample_blends" / "fighter.blend"
    report = tmp_path / "r.json"
    proc = run_cli("generate", "--blend", blend, "--from-frame", "Fighter_take02:50",
                   "--to-frame", "Fighter_take02:81", "--report", report, "--quiet")
    assert proc.returncode == 0, proc.stderr
    motion = json.loads(report.read_text())["motions"][0]
    assert motion["frames"] == 31 and motion["from"] == "Fighter_take02:50"   # the 30 between + the end pose
    # the take is in the graph: its own frames fill the gap, nothing is averaged
    assert motion["consensus"]["candidates"] == 1 and motion["segments"][0]["clip"] == "Fighter_take02"
    proc = run_cli("generate", "--blend", blend, "--from-frame", "Fighter_take02:50",
                   "--to-frame", "Fighter_take02:81", "--fill", "played", "--report", report, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(report.read_text())["motions"][0]["consensus"] is None
    assert motion["mirrored_motion"] is True
    proc = run_cli("generate", "--blend", blend, "--from-frame", "Fighter_take02:50",
                   "--to-frame", "Fighter_take02:81", "--mirror", "off", "--report", report, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(report.read_text())["motions"][0]["mirrored_motion"] is False
    proc = run_cli("generate", "--blend", blend, "--from-frame", "Fighter_take02:50", "--to", "punch",
                   "--frames", "24", "--report", report, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(report.read_text())["motions"][0]["frames"] == 25
    proc = run_cli("generate", "--blend", blend, "--from-frame", "Nope:5", "--to", "punch")
    assert proc.returncode == 2 and error_lines(proc) == ["keypose: error: no action named 'Nope' (actions: "
                                                         + ", ".join(f"Fighter_take0{i}" for i in range(1, 8)) + ")"]


def test_continue_panel_hangs_under_the_main_panel_and_offers_both_buttons(clean_scene, mods):
    import types as _types

    from test_gui import Recorder, labels
    ops = mods["gapfill_ops"]
    registered = getattr(bpy.types, "KEYPOSE_PT_continue")
    assert registered.bl_parent_id == "KEYPOSE_PT_main" and registered.bl_category == "KeyPose"
    for cls in (ops.KEYPOSE_OT_generate_from_playhead, ops.KEYPOSE_OT_fill_gap):
        assert {'REGISTER', 'UNDO'} <= cls.bl_options and (cls.__doc__ or "").strip()
    scene = bpy.context.scene
    scene.keypose_continue.use_preview_range = False
    scene.keypose_continue.gap_start, scene.keypose_continue.gap_end = 10, 41
    log = []
    ops.KEYPOSE_PT_continue.draw(_types.SimpleNamespace(layout=Recorder(log, [])), bpy.context)
    assert "keypose.generate_from_playhead" in [e[1] for e in log if e[0] == "operator"]
    assert "keypose.fill_gap" in [e[1] for e in log if e[0] == "operator"]
    assert "Fills frames 11..40 (30 frames)" in labels(log)
    assert "use_mirror" in [e[2] for e in log if e[0] == "prop"]
    # without an armature the operators say what to do instead of running
    assert not bpy.ops.keypose.fill_gap.poll()
