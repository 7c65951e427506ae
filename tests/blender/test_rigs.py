"""Production rigs: the add-on reads the motion Blender plays (IK legs,
constraints, an animated parent), not only the F-curves."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.blender import rigs  # noqa: E402

MM = 1e-3


@pytest.fixture
def mods(addon_module):
    return rigs.addon_modules(addon_module, ("scene_read", "compat", "cache", "pipeline", "scene_evaluate"))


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


def _curves(action, compat):
    """The channels (data paths) an action keys: a turned path moves a
    control in all three axes, so a channel counts, not its components."""
    return {fc.data_path for fc in compat.all_action_fcurves(action)}


def _push_to_nla(obj, compat):
    """The active source action becomes an NLA strip at frame 1 (so results
    on the track above play over it)."""
    ad = obj.animation_data
    action = ad.action
    track = ad.nla_tracks.new()
    track.name = "Sources"
    compat.add_nla_strip(obj, action, 1, track=track)
    ad.action = None
    return action


def _aligned_error(db, pose, k):
    """Largest joint distance between ``pose`` (J, 3) and key pose ``k`` after
    the best turn about the vertical and floor shift (the path's placement)."""
    from keypose_addon.core.alignment import apply_floor_transform, posture_distance

    target = db.key_pose_positions()[k]
    _, theta, x0, z0 = posture_distance(target, pose, db.joint_weights, up=db.up)
    moved = apply_floor_transform(pose, theta, x0, z0, up=db.up)
    return float(np.linalg.norm(moved - target, axis=1).max())


def test_ik_rig_result_keys_the_controls_and_plays_the_same_anywhere(clean_scene, mods):
    compat, pipeline = mods["compat"], mods["pipeline"]
    obj, _ = rigs.ik_walker(compat)
    source = _push_to_nla(obj, compat)
    _markers(clean_scene, [("stance", 8), ("stance.001", 38), ("stance.002", 68), ("stance.003", 98),
                           ("step", 23), ("step.001", 53), ("step.002", 83)])
    settings = clean_scene.keypose
    settings.armature = obj
    action, report, entry = pipeline.generate_for_scene(clean_scene, ["stance.001", "step.002"], mode='NLA',
                                                        start_frame=50)
    assert "evaluates" in report["reading"]
    keyed = _curves(action, compat)
    assert keyed and keyed <= _curves(source, compat), sorted(keyed - _curves(source, compat))
    assert not any('"Shin.' in path or '"Thigh.' in path for path in keyed)
    db = entry.db
    k0, k1 = db.key_pose_index("stance.001"), db.key_pose_index("step.002")
    strip = next(s for t in obj.animation_data.nla_tracks for s in t.strips if s.action == action)
    for start in (50, 400):
        strip.frame_end = start + (strip.frame_end - strip.frame_start)   # keep the length when moving
        strip.frame_start = start
        strip.frame_end = start + action.frame_range[1] - action.frame_range[0]
        first = rigs.evaluated_heads(clean_scene, obj, db.skeleton.names, int(strip.frame_start))
        last = rigs.evaluated_heads(clean_scene, obj, db.skeleton.names, int(round(strip.frame_end)))
        assert _aligned_error(db, first, k0) < 0.01, f"first frame at {start}"
        assert _aligned_error(db, last, k1) < 0.01, f"last frame at {start}"


def test_muted_source_track_is_still_read(clean_scene, mods):
    from tests.blender import _scene_guard as guard

    obj, actions, starts = guard.make_walker(mods["compat"], clean_scene)
    for track in obj.animation_data.nla_tracks:
        track.mute = True
    entry = mods["pipeline"].build_for_scene(clean_scene, obj)
    assert len(entry.db.key_poses) == len(guard.DEFAULT_MARKERS)
    # rows still map to the muted strips' scene frames
    kp = entry.db.key_poses[0]
    assert mods["pipeline"].scene_frame(entry, kp.clip, kp.row) == starts[kp.clip] + kp.row


def test_choosing_another_armature_lists_its_actions_at_once(clean_scene, mods):
    compat = mods["compat"]
    a, _ = rigs.ik_walker(compat)
    b, _, sway = rigs.parented_to_empty(compat)
    settings = clean_scene.keypose
    scene_read = mods["scene_read"]
    settings.armature = a
    assert [it.action.name for it in settings.actions] == [x.name for x in scene_read.armature_actions(a)]
    assert "IKWalk" in [it.action.name for it in settings.actions]
    settings.armature = b
    # (before slotted actions, 4.4, an action animates every armature with its bone names)
    assert [it.action.name for it in settings.actions] == [x.name for x in scene_read.armature_actions(b)]
    assert sway.name in [it.action.name for it in settings.actions]



def _key_scalar(action, obj, compat, path, values):
    """Key ``path`` (index 0) on every frame of an existing action, in the slot animating ``obj``."""
    if compat.SLOTTED_ACTIONS:
        fc = compat._channelbag(action, compat.object_slot(obj, action)).fcurves.new(path, index=0)
    else:
        fc = action.fcurves.new(path, index=0)
    frames = np.arange(1, len(values) + 1, dtype=np.float32)
    fc.keyframe_points.add(len(values))
    fc.keyframe_points.foreach_set("co", np.column_stack([frames, values]).astype(np.float32).ravel())
    fc.update()


def test_transition_between_takes_that_switch_the_rig_differently_is_told(clean_scene, mods, addon_module):
    """Two takes of the IK walker, the second with the left leg's IK switched
    off (its constraint influence keyed 0): a result blending one into the
    other blends the switch, which Blender does not play as the blend of
    the deform bones; the report says so (and names the bake) before writing."""
    from types import SimpleNamespace

    from keypose_addon.core.paths import Segment
    compat, pipeline = mods["compat"], mods["pipeline"]
    scene_controls = rigs.addon_modules(addon_module, ("scene_controls",))["scene_controls"]
    obj, walk = rigs.ik_walker(compat)
    held = walk.copy()
    held.name = "IKWalkHeld"
    held.use_fake_user = True
    path = 'pose.bones["Shin.L"].constraints["IK"].influence'
    for action, value in ((walk, 1.0), (held, 0.0)):
        _key_scalar(action, obj, compat, path, np.full(120, value))
    _markers(clean_scene, [("stance", 38), ("stance.001", 68)])
    held.pose_markers.new("kick").frame = 83
    settings = clean_scene.keypose
    settings.armature = obj
    scene_read = mods["scene_read"]
    scene_read.sync_actions(settings, obj)
    data = scene_read.read_scene(clean_scene, obj, settings)
    controls = data.controls
    assert (path, 0) in controls.scalars
    c_walk, c_held = data.actions.index("IKWalk"), data.actions.index("IKWalkHeld")
    across = SimpleNamespace(segments=[Segment("transition", c_walk, 30, 36, to_clip=c_held, to_start=40, to_end=46)])
    within = SimpleNamespace(segments=[Segment("transition", c_walk, 30, 36, to_clip=c_walk, to_start=60, to_end=66)])
    found = scene_controls.blended_switches(controls, [across])
    assert [(f[0], f[2], f[3]) for f in found] == [(path, "IKWalk", "IKWalkHeld")]
    assert scene_controls.blended_switches(controls, [within]) == []
    # generated across the two takes: the report (and the operator) tell it
    settings.auto_threshold = False
    settings.threshold = 0.05
    action, report, entry = pipeline.generate_for_scene(clean_scene, ["stance", "kick"])
    crossing = [s for s in report["segments"] if s.get("transition") and s["clip"] != s["to_clip"]]
    assert crossing, report["segments"]
    assert "Bake for KeyPose" in report.get("rig_warning", ""), report.get("rig_warning")


def test_continue_and_fill_refuse_an_evaluated_rig_before_searching(clean_scene, mods):
    # keys on deform bones that IK drives would not play: said before anything is built for the fill
    obj, action = rigs.ik_walker(mods["compat"])
    _markers(clean_scene, [("stance", 8), ("step", 23), ("stance.001", 38)])
    clean_scene.keypose.armature = obj
    cs = clean_scene.keypose_continue
    cs.use_preview_range, cs.gap_start, cs.gap_end = False, 10, 41
    with pytest.raises(RuntimeError, match="Continue and Fill cannot write its controls yet"):
        bpy.ops.keypose.fill_gap()
    entry = mods["cache"].get(obj)
    assert entry is not None and entry.derived == {}        # no mirrored graph was built for it
    assert obj.animation_data.action == action
