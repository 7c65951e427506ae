"""Bake for KeyPose: the motion Blender plays, keyed on a plain FK copy of the rig.

A rig whose motion Blender computes on top of the keys (constraints, IK,
drivers, an animated parent) can be baked once instead of being evaluated
at every build.  ``bake`` plays each source action alone, evaluates every
frame (``scene_evaluate.sample_matrices``, the evaluated reader's own
sampling) and keys the visual transforms of the deform bones (all bones
when none deforms) into NEW actions named ``"<action> (baked)"`` on a copy
of the rig, ``"<rig> (baked)"``:

* the same bones at the same rest, each below its nearest deform ancestor
  (``scene_evaluate.deform_tree``, the skeleton the evaluated reading sees);
* no constraints, no drivers, every bone following its parent fully, not
  connected (so its keyed location plays);
* placed where the rig is, or at the world origin when something moves the
  rig (then the world motion is in the root bone's keys);
* playing the baked actions where the rig plays the sources: the same NLA
  tracks, strips, timing (scale, repeat, reverse) and mutes, and the active
  action, so timeline markers mean the same frames; pose markers are copied.

The source actions, the rig and its markers are never changed.  A build on
the copy takes the plain F-curve path (bone scale is keyed only where the
evaluated pose scales a bone; then the reading says so).  Keys are written in
bulk (``scene_write.write_action``: one ``foreach_set`` per curve).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Matrix

from . import compat, nla, scene_evaluate, scene_read, scene_write
from .core.progress import drain

BAKED_SUFFIX = " (baked)"
BAKED_FROM = "keypose_baked_from"     # custom property of a baked rig / action: the name of its source
SCALE_TOLERANCE = 1e-4                # bone scale closer to 1 than this is not keyed


@dataclass
class BakeResult:
    """What ``bake`` made."""
    rig: object                      # the baked copy (an armature object)
    actions: list                    # the new actions, in the order of the sources
    sources: list                    # the source action names
    frames: int = 0
    seconds: float = 0.0
    reasons: list = field(default_factory=list)   # why the rig needed evaluation (empty: plain FK already)
    scaled: list = field(default_factory=list)    # bones whose scale had to be keyed

    def message(self) -> str:
        why = ("; it was read from its F-curves already, so baking changes nothing it plays"
               if not self.reasons else "")
        return (f"Baked {len(self.actions)} actions ({self.frames} frames, {len(self.rig.data.bones)} bones) "
                f"onto {self.rig.name!r} in {self.seconds:.1f} s{why}")


def is_baked_rig(obj) -> bool:
    return obj is not None and BAKED_FROM in obj.keys()


def _matches(rig, obj, names, tree) -> bool:
    """Whether an existing baked copy still has the rig's bones at their rest."""
    bones = rig.data.bones
    if rig.type != 'ARMATURE' or sorted(bones.keys()) != sorted(names):
        return False
    for name in names:
        parent = bones[name].parent
        if (parent.name if parent is not None else None) != tree[name]:
            return False
        if np.abs(np.array(bones[name].matrix_local) - np.array(obj.data.bones[name].matrix_local)).max() > 1e-5:
            return False
    return True


def _build_bones(rig, obj, names, tree):
    """The copy's bones in edit mode (the active object and mode are restored)."""
    view_layer = bpy.context.view_layer
    active = view_layer.objects.active
    mode = active.mode if active is not None else 'OBJECT'
    if mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        edit = rig.data.edit_bones
        for name in names:
            bone = obj.data.bones[name]
            eb = edit.new(name)
            eb.head, eb.tail = (0.0, 0.0, 0.0), (0.0, max(bone.length, 1e-4), 0.0)
            eb.matrix = bone.matrix_local.copy()
            eb.use_deform = True
        for name in names:
            if tree[name] is not None:
                eb = edit[name]
                eb.parent = edit[tree[name]]
                eb.use_connect = False
                eb.use_inherit_rotation = True
                eb.use_local_location = True
                if hasattr(eb, "inherit_scale"):
                    eb.inherit_scale = 'FULL'
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
        view_layer.objects.active = active
        if active is not None and mode != 'OBJECT':
            bpy.ops.object.mode_set(mode=mode)
    for pb in rig.pose.bones:
        pb.rotation_mode = 'QUATERNION'


def baked_rig(scene, obj, names, world):
    """The plain FK copy of ``obj``'s bones ``names`` (an earlier copy is
    reused while its bones still match), at world matrix ``world``."""
    tree = scene_evaluate.deform_tree(obj)
    for other in bpy.data.objects:
        if other.get(BAKED_FROM) == obj.name and other.type == 'ARMATURE' and _matches(other, obj, names, tree):
            other.matrix_world = Matrix(world.tolist())
            return other
    data = bpy.data.armatures.new(obj.data.name + BAKED_SUFFIX)
    rig = bpy.data.objects.new(obj.name + BAKED_SUFFIX, data)
    rig[BAKED_FROM] = obj.name
    scene.collection.objects.link(rig)
    rig.matrix_world = Matrix(world.tolist())
    _build_bones(rig, obj, names, tree)
    return rig


def basis_channels(rig, names, mats, world, rig_world):
    """Local channels of the copy's bones that reproduce the rig's evaluated
    armature matrices ``mats (F, B, 4, 4)`` under the object matrices
    ``world (F, 4, 4)``: ``(quaternions (F, B, 4) xyzw, locations (F, B, 3),
    scales (F, B, 3))``.  Blender: pose_b = pose_parent @ rest_parent^-1 @
    rest_b @ basis_b (full inheritance, local location)."""
    bones = rig.data.bones
    index = {n: i for i, n in enumerate(names)}
    pose = np.einsum("ab,fbc,fjcd->fjad", np.linalg.inv(rig_world), world, mats)
    rest = np.array([np.array(bones[n].matrix_local, dtype=np.float64) for n in names])
    parent = [index[bones[n].parent.name] if bones[n].parent is not None else -1 for n in names]
    rel = rest.copy()
    has = np.array(parent) >= 0
    rel[has] = np.linalg.inv(rest[np.array(parent)[has]]) @ rest[has]
    parent_pose = np.where(has[None, :, None, None], pose[:, np.maximum(parent, 0)], np.eye(4))
    basis = np.linalg.inv(rel)[None] @ np.linalg.inv(parent_pose) @ pose
    scale = np.linalg.norm(basis[..., :3, :3], axis=-2)
    rot = basis[..., :3, :3] / np.maximum(scale, 1e-12)[..., None, :]
    return scene_evaluate.matrix_quaternions(rot), basis[..., :3, 3], scale


def _scale_curves(names, scale, keyed):
    """The ``more`` callback of ``write_action`` keying the scale of bones ``keyed``."""
    def more(key):
        for j in keyed:
            path = f'pose.bones["{bpy.utils.escape_identifier(names[j])}"].scale'
            for i in range(3):
                key(path, i, names[j], scale[:, j, i])
    return more


def _play_like(rig, obj, baked_of):
    """The copy plays the baked actions where ``obj`` plays their sources:
    the same NLA tracks and strips (timing, mutes, blending) and the active action."""
    src = obj.animation_data
    ad = rig.animation_data or rig.animation_data_create()
    for track in list(ad.nla_tracks):
        ad.nla_tracks.remove(track)
    if src is None:
        return
    for track in src.nla_tracks:
        strips = [s for s in track.strips if s.action in baked_of and getattr(s, "type", 'CLIP') == 'CLIP']
        if not strips:
            continue
        new = ad.nla_tracks.new()
        new.name, new.mute = track.name, track.mute
        for strip in strips:
            copy = compat.add_nla_strip(rig, baked_of[strip.action], strip.frame_start, track=new, name=strip.name)
            for key in ("action_frame_start", "action_frame_end", "scale", "repeat", "use_reverse", "mute",
                        "blend_type", "extrapolation", "use_auto_blend", "blend_in", "blend_out"):
                if hasattr(strip, key):
                    setattr(copy, key, getattr(strip, key))
            if not getattr(strip, "use_animated_influence", False):
                copy.influence = strip.influence
    active = nla.active_action(src)
    if active in baked_of:
        compat.assign_action(rig, baked_of[active])
    elif ad.action is not None:
        ad.action = None


def _sampled(scene, obj, actions, bones, solo):
    """Evaluated matrices of every action (``sample_matrices``), in steps."""
    out = []
    for i, action in enumerate(actions):
        first, n = scene_read.action_rows(action)
        out.append(scene_evaluate.sample_matrices(scene, obj, action, range(first, first + n), bones, solo))
        yield 0.8 * (i + 1) / len(actions)
    return out


def bake(scene, obj, actions) -> BakeResult:
    """Bake ``actions`` of ``obj`` (see the module docstring)."""
    return drain(bake_steps(scene, obj, actions))


def bake_steps(scene, obj, actions):
    """``bake`` in steps: yields the fraction done after every action."""
    if obj is None or obj.type != 'ARMATURE':
        raise ValueError("Choose an armature first (KeyPose panel > Armature)")
    if is_baked_rig(obj):
        raise ValueError(f"{obj.name!r} is a baked copy already (of {obj[BAKED_FROM]!r}); it needs no baking")
    actions = [a for a in actions if not scene_read.is_generated(a)]
    if not actions:
        raise ValueError(f"No source actions to bake: no included action animates the bones of {obj.name!r}")
    t0 = time.perf_counter()
    names = scene_evaluate.deform_bones(obj)
    moves = scene_evaluate.object_may_move(obj, actions)
    place = np.eye(4) if moves else np.array(obj.matrix_world, dtype=np.float64)
    index = {pb.name: i for i, pb in enumerate(obj.pose.bones)}
    result = BakeResult(rig=None, actions=[], sources=[a.name for a in actions],
                        reasons=scene_evaluate.evaluation_reasons(obj, actions))
    rig = result.rig = baked_rig(scene, obj, names, place)
    scaled = set()
    with scene_evaluate.Solo(scene, obj, actions[0]) as solo:
        sampled = yield from _sampled(scene, obj, actions, [index[name] for name in names], solo)
    for i, (action, (mats, world)) in enumerate(zip(actions, sampled)):
        first, n = scene_read.action_rows(action)
        if not np.isfinite(mats).all():
            raise ValueError(f"Action {action.name!r}: Blender evaluates some bones to values that are not "
                             f"finite numbers; fix the rig or exclude the action")
        quats, locs, scale = basis_channels(rig, names, mats, world, place)
        keyed = [j for j in range(len(names)) if np.abs(scale[:, j] - 1.0).max() > SCALE_TOLERANCE]
        scaled.update(names[j] for j in keyed)
        baked, _slot = scene_write.write_action(rig, quats, locs, names, name=action.name + BAKED_SUFFIX,
                                                start_frame=first, interpolation='LINEAR',
                                                more=_scale_curves(names, scale, keyed) if keyed else None)
        baked[BAKED_FROM] = action.name
        for pm in action.pose_markers:
            baked.pose_markers.new(pm.name).frame = pm.frame
        result.actions.append(baked)
        result.frames += n
        yield 0.8 + 0.2 * (i + 1) / len(actions)
    _play_like(rig, obj, dict(zip(actions, result.actions)))
    for baked in result.actions:
        if not baked.users:       # a source nothing plays: kept like the source (saved with the file)
            baked.use_fake_user = True
    result.scaled = sorted(scaled)
    result.seconds = time.perf_counter() - t0
    return result


def use_baked(settings, result):
    """The panel's armature becomes the baked copy and its source actions
    exactly the baked ones (the sources also match the copy's bone names)."""
    if settings.armature != result.rig:
        settings.armature = result.rig          # its update lists the copy's actions at once
    else:
        scene_read.sync_actions(settings, result.rig)
    baked = {a.name for a in result.actions}
    for item in settings.actions:
        item.include = item.action is not None and item.action.name in baked
