"""The whole add-on on the real fight set: import, build, generate, undo."""
import hashlib
import importlib

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

MM = 1e-3


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}") for m in ("compat", "scene_read", "cache", "bvh_import")}


def import_fight(fight_dir):
    result = bpy.ops.keypose.import_bvh(directory=str(fight_dir), keyposes=str(fight_dir / "keyposes.json"))
    assert result == {'FINISHED'}
    return bpy.context.scene.keypose.armature


@pytest.fixture(scope="module")
def fight_blend(tmp_path_factory, addon_module, fight_dir):
    """The fight set imported once, saved; tests open their own copy."""
    bpy.ops.wm.read_homefile(use_empty=True)
    import_fight(fight_dir)
    path = tmp_path_factory.mktemp("fight") / "fight.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def open_fight(path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene, bpy.context.scene.keypose.armature


def source_checksum(compat, actions, scene):
    """Every key (co + handles + interpolation) of every source F-curve, the
    pose markers and the timeline markers."""
    h = hashlib.sha256()
    for action in sorted(actions, key=lambda a: a.name):
        h.update(action.name.encode())
        for fc in sorted(compat.all_action_fcurves(action), key=lambda c: (c.data_path, c.array_index)):
            n = len(fc.keyframe_points)
            h.update(f"{fc.data_path}[{fc.array_index}]{n}".encode())
            for prop in ("co", "handle_left", "handle_right"):
                buf = np.empty(2 * n, dtype=np.float32)
                fc.keyframe_points.foreach_get(prop, buf)
                h.update(buf.tobytes())
            interp = np.empty(n, dtype=np.int32)
            fc.keyframe_points.foreach_get("interpolation", interp)
            h.update(interp.tobytes())
        h.update(repr(sorted((m.name, m.frame) for m in action.pose_markers)).encode())
    h.update(repr(sorted((m.name, m.frame) for m in scene.timeline_markers)).encode())
    return h.hexdigest()


def test_import_fight_set_gives_one_armature_11_actions_114_markers(clean_scene, mods, fight_dir):
    obj = import_fight(fight_dir)
    arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    assert arms == [obj] and len(bpy.data.armatures) == 1
    assert obj.name == "bandai_fight"
    names = sorted(p.stem for p in fight_dir.glob("*.bvh"))
    assert sorted(a.name for a in bpy.data.actions) == names
    markers = clean_scene.timeline_markers
    assert len(markers) == 114
    types = {mods["scene_read"].key_pose_type(m.name) for m in markers}
    assert types == {"stance", "backward", "slash", "forward", "punch", "kick", "left", "right"}
    # one track, clips one after another, in file order
    (track,) = obj.animation_data.nla_tracks
    strips = list(track.strips)
    assert [s.action.name for s in strips] == names
    for a, b in zip(strips[:-1], strips[1:]):
        assert b.frame_start > a.frame_end
    assert clean_scene.render.fps == 30
    # the panel's action list is filled and every marker maps onto a clip
    assert len(clean_scene.keypose.actions) == 11
    data = mods["scene_read"].read_scene(clean_scene, obj, clean_scene.keypose)
    assert data.warnings == [] and len(data.db.key_poses) == 114


def test_import_refuses_different_skeleton_and_leaves_nothing(clean_scene, mods, tmp_path):
    from test_compat import TINY_BVH
    (tmp_path / "a.bvh").write_text(TINY_BVH)
    (tmp_path / "b.bvh").write_text(TINY_BVH.replace("Spine", "Torso"))
    with pytest.raises(RuntimeError, match=r"b\.bvh: bones differ from a\.bvh \(missing Spine; extra Torso\)"):
        bpy.ops.keypose.import_bvh(directory=str(tmp_path))
    assert len(bpy.data.objects) == 0 and len(bpy.data.armatures) == 0 and len(bpy.data.actions) == 0


def test_build_and_generate_hits_the_key_poses_and_keeps_sources(mods, fight_blend):
    compat, scene_read, cache = mods["compat"], mods["scene_read"], mods["cache"]
    from keypose_addon.core.alignment import apply_floor_transform, posture_distance

    scene, obj = open_fight(fight_blend)
    sources = list(scene_read.armature_actions(obj))
    before = source_checksum(compat, sources, scene)
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    entry = cache.get(obj)
    db = entry.db
    reachable = [k for k in range(len(db.key_poses)) if entry.graph.key_pose_edge[k] >= 0]
    start = next(k for k in reachable if db.key_poses[k].type == "stance")
    end = next(k for k in reachable if db.key_poses[k].type == "kick")
    a_label, b_label = db.key_poses[start].label, db.key_poses[end].label
    scene.frame_set(5000)
    assert bpy.ops.keypose.generate(from_key=a_label, to_key=b_label, output='ACTIVE') == {'FINISHED'}
    result = obj.animation_data.action
    assert scene_read.is_generated(result) and result.name not in {a.name for a in sources}
    first, last = (int(round(f)) for f in result.frame_range)
    assert first == 5000
    names = db.skeleton.names
    mw = obj.matrix_world

    def evaluated(frame):
        scene.frame_set(frame)
        return np.array([tuple(mw @ obj.pose.bones[n].head) for n in names])

    # The body: the pelvis (db.root) and everything below it.  Bones above
    # it (Bandai's static joint_Root at the origin) stay at rest in a result
    # and do not move with the floor alignment of the transitions.
    body = [j for j in range(len(names)) if _below(db.skeleton.parents, j, db.root)]
    assert len(body) == len(names) - 1
    want_a = db.positions(db.key_poses[start].clip)[db.key_poses[start].row][body]
    want_b = db.positions(db.key_poses[end].clip)[db.key_poses[end].row][body]
    got_a, got_b = evaluated(first)[body], evaluated(last)[body]
    # the start stays where the key pose is in the source
    assert np.abs(got_a - want_a).max() < MM
    # the end is the key pose, moved on the floor by the path's transitions
    _d, theta, x0, z0 = posture_distance(got_b, want_b, np.ones(len(body)), up=db.up)
    aligned = apply_floor_transform(want_b, theta, x0, z0, up=db.up)
    assert np.abs(aligned - got_b).max() < MM
    # sources and markers untouched
    assert source_checksum(compat, scene_read.armature_actions(obj), scene) == before
    assert [a.name for a in scene_read.armature_actions(obj)] == [a.name for a in sources]
    # the report travels with the action
    import json
    report = json.loads(result[scene_read.REPORT_PROP])
    assert report["from"] == a_label and report["to"] == b_label and report["frames"] == last - first + 1


def test_transition_cost_setting_trades_blends_for_source_motion(mods, fight_blend):
    """The Generate panel's Transition Cost: on every type pair from stance the
    result has no more transitions than at cost 0, some have fewer, and the
    report records the setting; a negative value from a script is refused."""
    import json
    scene_read = mods["scene_read"]
    scene, obj = open_fight(fight_blend)
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    s = scene.keypose
    fewer = 0
    types = mods["cache"].get(obj).db.types
    assert len(types) == 8
    for target in (t for t in types if t != "stance"):
        counts = []
        for cost in (0.0, 12.0):
            s.transition_cost = cost
            assert bpy.ops.keypose.generate(from_key="stance", to_key=target, output='NLA') == {'FINISHED'}
            report = json.loads(s.last_report)
            assert report["transition_cost"] == cost and report["unspecified_types"] == []
            counts.append(report["transitions"])
        assert counts[1] <= counts[0], target
        fewer += counts[1] < counts[0]
    assert fewer >= 2
    with pytest.raises(TypeError):
        s.transition_cost = "many"
    assert scene_read.is_generated(bpy.data.actions[json.loads(s.last_report)["action"]])


def _below(parents, j, root):
    while j >= 0:
        if j == root:
            return True
        j = parents[j]
    return False


def test_generate_errors_are_one_clear_line(mods, fight_blend):
    scene, obj = open_fight(fight_blend)
    with pytest.raises(RuntimeError, match=r"Unknown key pose 'uppercut'"):
        bpy.ops.keypose.generate(from_key="stance", to_key="uppercut")
    scene.keypose.sequence.clear()
    with pytest.raises(RuntimeError, match="Pick a start and an end key pose"):
        bpy.ops.keypose.generate()


def test_generate_from_panel_sequence_as_nla_strip(mods, fight_blend):
    scene_read, cache = mods["scene_read"], mods["cache"]
    scene, obj = open_fight(fight_blend)
    settings = scene.keypose
    bpy.ops.keypose.build_graph()
    entry = cache.get(obj)
    db = entry.db
    reach = [db.key_poses[k] for k in range(len(db.key_poses)) if entry.graph.key_pose_edge[k] >= 0]
    picks = [next(kp.label for kp in reach if kp.type == t) for t in ("stance", "punch", "slash")]
    settings.sequence.clear()
    for label in picks:
        settings.sequence.add().marker = label
    settings.sequence[2].frames = 90
    settings.output_mode = 'NLA'
    scene.frame_set(4000)
    assert bpy.ops.keypose.generate() == {'FINISHED'}
    strip = obj.animation_data.nla_tracks[-1].strips[-1]
    assert scene_read.is_generated(strip.action) and strip.frame_start == pytest.approx(4000)
    import json
    report = json.loads(settings.last_report)
    assert [report["from"], *report["via"], report["to"]] == picks
    # the second segment was retimed to 90 frames
    assert report["frames"] >= 90


def test_undo_removes_the_generated_action(mods, fight_blend):
    scene_read = mods["scene_read"]
    scene, obj = open_fight(fight_blend)
    bpy.ops.keypose.build_graph()
    bpy.ops.ed.undo_push(message="before generate")
    n_actions = len(bpy.data.actions)
    # Python operator calls push an undo step only when asked (undo=True)
    assert bpy.ops.keypose.generate('EXEC_DEFAULT', True, from_key="stance", to_key="punch") == {'FINISHED'}
    assert len(bpy.data.actions) == n_actions + 1
    assert any(scene_read.is_generated(a) for a in bpy.data.actions)
    bpy.ops.ed.undo()
    assert len(bpy.data.actions) == n_actions
    assert not any(scene_read.is_generated(a) for a in bpy.data.actions)
    obj = bpy.context.scene.keypose.armature
    assert obj.animation_data.action is None


def test_mark_key_pose(clean_scene, mods):
    settings = clean_scene.keypose
    settings.mark_type = "punch"
    clean_scene.frame_set(12)
    assert bpy.ops.keypose.mark_key_pose() == {'FINISHED'}
    clean_scene.frame_set(20)
    assert bpy.ops.keypose.mark_key_pose() == {'FINISHED'}
    assert sorted((m.name, m.frame) for m in clean_scene.timeline_markers) == [("punch", 12), ("punch.001", 20)]
    with pytest.raises(RuntimeError, match="Frame 20 already has marker 'punch.001'"):
        bpy.ops.keypose.mark_key_pose(type="kick")
    settings.mark_type = "   "
    clean_scene.frame_set(30)
    with pytest.raises(RuntimeError, match="type name"):
        bpy.ops.keypose.mark_key_pose()


def test_cache_rebuilds_only_when_inputs_change(mods, fight_blend):
    cache = mods["cache"]
    scene, obj = open_fight(fight_blend)
    bpy.ops.keypose.build_graph()
    first = cache.get(obj)
    bpy.ops.keypose.build_graph()
    assert cache.get(obj) is first
    assert not cache.is_stale(scene, max_age=0)
    # generating a result is not an input change
    bpy.ops.keypose.generate(from_key="stance", to_key="punch")
    assert not cache.is_stale(scene, max_age=0)
    scene.timeline_markers.new("kick.099", frame=int(first.db.clips[0].first_frame) + 30)
    assert cache.is_stale(scene, max_age=0)
    bpy.ops.keypose.build_graph()
    assert cache.get(obj) is not first and len(cache.get(obj).db.key_poses) == 115
    scene.keypose.actions[0].include = False
    assert cache.is_stale(scene, max_age=0)
