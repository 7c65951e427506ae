"""Bad input gets a clear message, nothing the user made is ever lost.

Every case runs the real operators on a small synthetic scene (six bones,
two keyed actions as NLA strips, see _scene_guard.make_walker) and checks
(a) the exact, specific message or the correct handling and (b) that the
checksum of every source action's keys and of all markers is unchanged,
for operators that fail as well as for those that succeed.
"""
import contextlib
import importlib
import math
import pathlib

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import _scene_guard as guard  # noqa: E402

MM = 1e-3


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}")
            for m in ("compat", "scene_read", "cache", "pipeline", "bvh_import", "state")}


@pytest.fixture
def compat(mods):
    return mods["compat"]


@pytest.fixture
def scene(clean_scene, mods):
    mods["cache"].clear()
    yield clean_scene
    mods["cache"].clear()


@contextlib.contextmanager
def unchanged(compat):
    """The user's actions and markers are identical after the block, even when it raises."""
    before = guard.scene_checksum(compat)
    try:
        yield
    finally:
        assert guard.scene_checksum(compat) == before, "source actions or markers changed"


def op_error(compat, op, *args, match, **kwargs):
    """Run ``op``; it must fail with an ERROR report matching ``match`` and change nothing."""
    with unchanged(compat):
        with pytest.raises(RuntimeError, match=match) as info:
            op(*args, **kwargs)
    text = str(info.value)
    assert "Traceback" not in text and "Internal error" not in text, text
    return text


def op_ok(compat, op, *args, **kwargs):
    with unchanged(compat):
        assert op(*args, **kwargs) == {'FINISHED'}


def noise(seed=1, scale=0.05):
    rng = np.random.default_rng(seed)
    return lambda bone, chan, vals: vals + rng.normal(scale=scale, size=vals.shape)


def walker(compat, **kw):
    kw.setdefault("values_hook", noise())
    return guard.make_walker(compat, **kw)


def entry_of(mods, obj):
    entry = mods["cache"].get(obj)
    assert entry is not None
    return entry


# ---------------------------------------------------------------------------
# armature / actions
# ---------------------------------------------------------------------------
def test_no_armature_chosen_refuses_build_and_generate(scene, compat, mods):
    assert scene.keypose.armature is None
    for op in (bpy.ops.keypose.build_graph, bpy.ops.keypose.generate):
        assert not op.poll()
    op_error(compat, bpy.ops.keypose.build_graph, match=r"Choose an armature first \(KeyPose panel > Armature\)")
    op_error(compat, bpy.ops.keypose.generate, from_key="punch", to_key="kick", match=r"Choose an armature first")
    with pytest.raises(ValueError, match=r"Choose an armature first"):
        mods["pipeline"].build_for_scene(scene)


def test_object_that_is_not_an_armature_is_refused(scene, compat, mods):
    mesh = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    scene.collection.objects.link(mesh)
    bpy.context.view_layer.objects.active = mesh
    # Python can bypass the pointer's poll; the operators must still refuse
    scene.keypose.armature = mesh
    assert not bpy.ops.keypose.build_graph.poll() and not bpy.ops.keypose.generate.poll()
    op_error(compat, bpy.ops.keypose.build_graph, match=r"'Cube' is not an armature: choose an armature")
    with pytest.raises(ValueError, match=r"Choose an armature first"):
        mods["cache"].build(scene, mesh, scene.keypose)
    with pytest.raises(ValueError, match=r"Choose an armature first"):
        mods["scene_read"].read_scene(scene, mesh)


def test_armature_without_actions(scene, compat):
    obj = guard.make_armature()
    scene.keypose.armature = obj
    op_error(compat, bpy.ops.keypose.build_graph,
             match=r"No source actions: no included action animates the bones of 'Walker'")


def test_actions_keyed_for_other_bones(scene, compat):
    other = guard.make_armature("Other")
    guard.key_walk_action(other, compat, "OtherWalk")
    rig = guard.make_armature("Rig")
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode='EDIT')
    for eb in rig.data.edit_bones:
        eb.name = "X_" + eb.name
    bpy.ops.object.mode_set(mode='OBJECT')
    scene.keypose.armature = rig
    op_error(compat, bpy.ops.keypose.build_graph, match=r"No source actions: .* bones of 'Rig'")


def test_all_actions_excluded(scene, compat):
    obj, actions, _ = walker(compat)
    bpy.ops.keypose.sync_actions()
    for item in scene.keypose.actions:
        item.include = False
    op_error(compat, bpy.ops.keypose.build_graph, match=r"No source actions")


# ---------------------------------------------------------------------------
# markers
# ---------------------------------------------------------------------------
def test_no_markers_builds_the_graph_only(scene, compat, mods):
    """Build without key poses: the graph of the frames, a warning that says
    generating needs key poses, and Generate refusing with that message."""
    obj, _, _ = walker(compat, markers=())
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    assert not entry.db.key_poses and entry.maps[None] is None
    st = entry.graph.stats
    assert st["transitions"] > 0 and st["frames_kept"] > st["frames"] // 2, st
    assert entry.warnings[0].startswith("No key poses: the motion graph is built, but generating needs key poses")
    assert mods["state"].refresh_map(scene) is None       # nothing to draw on the map, and no error
    op_error(compat, bpy.ops.keypose.generate, from_key="punch", to_key="kick",
             match=r"No key poses: the motion graph is built, but generating needs key poses")


def test_one_marker_builds_and_generates_a_loop_back_to_it(scene, compat, mods):
    obj, _, _ = walker(compat, markers=((0, 40, "punch"),))
    op_ok(compat, bpy.ops.keypose.build_graph)
    assert len(entry_of(mods, obj).db.key_poses) == 1
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", to_key="punch")
    op_error(compat, bpy.ops.keypose.generate, from_key="punch", to_key="kick",
             match=r"Unknown key pose 'kick': not a marker name nor a type \(types: punch\)")


def test_one_type_only(scene, compat, mods):
    obj, _, _ = walker(compat, markers=((0, 30, "punch"), (0, 70, "punch.001"), (1, 50, "punch.002")))
    op_ok(compat, bpy.ops.keypose.build_graph)
    assert entry_of(mods, obj).db.types == ["punch"]
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", to_key="punch.002")


def test_marker_outside_every_action_and_strip_is_a_warning(scene, compat, mods):
    obj, _, _ = walker(compat, markers=guard.DEFAULT_MARKERS + ((0, 500, "kick.050"),))
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    assert entry.warnings == ["Marker 'kick.050' at frame 501 is outside every source action and NLA strip "
                              "of 'Walker'; ignored"]
    assert "kick.050" not in [kp.label for kp in entry.db.key_poses]
    op_error(compat, bpy.ops.keypose.generate, from_key="punch", to_key="kick.050",
             match=r"Unknown key pose 'kick.050'")


def test_two_markers_on_one_frame_keeps_one_and_says_which(scene, compat, mods):
    obj, _, starts = walker(compat)
    scene.timeline_markers.new("guard.077", frame=starts[0] + 20)     # where 'punch' is
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    assert entry.warnings == ["Markers 'guard.077' and 'punch' mark the same frame (21 of 'Walk0'); "
                              "using 'guard.077'"]
    labels = [kp.label for kp in entry.db.key_poses]
    assert "guard.077" in labels and "punch" not in labels


@pytest.mark.parametrize("name, why", [
    ("", "empty"), ("123", "numeric"), ("   ", "blank")])
def test_marker_names_without_a_type_are_warnings(scene, compat, mods, name, why):
    obj, _, starts = walker(compat)
    scene.timeline_markers.new(name, frame=starts[0] + 33)
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    assert entry.warnings == [f"Marker {name!r} at frame 34 has no key-pose type (name it like 'punch' or "
                              f"'punch.001'); ignored"]
    assert len(entry.db.key_poses) == len(guard.DEFAULT_MARKERS)


def test_very_long_and_non_ascii_marker_names(scene, compat, mods):
    long_name = "uppercut_" + "x" * 54           # Blender keeps 63 bytes
    obj, _, starts = walker(compat, markers=guard.DEFAULT_MARKERS + (
        (0, 36, long_name), (1, 40, "Schlag ü 漢字"), (1, 70, "пинок.002")))
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    assert entry.warnings == []
    assert set(entry.db.types) >= {long_name, "Schlag ü 漢字", "пинок"}
    op_ok(compat, bpy.ops.keypose.generate, from_key="Schlag ü 漢字", to_key="пинок")
    report = guard.report_of(obj.animation_data.action)
    assert (report["from"], report["to"]) == ("Schlag ü 漢字", "пинок.002")
    op_ok(compat, bpy.ops.keypose.generate, from_key=long_name, to_key="guard")
    # a name longer than Blender keeps is cut, not an error
    m = scene.timeline_markers.new("kick_" + "y" * 200, frame=starts[1] + 80)
    assert 0 < len(m.name.encode()) <= 63
    op_ok(compat, bpy.ops.keypose.build_graph)


# ---------------------------------------------------------------------------
# graph settings
# ---------------------------------------------------------------------------
def lost_scene(compat):
    # key poses in the last / first rows of a take cannot be left / reached
    return walker(compat, markers=guard.DEFAULT_MARKERS + ((0, 118, "kick.090"), (1, 1, "punch.090")))


def test_key_pose_lost_to_pruning_as_start_or_end(scene, compat, mods):
    obj, _, _ = lost_scene(compat)
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    lost = {entry.db.key_poses[k].label for k in entry.graph.lost_key_poses}
    assert lost == {"kick.090", "punch.090"}
    op_error(compat, bpy.ops.keypose.generate, from_key="kick.090", to_key="guard",
             match=r"key pose 'kick.090' is not on the graph after pruning; raise the threshold or pick "
                   r"another \(e.g. 'kick', same type; it can only end a motion")
    op_error(compat, bpy.ops.keypose.generate, from_key="guard", to_key="punch.090",
             match=r"key pose 'punch.090' is not on the graph after pruning; .*'punch.001'.* it can only "
                   r"start a motion")
    # where it still can: as the end / as the start
    op_ok(compat, bpy.ops.keypose.generate, from_key="guard", to_key="kick.090")
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch.090", to_key="guard")


def test_threshold_too_low_names_a_working_value(scene, compat, mods):
    obj, _, _ = walker(compat)
    settings = scene.keypose
    settings.auto_threshold = False
    settings.threshold = 1e-7
    settings.window = 8
    text = op_error(compat, bpy.ops.keypose.build_graph,
                    match=r"no transitions under threshold 1e-07 m\^2 per weighted point \(window 8\); "
                          r"the smallest local minimum is [0-9.e-]+; a threshold of [0-9.e-]+ or more")
    import re
    value = float(re.search(r"a threshold of ([0-9.e-]+) or more", text).group(1))
    settings.threshold = value
    op_ok(compat, bpy.ops.keypose.build_graph)
    assert entry_of(mods, obj).graph.stats["transitions"] > 0
    settings.threshold = 0.0
    op_error(compat, bpy.ops.keypose.build_graph, match=r"threshold must be a positive number")


def test_threshold_too_high_keeps_the_graph_bounded(scene, compat, mods):
    obj, _, _ = walker(compat)
    settings = scene.keypose
    settings.auto_threshold = False
    settings.threshold = 1000.0
    op_ok(compat, bpy.ops.keypose.build_graph)
    st = entry_of(mods, obj).graph.stats
    frames = st["frames"]
    # per-segment caps: linear in the frames whatever the threshold
    assert st["capped"] > 0
    assert st["transitions"] <= frames and st["edges"] <= 3 * frames
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", to_key="guard")


def test_window_longer_than_the_clips(scene, compat):
    walker(compat, clips=((12, 6.0, 0.0), (12, 8.0, 1.0)), markers=((0, 5, "punch"), (1, 6, "kick")))
    scene.keypose.window = 30
    op_error(compat, bpy.ops.keypose.build_graph, match=r"clips need at least 30 frames")


# ---------------------------------------------------------------------------
# key values
# ---------------------------------------------------------------------------
def _poke(bone, chan, value, row=30, col=1):
    base = noise()

    def hook(b, c, vals):
        vals = base(b, c, vals)
        if b == bone and c == chan:
            vals = vals.copy()
            vals[row, col] = value
        return vals
    return hook


@pytest.mark.parametrize("bone, chan, value, what", [
    ("ThighL", "rotation_quaternion", float("nan"), "rotation"),
    ("Hips", "location", float("inf"), "location"),
    ("Spine", "rotation_quaternion", float("-inf"), "rotation"),
], ids=["nan-rotation", "inf-location", "neg-inf-rotation"])
def test_nan_or_infinite_keys_name_action_bone_and_frame(scene, compat, bone, chan, value, what):
    walker(compat, values_hook=_poke(bone, chan, value))
    op_error(compat, bpy.ops.keypose.build_graph,
             match=rf"Action 'Walk0': bone '{bone}' has {what} values that are not finite numbers "
                   rf"\(NaN or infinite\) at frame 31")


def test_single_key_and_constant_curves(scene, compat, mods):
    obj, _, _ = walker(compat)
    # an extra action: one key on one curve, one constant curve: a 1-frame clip
    action, writer = compat.new_action_for(obj, "Pose")
    for bone, n in (("ThighL", 1), ("ShinL", 5)):
        fc = writer.new(f'pose.bones["{bone}"].rotation_quaternion', 0, bone)
        fc.keyframe_points.add(n)
        fc.keyframe_points.foreach_set("co", np.column_stack([np.arange(n) + 1.0, np.ones(n)]).astype(
            np.float32).ravel())
    action.use_fake_user = True
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    assert "Pose" in entry.data.actions
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", to_key="kick")


def test_single_key_action_alone_is_refused_clearly(scene, compat):
    obj = guard.make_armature()
    action, writer = compat.new_action_for(obj, "Still")
    fc = writer.new('pose.bones["ThighL"].rotation_quaternion', 0, "ThighL")
    fc.keyframe_points.add(1)
    fc.keyframe_points[0].co = (5.0, 1.0)
    compat.assign_action(obj, action, writer.slot)
    scene.keypose.armature = obj
    scene.timeline_markers.new("punch", frame=5)
    op_error(compat, bpy.ops.keypose.build_graph, match=r"clips need at least \d+ frames")


def test_mixed_rotation_modes_match_the_evaluated_pose(scene, compat, mods):
    modes = {"Hips": 'XYZ', "ThighL": 'ZXY', "ShinL": 'AXIS_ANGLE', "Spine": 'YZX', "ThighR": 'QUATERNION'}
    obj, _, _ = walker(compat, modes=modes)
    op_ok(compat, bpy.ops.keypose.build_graph)
    check_generated_endpoints(scene, obj, mods, "punch", "guard")


def check_generated_endpoints(scene, obj, mods, a, b):
    """Generate a > b; the first frame is key pose a exactly, in world space."""
    entry = entry_of(mods, obj)
    db = entry.db
    scene.frame_set(400)
    with unchanged(mods["compat"]):
        assert bpy.ops.keypose.generate(from_key=a, to_key=b, output='ACTIVE') == {'FINISHED'}
    result = obj.animation_data.action
    assert guard.is_generated(result)
    first = int(round(result.frame_range[0]))
    assert first == 400
    scene.frame_set(first)
    mw = obj.matrix_world
    got = np.array([tuple(mw @ obj.pose.bones[n].head) for n in db.skeleton.names])
    k = mods["pipeline"].resolve_key(entry, a)
    want = db.positions(db.key_poses[k].clip)[db.key_poses[k].row]
    assert np.abs(got - want).max() < MM
    return result


@pytest.mark.parametrize("scale, angle", [((2.0, 2.0, 2.0), 0.0), ((1.0, 1.0, 1.0), 70.0),
                                          ((0.5, 0.5, 0.5), -130.0)], ids=["scaled", "rotated", "both"])
def test_scaled_and_rotated_armature_objects(scene, compat, mods, scale, angle):
    obj, _, _ = walker(compat)
    obj.scale = scale
    obj.rotation_euler = (0.0, 0.0, math.radians(angle))
    obj.location = (1.5, -2.0, 0.0)
    bpy.context.view_layer.update()
    op_ok(compat, bpy.ops.keypose.build_graph)
    check_generated_endpoints(scene, obj, mods, "kick", "guard.001")


# ---------------------------------------------------------------------------
# memory
# ---------------------------------------------------------------------------
def test_oversized_input_is_refused_before_reading_with_the_estimate(scene, compat, mods, monkeypatch):
    scene_read = mods["scene_read"]
    obj, _, _ = walker(compat)
    monkeypatch.setenv("KEYPOSE_MEMORY_LIMIT_MB", "0.01")

    def no_read(*a, **k):
        raise AssertionError("the actions were read although the input is over the memory limit")

    monkeypatch.setattr(scene_read, "read_action", no_read)
    op_error(compat, bpy.ops.keypose.build_graph,
             match=r"Source motion too large: 240 frames x 6 bones needs about [0-9,.]+ MB, over the limit "
                   r"of 0 MB; exclude some actions")
    monkeypatch.undo()
    op_ok(compat, bpy.ops.keypose.build_graph)


def test_memory_estimate_matches_the_database(scene, compat, mods):
    from keypose_addon.core.database import estimate_database_bytes
    obj, _, _ = walker(compat)
    op_ok(compat, bpy.ops.keypose.build_graph)
    db = entry_of(mods, obj).db
    assert db.estimate_bytes() == estimate_database_bytes(240, 6)
    # the positions alone are part of it
    assert db.estimate_bytes() >= db.all_positions().nbytes


# ---------------------------------------------------------------------------
# BVH input
# ---------------------------------------------------------------------------
@pytest.fixture
def odd_dir(tmp_path):
    d = tmp_path / "mocap ü 漢字 folder"
    d.mkdir()
    return d


def tiny_bvh():
    from test_compat import TINY_BVH
    return TINY_BVH


@pytest.mark.parametrize("name, text, message", [
    ("empty", "", r"empty ü\.bvh: unexpected end of file \(expected 'HIERARCHY'\)"),
    ("garbage", "hello world\n", r"garbage ü\.bvh: line 1: expected 'HIERARCHY', found 'hello'"),
    ("binary", "\x00\x01\x02" * 400, r"binary ü\.bvh: line 1: expected 'HIERARCHY', found '.{1,200}'\.\.\."),
    ("header", None, r"header ü\.bvh: unexpected end of file \(expected 'MOTION'\)"),
    ("truncated", None, r"truncated ü\.bvh: motion data is truncated: header says 3 frames, found 1 complete"),
    ("halfway", None, r"halfway ü\.bvh: unexpected end of file"),
    ("nan", None, r"nan ü\.bvh: (line \d+: value 'nan' is not finite|motion data contains NaN)"),
], ids=["empty", "garbage", "binary", "header", "truncated", "halfway", "nan"])
def test_malformed_bvh_is_one_line_and_leaves_nothing(scene, compat, odd_dir, name, text, message):
    tiny = tiny_bvh()
    text = {"header": tiny.split("MOTION")[0], "truncated": tiny[:-40], "halfway": tiny[:len(tiny) // 2],
            "nan": tiny.replace("0 90 5 0", "0 90 nan 0")}.get(name, text)
    (odd_dir / f"{name} ü.bvh").write_text(text, encoding="utf-8")
    for how in ({}, {"scale_mode": 'CUSTOM', "scale": 0.01}):    # custom scale: no auto-detection read
        msg = op_error(compat, bpy.ops.keypose.import_bvh, directory=str(odd_dir), match=message, **how)
        assert len(msg.strip().splitlines()) == 1 and len(msg) < 400
        assert len(bpy.data.objects) == 0 and len(bpy.data.actions) == 0 and len(bpy.data.armatures) == 0


def test_bvh_with_a_different_skeleton_names_the_bones(scene, compat, odd_dir):
    tiny = tiny_bvh()
    (odd_dir / "a take.bvh").write_text(tiny)
    (odd_dir / "b take.bvh").write_text(tiny.replace("Spine", "Chest"))
    op_error(compat, bpy.ops.keypose.import_bvh, directory=str(odd_dir),
             match=r"b take\.bvh: bones differ from a take\.bvh \(missing Spine; extra Chest\)")
    assert len(bpy.data.objects) == 0 and len(bpy.data.actions) == 0


def test_bvh_empty_folder_and_missing_folder(scene, compat, odd_dir):
    op_error(compat, bpy.ops.keypose.import_bvh, directory=str(odd_dir), match=r"No \.bvh files in folder .*漢字")
    op_error(compat, bpy.ops.keypose.import_bvh, directory=str(odd_dir / "nope"), match=r"No such file or folder")


def test_bvh_paths_with_spaces_and_non_ascii_import(scene, compat, odd_dir, mods):
    (odd_dir / "take one ü.bvh").write_text(tiny_bvh())
    (odd_dir / "take two 漢.bvh").write_text(tiny_bvh())
    # an import adds user data (no checksum guard here), and only that
    assert bpy.ops.keypose.import_bvh(directory=str(odd_dir)) == {'FINISHED'}
    names = sorted(a.name for a in bpy.data.actions)
    assert names == ["take one ü", "take two 漢"]
    # the existing import is user data now: a failing second import leaves it alone
    bad = odd_dir / "bad"
    bad.mkdir()
    (bad / "x.bvh").write_text("HIERARCHY\nROOT")
    op_error(compat, bpy.ops.keypose.import_bvh, directory=str(bad), match=r"x\.bvh: unexpected end of file")
    assert sorted(a.name for a in bpy.data.actions) == names


# ---------------------------------------------------------------------------
# nothing lost: undo/redo, save/reload, determinism, kept results
# ---------------------------------------------------------------------------
def test_undo_and_redo_of_generate(scene, compat, mods):
    obj, _, _ = walker(compat)
    op_ok(compat, bpy.ops.keypose.build_graph)
    bpy.ops.ed.undo_push(message="before generate")
    before = guard.scene_checksum(compat)
    n = len(bpy.data.actions)
    assert bpy.ops.keypose.generate('EXEC_DEFAULT', True, from_key="punch", to_key="guard") == {'FINISHED'}
    assert len(bpy.data.actions) == n + 1
    name = next(a.name for a in bpy.data.actions if guard.is_generated(a))
    bpy.ops.ed.undo()
    assert len(bpy.data.actions) == n and not any(guard.is_generated(a) for a in bpy.data.actions)
    assert guard.scene_checksum(compat) == before
    bpy.ops.ed.redo()
    assert [a.name for a in bpy.data.actions if guard.is_generated(a)] == [name]
    assert guard.scene_checksum(compat) == before
    obj = bpy.data.objects["Walker"]
    assert obj.animation_data.action.name == name


def test_save_reload_generate_again_is_identical(scene, compat, mods, tmp_path):
    obj, _, _ = walker(compat)
    op_ok(compat, bpy.ops.keypose.build_graph)
    scene.frame_set(300)
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", via="kick.001", to_key="guard", output='NLA')
    first = next(a for a in bpy.data.actions if guard.is_generated(a))
    keys_a = guard.motion_keys(first, compat)
    report_a = guard.report_of(first)
    sums = guard.scene_checksum(compat)
    path = tmp_path / "dir with space ü" / "scène.blend"
    path.parent.mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    mods["cache"].clear()
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert guard.scene_checksum(compat) == sums
    # the result survives the reload
    kept = bpy.data.actions.get(report_a["action"])
    assert kept is not None and guard.is_generated(kept)
    scene = bpy.context.scene
    scene.frame_set(300)
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", via="kick.001", to_key="guard", output='NLA')
    results = [a for a in bpy.data.actions if guard.is_generated(a)]
    assert len(results) == 2
    second = next(a for a in results if a.name != report_a["action"])
    keys_b = guard.motion_keys(second, compat)
    assert keys_a.keys() == keys_b.keys()
    for k in keys_a:
        assert np.array_equal(keys_a[k], keys_b[k]), k
    report_b = guard.report_of(second)
    for k in ("frames", "segments", "transitions", "key_poses_passed"):
        assert report_a[k] == report_b[k], k


def test_settings_and_selections_survive_save_and_reload(scene, compat, mods, tmp_path):
    obj, _, _ = walker(compat)
    bpy.ops.keypose.sync_actions()
    s = scene.keypose
    s.window = 7
    s.auto_threshold = False
    s.threshold = 0.0321
    s.avoid_unspecified = False
    s.blend_frames = 5
    s.output_mode = 'NLA'
    s.map_type = "kick"
    s.mark_type = "Schlag ü"
    s.actions[1].include = False
    for label, frames in (("punch", 0), ("kick.001", 45), ("guard", 0)):
        item = s.sequence.add()
        item.marker, item.frames = label, frames
    path = tmp_path / "settings ü.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    s = bpy.context.scene.keypose
    assert s.armature is not None and s.armature.name == "Walker"
    assert (s.window, s.auto_threshold, s.avoid_unspecified, s.blend_frames, s.output_mode, s.map_type,
            s.mark_type) == (7, False, False, 5, 'NLA', "kick", "Schlag ü")
    assert s.threshold == pytest.approx(0.0321)
    assert [(it.action.name, it.include) for it in s.actions] == [("Walk0", True), ("Walk1", False)]
    assert [(it.marker, it.frames) for it in s.sequence] == [("punch", 0), ("kick.001", 45), ("guard", 0)]


def test_generated_actions_are_kept_without_users(scene, compat, mods, tmp_path):
    obj, _, _ = walker(compat)
    op_ok(compat, bpy.ops.keypose.build_graph)
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", to_key="guard", output='ACTIVE')
    op_ok(compat, bpy.ops.keypose.generate, from_key="kick", to_key="punch.001", output='NLA')
    results = [a for a in bpy.data.actions if guard.is_generated(a)]
    assert len(results) == 2 and all(a.use_fake_user for a in results)
    names = sorted(a.name for a in results)
    # unassign everything: results must still survive save/reload
    obj.animation_data.action = None
    for track in list(obj.animation_data.nla_tracks):
        if any(guard.is_generated(s.action) for s in track.strips):
            obj.animation_data.nla_tracks.remove(track)
    path = tmp_path / "kept.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert sorted(a.name for a in bpy.data.actions if guard.is_generated(a)) == names
    # the sources too (a replaced active source is kept as well)
    assert {"Walk0", "Walk1"} <= {a.name for a in bpy.data.actions}


def test_generate_replacing_an_active_source_keeps_it(scene, compat, mods, tmp_path):
    obj, actions, _ = walker(compat, layout="ACTIVE", markers=())
    for row, name in ((20, "punch"), (50, "kick"), (85, "guard")):
        scene.timeline_markers.new(name, frame=1 + row)
    actions[1].use_fake_user = False      # only the active one is read
    op_ok(compat, bpy.ops.keypose.build_graph)
    op_ok(compat, bpy.ops.keypose.generate, from_key="punch", to_key="guard", output='ACTIVE')
    assert guard.is_generated(obj.animation_data.action)
    path = tmp_path / "replaced.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    sums = guard.scene_checksum(compat)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert "Walk0" in bpy.data.actions
    assert guard.scene_checksum(compat) == sums


def test_mark_key_pose_on_a_taken_frame_changes_nothing(scene, compat):
    _, _, starts = walker(compat)
    scene.frame_set(starts[0] + 20)
    op_error(compat, bpy.ops.keypose.mark_key_pose, type="kick",
             match=r"Frame 21 already has marker 'punch': rename or delete it instead")
    scene.keypose.mark_type = "  "
    scene.frame_set(5)
    op_error(compat, bpy.ops.keypose.mark_key_pose, match=r"Give the key pose a type name")
    scene.frame_set(7)
    before = len(scene.timeline_markers)
    assert bpy.ops.keypose.mark_key_pose(type="Schlag ü") == {'FINISHED'}
    assert len(scene.timeline_markers) == before + 1
    assert any(m.name == "Schlag ü" and m.frame == 7 for m in scene.timeline_markers)


def test_generate_errors_do_not_touch_the_scene(scene, compat, mods):
    obj, _, _ = walker(compat)
    op_ok(compat, bpy.ops.keypose.build_graph)
    n = len(bpy.data.actions)
    op_error(compat, bpy.ops.keypose.generate, from_key="punch", to_key="", match=r"Give both From and To")
    op_error(compat, bpy.ops.keypose.generate, from_key="punch", to_key="uppercut",
             match=r"Unknown key pose 'uppercut'")
    scene.keypose.sequence.clear()
    op_error(compat, bpy.ops.keypose.generate, match=r"Pick a start and an end key pose first")
    assert len(bpy.data.actions) == n
    assert obj.animation_data.action is None


def test_key_pose_near_a_take_start_is_named_and_one_click_keeps_it(scene, compat, mods):
    """A marker 4 frames into a take, where a 6-frame transition window can
    never arrive before it: Build names it with the window that keeps it,
    the Lost Key Poses panel's button applies that window and rebuilds, and
    the key pose is then on the graph."""
    obj, _, _ = walker(compat, markers=guard.DEFAULT_MARKERS + ((1, 4, "guard.040"),))
    scene.keypose.window = 6
    op_ok(compat, bpy.ops.keypose.build_graph)
    entry = entry_of(mods, obj)
    q = entry.db.key_pose_index("guard.040", types=False)
    assert entry.graph.key_pose_edge[q] < 0
    line = [w for w in entry.warnings if "guard.040" in w]
    assert line and "too close to the start or end of its take" in line[0] and "window of 4 frames" in line[0]
    assert bpy.ops.keypose.keep_lost_key_poses.poll()
    op_ok(compat, bpy.ops.keypose.keep_lost_key_poses)
    assert scene.keypose.window == 4
    entry = entry_of(mods, obj)
    assert entry.graph.key_pose_edge[entry.db.key_pose_index("guard.040", types=False)] >= 0
    assert not [w for w in entry.warnings if "guard.040" in w]
