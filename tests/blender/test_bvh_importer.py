"""The add-on's own BVH import against Blender's importer, on real capture:
the same armature, the same markers and strips, and every joint at every
frame where Blender's importer puts it."""
import importlib

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

TOL_M = 1e-4   # 0.1 mm


def _imported(bvh_import, folder, importer):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    result = bvh_import.import_bvh(scene, folder, keyposes=folder / "keyposes.json", importer=importer)
    obj = result.armature
    names = [b.name for b in obj.data.bones]
    bones = {b.name: (b.parent.name if b.parent else None, b.use_connect,
                      np.array(b.matrix_local), np.array(b.head_local), np.array(b.tail_local))
             for b in obj.data.bones}
    modes = {pb.name: pb.rotation_mode for pb in obj.pose.bones}
    heads = np.empty((scene.frame_end - scene.frame_start + 1, len(names), 3))
    for i, frame in enumerate(range(scene.frame_start, scene.frame_end + 1)):
        scene.frame_set(frame)
        mw = np.array(obj.matrix_world)
        local = np.array([tuple(obj.pose.bones[n].head) for n in names])
        heads[i] = local @ mw[:3, :3].T + mw[:3, 3]
    return {
        "result": result, "names": names, "bones": bones, "modes": modes, "heads": heads,
        "markers": sorted((m.name, m.frame) for m in scene.timeline_markers),
        "fps": (scene.render.fps, scene.render.fps_base), "range": (scene.frame_start, scene.frame_end),
        "object": obj.name, "objects": sorted(o.name for o in bpy.data.objects),
        "actions": sorted(a.name for a in bpy.data.actions),
    }


@pytest.fixture(scope="module")
def both(addon_module, fight_dir):
    bvh_import = importlib.import_module(addon_module.__name__ + ".bvh_import")
    ours = _imported(bvh_import, fight_dir, 'KEYPOSE')
    blenders = _imported(bvh_import, fight_dir, 'BLENDER')
    bpy.ops.wm.read_homefile(use_empty=True)
    return ours, blenders


def test_every_joint_at_every_frame_matches_blenders_importer(both):
    ours, blenders = both
    assert ours["names"] == blenders["names"]
    assert ours["heads"].shape == blenders["heads"].shape and ours["heads"].shape[0] == 2632
    gap = np.linalg.norm(ours["heads"] - blenders["heads"], axis=-1)
    assert gap.max() < TOL_M, f"largest joint gap {gap.max() * 1000:.4f} mm"
    # the check is not vacuous: the capture moves
    assert np.ptp(ours["heads"][:, 1], axis=0).max() > 1.0


def test_the_same_armature_markers_strips_and_scene(both):
    ours, blenders = both
    for name, (parent, connect, matrix, head, tail) in blenders["bones"].items():
        o_parent, o_connect, o_matrix, o_head, o_tail = ours["bones"][name]
        assert (o_parent, o_connect) == (parent, connect), name
        np.testing.assert_allclose(o_matrix, matrix, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(o_head, head, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(o_tail, tail, atol=1e-6, err_msg=name)
    assert ours["modes"] == blenders["modes"]
    assert ours["markers"] == blenders["markers"] and len(ours["markers"]) == 114
    assert ours["result"].strips == blenders["result"].strips
    assert ours["result"].actions == blenders["result"].actions
    assert (ours["fps"], ours["range"], ours["object"]) == (blenders["fps"], blenders["range"], blenders["object"])
    # one armature left, one action per clip, nothing else
    assert ours["objects"] == blenders["objects"] == ["bandai_fight"]
    assert ours["actions"] == blenders["actions"] and len(ours["actions"]) == 11
    assert (ours["result"].importer, blenders["result"].importer) == ("KEYPOSE", "BLENDER")


@pytest.mark.parametrize("among", [0, 10], ids=["alone", "8th of 11 (parsed ahead)"])
def test_a_file_the_strict_reader_refuses_names_the_other_importer(addon_module, clean_scene, tmp_path, fight_dir,
                                                                   among):
    bvh_import = importlib.import_module(addon_module.__name__ + ".bvh_import")
    text = (fight_dir / "dataset-1_kick_normal_001.bvh").read_text()
    lines = text.splitlines()
    lines[-3] = lines[-3].replace(lines[-3].split()[4], "1.0e", 1)  # a damaged number near the end
    broken = tmp_path / "g_broken.bvh"
    broken.write_text("\n".join(lines) + "\n")
    # among other takes the broken one is read by the second process (core/read_ahead.py)
    # while the takes before it are keyed: its error must still stop the import
    others = sorted(fight_dir.glob("*.bvh"))[:among]
    for i, path in enumerate(others):
        (tmp_path / f"{'a' if i < 7 else 'z'}{i:02d}.bvh").symlink_to(path)
    before = (len(bpy.data.objects), len(bpy.data.actions))
    with pytest.raises(ValueError) as err:
        bvh_import.import_bvh(clean_scene, [tmp_path] if among else [broken])
    message = str(err.value)
    assert "g_broken.bvh" in message and "'1.0e'" in message
    assert "Importer: Blender" in message and "--importer blender" in message
    assert (len(bpy.data.objects), len(bpy.data.actions)) == before, "nothing stays after a refused import"


# ---------------------------------------------------------------------------
# reading the import back at scale: the shortcuts give what the plain path gives
# ---------------------------------------------------------------------------
def _mod(addon_module, name):
    return importlib.import_module(f"{addon_module.__name__}.{name}")


def test_imported_actions_have_one_slot_the_strip_plays(addon_module, clean_scene, fight_dir):
    """4.4+: each clip's action has exactly its writer's slot (no empty
    "Legacy Slot"), so ``object_slot`` answers without scanning the strips,
    and it is the slot the clip's strip plays."""
    compat = _mod(addon_module, "compat")
    if not compat.SLOTTED_ACTIONS:
        pytest.skip("no action slots before Blender 4.4")
    result = _mod(addon_module, "bvh_import").import_bvh(clean_scene, fight_dir, importer='KEYPOSE')
    obj = result.armature
    strips = {s.action.name: s for s in obj.animation_data.nla_tracks[0].strips}
    assert len(strips) == 11
    for name in result.actions:
        action = bpy.data.actions[name]
        assert len(action.slots) == 1, [s.identifier for s in action.slots]
        assert compat.object_slot(obj, action) == strips[name].action_slot == action.slots[0]
        assert len(compat.action_fcurves(action, obj)) == 22 * 6


def test_markers_map_the_same_through_the_strip_index(addon_module, clean_scene, fight_dir):
    """``nla.StripIndex`` (one pass over the strips for all markers) maps every
    frame -- on strips, on their ends, between and outside them, on a muted
    strip and one the user excluded -- as the per-frame scan of every strip."""
    scene_read, nla = _mod(addon_module, "scene_read"), _mod(addon_module, "nla")
    result = _mod(addon_module, "bvh_import").import_bvh(clean_scene, fight_dir, importer='KEYPOSE')
    obj = result.armature
    strips = list(obj.animation_data.nla_tracks[0].strips)
    strips[3].mute = True
    usable = {bpy.data.actions[n] for n in result.actions[1:]}      # the first clip excluded
    frames = [-3.0, 0.0, 0.5, clean_scene.frame_end + 4.0]
    for s in strips:
        frames += [s.frame_start - 0.5, s.frame_start, s.frame_start + 7.25, s.frame_end, s.frame_end + 0.5]
    index = nla.StripIndex(obj.animation_data)
    seen = set()
    for frame in frames:
        plain = scene_read._playing_at(obj, frame, usable)
        assert scene_read._playing_at(obj, frame, usable, index) == plain, frame
        seen.add((plain[0] is None, plain[2] is None))
    assert seen == {(False, True), (True, True), (True, False)}    # found, nothing there, excluded clip


def test_read_action_is_the_per_bone_reading(addon_module, clean_scene, fight_dir):
    """The read converts all bones of one rotation mode at once: every bone
    still gets scipy's quaternions of its own F-curves, evaluated by Blender."""
    from scipy.spatial.transform import Rotation
    scene_read = _mod(addon_module, "scene_read")
    result = _mod(addon_module, "bvh_import").import_bvh(clean_scene, fight_dir, importer='KEYPOSE')
    obj = result.armature
    action = bpy.data.actions[result.actions[2]]
    names = scene_read.bone_order(obj)
    rot, trans, first = scene_read.read_action(action, obj, names)
    frames = range(first, first + rot.shape[0])
    curves = scene_read.bone_curves(action, obj)
    for j, name in enumerate(names):
        mode = obj.pose.bones[name].rotation_mode
        xyz = np.array([[curves[(name, "rotation_euler")][i].evaluate(f) for i in range(3)] for f in frames])
        want = Rotation.from_euler(mode.lower(), xyz[:, ["XYZ".index(a) for a in mode]]).as_quat()
        np.testing.assert_allclose(rot[:, j], want, rtol=0, atol=1e-12, err_msg=name)
        if not obj.data.bones[name].use_connect:
            loc = np.array([[curves[(name, "location")][i].evaluate(f) for i in range(3)] for f in frames])
            np.testing.assert_allclose(trans[:, j], loc, rtol=0, atol=1e-12, err_msg=name)
    assert np.ptp(rot, axis=0).max() > 0.5


def test_the_build_reads_the_import_keys_as_it_reads_the_curves(addon_module, clean_scene, fight_dir):
    """After the add-on's import the CLI's build reads the keys as written
    (``ImportResult.keyed``) instead of the F-curves: the same database to
    the bit (rows, key poses, warnings), and the keys really are what is read."""
    scene_read = _mod(addon_module, "scene_read")
    result = _mod(addon_module, "bvh_import").import_bvh(clean_scene, fight_dir, keyposes=fight_dir / "keyposes.json",
                                                         importer='KEYPOSE')
    obj = result.armature
    assert sorted(result.keyed) == sorted(result.actions)
    plain = scene_read.read_scene(clean_scene, obj)
    keyed = dict(result.keyed)
    kept = scene_read.read_scene(clean_scene, obj, keyed=keyed)
    assert not keyed                    # each entry taken out once read: freed before the graph
    assert len(plain.db.clips) == len(kept.db.clips) == 11
    for a, b in zip(plain.db.clips, kept.db.clips):
        assert (a.name, a.first_frame, a.fps) == (b.name, b.first_frame, b.fps)
        assert np.array_equal(a.rotations, b.rotations) and np.array_equal(a.translations, b.translations), a.name
    assert [(k.clip, k.row, k.type, k.label) for k in plain.db.key_poses] == \
           [(k.clip, k.row, k.type, k.label) for k in kept.db.key_poses]
    assert len(kept.db.key_poses) == 114 and plain.warnings == kept.warnings
    # not vacuous: a changed kept value shows in the read (so the keys, not the curves, were read)
    name = plain.db.clips[4].name
    hips = result.keyed[name].curves[("Hips", "location")][0]
    hips[10] += 1.0
    moved = scene_read.read_scene(clean_scene, obj, keyed=dict(result.keyed))
    j = plain.db.skeleton.names.index("Hips")
    assert moved.db.clips[4].translations[10, j, 0] == pytest.approx(plain.db.clips[4].translations[10, j, 0] + 1.0)
    # keys that do not cover the frames to read are not used
    result.keyed[name].n -= 1
    again = scene_read.read_scene(clean_scene, obj, keyed=dict(result.keyed))
    assert np.array_equal(again.db.clips[4].translations, plain.db.clips[4].translations)
