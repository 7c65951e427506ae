"""NLA tweak mode: tweaking a take (Tab in the NLA editor) changes nothing the
add-on reads, and writing the result as the active action says why it can't."""
import importlib
import pathlib

import pytest

bpy = pytest.importorskip("bpy")

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIGHTER = ROOT / "sample_blends" / "fighter.blend"


@pytest.fixture
def sample(clean_scene, addon_module):
    if not FIGHTER.exists():
        pytest.skip(f"{FIGHTER} missing (tools/make_sample_blend.py)")
    bpy.ops.wm.open_mainfile(filepath=str(FIGHTER))
    scene = bpy.context.scene
    scene.keypose.armature = bpy.data.objects["Fighter"]
    return scene, importlib.import_module(f"{addon_module.__name__}.scene_read")


def tweak(obj, strip_index):
    """Enter tweak mode on one take, as Tab in the NLA editor does."""
    ad = obj.animation_data
    track = ad.nla_tracks[0]
    ad.nla_tracks.active = track
    for s in track.strips:
        s.select = False
    strip = track.strips[strip_index]
    strip.select = True
    ad.use_tweak_mode = True
    assert ad.use_tweak_mode and ad.action == strip.action
    return strip


def key_poses(scene_read, scene, obj):
    data = scene_read.read_scene(scene, obj, actions=scene_read.armature_actions(obj))
    return sorted((data.actions[k.clip], k.row, k.label) for k in data.db.key_poses), data.warnings


def test_tweaking_a_take_keeps_every_key_pose_on_its_own_take(sample, addon_module):
    scene, scene_read = sample
    fingerprint = importlib.import_module(addon_module.__name__ + ".scene_fingerprint")
    obj = bpy.data.objects["Fighter"]
    settings = scene.keypose
    before, warnings = key_poses(scene_read, scene, obj)
    print_before = fingerprint.scene_fingerprint(scene, obj, settings)
    strip = tweak(obj, 2)                       # take03 starts at scene frame 621, action frame 1
    assert strip.frame_start > strip.action_frame_start + 100
    after, warnings_after = key_poses(scene_read, scene, obj)
    assert after == before and warnings_after == warnings
    assert len(before) == len(scene.timeline_markers)
    # the graph is not stale: entering tweak mode changed no input
    assert fingerprint.scene_fingerprint(scene, obj, settings) == print_before


def test_result_in_tweak_mode(sample):
    scene, _ = sample
    obj = bpy.data.objects["Fighter"]
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    tweaked = tweak(obj, 2).action
    actions_before = set(bpy.data.actions.keys())
    with pytest.raises(RuntimeError, match="NLA tweak mode.*NLA Strip"):
        bpy.ops.keypose.generate(from_key="stance", to_key="punch", output='ACTIVE')
    assert set(bpy.data.actions.keys()) == actions_before        # nothing half-written
    assert obj.animation_data.action == tweaked
    # as an NLA strip it works, tweak mode or not
    assert bpy.ops.keypose.generate(from_key="stance", to_key="punch", output='NLA') == {'FINISHED'}
    new = set(bpy.data.actions.keys()) - actions_before
    assert len(new) == 1
    strips = [s for t in obj.animation_data.nla_tracks for s in t.strips if s.action and s.action.name in new]
    assert len(strips) == 1


def test_nla_frames_both_ways_with_repeat_scale_mute_and_tweak(sample, addon_module):
    """A key pose's row maps to the scene frame its take plays it at, and
    back: through scale and repeat, past a muted track, in tweak mode."""
    scene, _ = sample
    nla = importlib.import_module(f"{addon_module.__name__}.nla")
    obj = bpy.data.objects["Fighter"]
    takes = obj.animation_data.nla_tracks[0]
    strip = takes.strips[2]
    name, a0 = strip.action.name, strip.action_frame_start
    strip.scale, strip.repeat = 2.0, 3.0
    action_frame = a0 + 7
    frame = nla.scene_frame(obj, name, action_frame)
    assert frame == strip.frame_start + 14                     # scale 2: twice as far into the strip
    assert nla.strip_action_frame(strip, frame) == action_frame
    length = (strip.action_frame_end - strip.action_frame_start) * strip.scale
    # the second repetition plays the same action frame again
    assert abs(nla.strip_action_frame(strip, frame + length) - action_frame) < 1e-6
    # with the takes' track muted, the copy on another track is what plays
    copy = obj.animation_data.nla_tracks.new().strips.new("copy", int(strip.frame_end) + 1000, strip.action)
    takes.mute = True
    assert nla.scene_frame(obj, name, action_frame) == copy.frame_start + 7
    takes.mute = False
    # in tweak mode the tweaked action plays through its strip, not as the active action
    tweak(obj, 2)
    assert nla.scene_frame(obj, name, action_frame) == frame
