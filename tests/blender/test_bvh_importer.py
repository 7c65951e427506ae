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


def test_a_file_the_strict_reader_refuses_names_the_other_importer(addon_module, clean_scene, tmp_path, fight_dir):
    bvh_import = importlib.import_module(addon_module.__name__ + ".bvh_import")
    text = (fight_dir / "dataset-1_kick_normal_001.bvh").read_text()
    lines = text.splitlines()
    lines[-3] = lines[-3].replace(lines[-3].split()[4], "1.0e", 1)  # a damaged number near the end
    broken = tmp_path / "broken.bvh"
    broken.write_text("\n".join(lines) + "\n")
    before = (len(bpy.data.objects), len(bpy.data.actions))
    with pytest.raises(ValueError) as err:
        bvh_import.import_bvh(clean_scene, [broken])
    message = str(err.value)
    assert "broken.bvh" in message and "'1.0e'" in message
    assert "Importer: Blender" in message and "--importer blender" in message
    assert (len(bpy.data.objects), len(bpy.data.actions)) == before, "nothing stays after a refused import"
