"""compat.py on every supported Blender: the same calls give the same animation."""
import importlib

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.builders import bvh_text, make_armature  # noqa: E402


@pytest.fixture
def compat(addon_module):
    return importlib.import_module(addon_module.__name__ + ".compat")


def make_rig(name="Rig", bones=(("Root", None, (0, 0, 0), (0, 0, 1)), ("Arm", "Root", (0, 0, 1), (0, 1, 1)))):
    return make_armature(name, bones)


def write_keys(fc, frames, values):
    kp = fc.keyframe_points
    kp.add(len(frames))
    kp.foreach_set("co", np.column_stack([frames, values]).astype(np.float32).ravel())
    fc.update()


def test_new_action_assign_and_read_back(clean_scene, compat):
    obj = make_rig()
    action, writer = compat.new_action_for(obj, "Made")
    fc = writer.new('pose.bones["Arm"].location', 2, group="Arm")
    write_keys(fc, [1, 11], [0.0, 1.0])
    compat.assign_action(obj, action, writer.slot)
    clean_scene.frame_set(6)
    assert obj.pose.bones["Arm"].location[2] == pytest.approx(0.5, abs=1e-6)
    curves = compat.action_fcurves(action, obj)
    assert [(c.data_path, c.array_index) for c in curves] == [('pose.bones["Arm"].location', 2)]
    assert curves[0].group is not None and curves[0].group.name == "Arm"
    assert [c.data_path for c in compat.all_action_fcurves(action)] == ['pose.bones["Arm"].location']


def test_second_object_gets_its_own_slot_and_channels(clean_scene, compat):
    a = make_rig("A")
    b = make_rig("B")
    action, writer = compat.new_action_for(a, "ForA")
    write_keys(writer.new('pose.bones["Root"].location', 0), [1, 2], [3.0, 3.0])
    compat.assign_action(a, action, writer.slot)
    # nothing animates B: its F-curve list for an unrelated action on 4.4+ is
    # the first object slot (the one made for A), before 4.4 the whole action
    assert len(compat.action_fcurves(action, a)) == 1
    assert b.animation_data is None
    clean_scene.frame_set(1)
    assert a.pose.bones["Root"].location[0] == pytest.approx(3.0)
    assert b.pose.bones["Root"].location[0] == pytest.approx(0.0)


def test_nla_strip_plays_the_action_at_its_frame(clean_scene, compat):
    obj = make_rig()
    action, writer = compat.new_action_for(obj, "Strip")
    write_keys(writer.new('pose.bones["Root"].location', 1), [1, 5], [0.0, 4.0])
    strip = compat.add_nla_strip(obj, action, 101, track_name="KeyPose")
    assert strip.frame_start == pytest.approx(101)
    assert strip.action == action
    assert obj.animation_data.nla_tracks[0].name == "KeyPose"
    assert obj.animation_data.action is None
    clean_scene.frame_set(103)  # action frame 3 -> value 2
    assert obj.pose.bones["Root"].location[1] == pytest.approx(2.0, abs=1e-5)
    if compat.SLOTTED_ACTIONS:
        assert strip.action_slot == writer.slot


def test_bulk_interpolation_enum(clean_scene, compat):
    obj = make_rig()
    action, writer = compat.new_action_for(obj, "Interp")
    fc = writer.new('pose.bones["Root"].location', 0)
    write_keys(fc, [1, 2, 3], [0.0, 1.0, 0.0])
    items = [i.identifier for i in bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items]
    fc.keyframe_points.foreach_set("interpolation", [items.index("LINEAR")] * 3)
    assert [k.interpolation for k in fc.keyframe_points] == ["LINEAR"] * 3


def test_shader_names(compat):
    if bpy.app.version < (4, 0, 0):
        assert compat.shader_name("UNIFORM_COLOR") == "2D_UNIFORM_COLOR"
        assert compat.shader_name("IMAGE") == "2D_IMAGE"
    else:
        assert compat.shader_name("UNIFORM_COLOR") == "UNIFORM_COLOR"
        assert compat.shader_name("IMAGE") == "IMAGE"


TINY_BVH = bvh_text([("Hips", None, (0, 0, 0)), ("Spine", "Hips", (0, 10, 0))],
                    [[0, 90, 0, 0, 0, 0, 0, 0, 0], [0, 90, 5, 0, 0, 0, 0, 30, 0], [0, 90, 10, 0, 0, 0, 0, 60, 0]],
                    end_sites={"Spine": (0, 10, 0)})


def test_bvh_importer_runs_on_every_version(clean_scene, compat, tmp_path):
    # Debian 3.4.1's importer opens with mode 'rU', which Python 3.11 refuses.
    path = tmp_path / "tiny.bvh"
    path.write_text(TINY_BVH)
    compat.ensure_bvh_io()
    with compat.bvh_importer_fixed():
        assert bpy.ops.import_anim.bvh(filepath=str(path)) == {'FINISHED'}
    obj = bpy.context.object
    assert obj.type == 'ARMATURE' and set(obj.pose.bones.keys()) == {"Hips", "Spine"}
    assert obj.animation_data.action is not None
    assert len(compat.action_fcurves(obj.animation_data.action, obj)) == 6 + 3
