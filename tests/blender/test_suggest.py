"""Suggested key poses in Blender, on the real fight set: suggest, accept two,
reject one, undo; the markers, the map and the source actions."""
import importlib
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


@pytest.fixture
def mods(addon_module):
    base = addon_module.__name__
    return {m: importlib.import_module(f"{base}.{m}") for m in ("compat", "state", "suggest_ops")}


@pytest.fixture(scope="module")
def few_blend(tmp_path_factory, addon_module, fight_dir):
    """The fight set imported with 3 key poses of each type marked, saved."""
    table = json.loads((fight_dir / "keyposes.json").read_text())
    seen, few = {}, {}
    for name in sorted(table):
        for entry in table[name]:
            if seen.get(entry["type"], 0) < 3:
                seen[entry["type"]] = seen.get(entry["type"], 0) + 1
                few.setdefault(name, []).append(entry)
    tmp = tmp_path_factory.mktemp("suggest")
    (tmp / "few.json").write_text(json.dumps(few))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.keypose.import_bvh(directory=str(fight_dir), keyposes=str(tmp / "few.json")) == {'FINISHED'}
    path = tmp / "few.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _markers(scene):
    return sorted((m.name, m.frame) for m in scene.timeline_markers)


def _actions_checksum(compat):
    from test_integration import source_checksum
    actions = [a for a in bpy.data.actions if not a.name.startswith("KeyPose")]
    return source_checksum(compat, actions, type("S", (), {"timeline_markers": []})())


def _map_pixels(mods, scene):
    mods["state"].refresh_map(scene)
    img = bpy.data.images[mods["state"].MAP_IMAGE]
    px = np.empty(len(img.pixels), dtype=np.float32)
    img.pixels.foreach_get(px)
    return px


def test_suggest_accept_reject_undo(mods, few_blend, tmp_path):
    bpy.ops.wm.open_mainfile(filepath=str(few_blend))
    scene = bpy.context.scene
    holder = scene.keypose_suggest
    before = _markers(scene)
    assert len(before) == 24
    checksum = _actions_checksum(mods["compat"])

    assert bpy.ops.keypose.suggest_key_poses() == {'FINISHED'}
    n = len(holder.items)
    assert n > 50
    assert _markers(scene) == before                       # nothing marked without a click
    types = {it.type for it in holder.items}
    assert {"stance", "punch", "kick", "backward"} <= types
    frames = {m[1] for m in before}
    assert not frames & {it.frame for it in holder.items}  # no suggestion on a marked frame
    # a suggestion plays its action's row at its scene frame (strips laid out one after another)
    strips = {s.action.name: s for s in scene.keypose.armature.animation_data.nla_tracks[-1].strips}
    it = holder.items[0]
    assert it.frame == int(round(strips[it.action].frame_start + it.row))

    # the map shows them as rings: the picture differs from the one without
    assert bpy.ops.keypose.build_graph() == {'FINISHED'}
    shown = _map_pixels(mods, scene)
    holder.show_map = False
    hidden = _map_pixels(mods, scene)
    holder.show_map = True
    assert np.count_nonzero(np.abs(shown - hidden) > 0.05) > 100

    bpy.ops.ed.undo_push(message="before accepting")
    typed = sorted((i for i, it in enumerate(holder.items) if it.type != "unknown"),
                   key=lambda i: -holder.items[i].confidence)
    first, second = holder.items[typed[0]], holder.items[typed[1]]
    accepted = [(first.type, first.frame), (second.type, second.frame)]
    holder.index = typed[0]
    assert bpy.ops.keypose.accept_suggestion('EXEC_DEFAULT', True) == {'FINISHED'}
    i2 = next(i for i, it in enumerate(holder.items) if (it.type, it.frame) == accepted[1])
    assert bpy.ops.keypose.accept_suggestion('EXEC_DEFAULT', True, index=i2) == {'FINISHED'}
    after = _markers(scene)
    assert len(after) == 26 and len(holder.items) == n - 2
    new = sorted(set(after) - set(before), key=lambda m: m[1])
    from keypose_addon.core.database import key_pose_type
    assert sorted((key_pose_type(name), f) for name, f in new) == sorted(accepted)

    unknown = next(i for i, it in enumerate(holder.items) if it.type == "unknown")
    with pytest.raises(RuntimeError, match="has no type yet"):
        bpy.ops.keypose.accept_suggestion(index=unknown)
    gone = (holder.items[unknown].action, holder.items[unknown].row)
    assert bpy.ops.keypose.reject_suggestion('EXEC_DEFAULT', True, index=unknown) == {'FINISHED'}
    assert len(holder.items) == n - 3 and _markers(scene) == after
    assert gone not in {(it.action, it.row) for it in holder.items}

    assert bpy.ops.keypose.jump_to_suggestion(index=0) == {'FINISHED'}
    assert scene.frame_current == holder.items[0].frame

    # saved with the .blend
    path = tmp_path / "suggested.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene = bpy.context.scene
    holder = scene.keypose_suggest
    assert len(holder.items) == n - 3 and _markers(scene) == after

    # undo: the rejected one comes back, then the two markers go
    bpy.ops.wm.open_mainfile(filepath=str(few_blend))
    scene = bpy.context.scene
    holder = scene.keypose_suggest
    assert bpy.ops.keypose.suggest_key_poses() == {'FINISHED'}
    bpy.ops.ed.undo_push(message="suggested")
    typed = [i for i, it in enumerate(holder.items) if it.type != "unknown"][:2]
    for i in sorted(typed, reverse=True):
        assert bpy.ops.keypose.accept_suggestion('EXEC_DEFAULT', True, index=i) == {'FINISHED'}
    assert bpy.ops.keypose.reject_suggestion('EXEC_DEFAULT', True, index=0) == {'FINISHED'}
    assert len(_markers(bpy.context.scene)) == 26
    bpy.ops.ed.undo()
    assert len(bpy.context.scene.keypose_suggest.items) == n - 2
    bpy.ops.ed.undo()
    bpy.ops.ed.undo()
    scene = bpy.context.scene
    assert _markers(scene) == before
    assert len(scene.keypose_suggest.items) == n
    assert _actions_checksum(mods["compat"]) == checksum   # source actions never touched


def test_accept_above_confidence(mods, few_blend):
    bpy.ops.wm.open_mainfile(filepath=str(few_blend))
    scene = bpy.context.scene
    holder = scene.keypose_suggest
    assert bpy.ops.keypose.suggest_key_poses() == {'FINISHED'}
    sure = [(it.type, it.frame) for it in holder.items if it.confidence >= 0.9 and it.type != "unknown"]
    assert sure
    n_before = len(scene.timeline_markers)
    assert bpy.ops.keypose.accept_suggestions(min_confidence=0.9) == {'FINISHED'}
    assert len(scene.timeline_markers) == n_before + len(sure)
    assert all(it.confidence < 0.9 or it.type == "unknown" for it in holder.items)
    n_left = len(holder.items)
    assert bpy.ops.keypose.accept_suggestions(min_confidence=1.0) == {'CANCELLED'}   # nothing that sure
    assert len(holder.items) == n_left and len(scene.timeline_markers) == n_before + len(sure)


def test_suggest_needs_an_armature(clean_scene):
    with pytest.raises(RuntimeError):
        bpy.ops.keypose.suggest_key_poses()
