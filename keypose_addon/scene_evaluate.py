"""Source motion as Blender plays it: depsgraph-evaluated pose bones, world
matrices per frame.

The plain reading (``scene_read.read_action``) turns F-curves into local
channels and trusts forward kinematics.  That is exact for FK rigs and
wrong for anything Blender computes on top of the keys: constraints (IK,
copy transforms, Rigify's MCH machinery), drivers, bones that do not
inherit their parent's rotation or scale, keyed scale, an animated armature
object or parent.  ``evaluation_reasons`` names what a rig uses; when it is
not empty the motion is read here instead:

* the skeleton is the deform bones (all bones when none deforms), each
  hanging from its nearest deform ancestor;
* each source action is played alone (``Solo``: on a copy of the rig in a
  scene of its own, active action, NLA off, full influence; the user's scene
  is not touched) and every frame is evaluated (``frame_set`` of that
  scene), the pose bones' armature matrices read in one ``foreach_get`` and
  multiplied by the object's world matrix of that frame;
* the local channels are solved so that core forward kinematics gives those
  world positions and orientations exactly (``skeleton.world_matrix`` is the
  identity: the world motion is in the root channels).
"""
from __future__ import annotations

import contextlib
import math

import bpy
import numpy as np
from scipy.spatial.transform import Rotation

from . import compat
from .core.database import Skeleton


def _animated(idblock) -> bool:
    ad = getattr(idblock, "animation_data", None)
    if ad is None:
        return False
    return ad.action is not None or any(len(t.strips) for t in ad.nla_tracks) or len(ad.drivers) > 0


_TRANSFORMS = {"location", "rotation_euler", "rotation_quaternion", "rotation_axis_angle", "scale",
               "delta_location", "delta_rotation_euler", "delta_rotation_quaternion", "delta_scale"}


def _keys_of(idblock):
    """What an object's own placement depends on, frame independent: the
    keys of its action's object transform curves."""
    ad = idblock.animation_data
    out = []
    if ad is None:
        return out
    actions = [ad.action] + [s.action for t in ad.nla_tracks for s in t.strips]
    for action in dict.fromkeys(a for a in actions if a is not None):
        for fc in compat.action_fcurves(action, idblock):
            if fc.data_path not in _TRANSFORMS:
                continue
            n = len(fc.keyframe_points)
            co = np.empty(2 * n, dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            out.append((fc.data_path, fc.array_index, co.tobytes()))
    return out


def _constraint_key(owner):
    return [(c.type, c.name, c.mute, round(float(c.influence), 6), getattr(getattr(c, "target", None), "name", ""),
             getattr(c, "subtarget", "")) for c in owner.constraints]


def placement_key(obj) -> tuple:
    """Where the object is, as something that does not change with the
    current frame: for an animated object or parent its keys, not the
    matrix it has at this frame (so moving the playhead does not mark the
    graph stale)."""
    key = [obj.name, _constraint_key(obj)]
    keys = _keys_of(obj) if _animated(obj) else []
    key.append(keys if keys else tuple(map(tuple, obj.matrix_basis)))
    if obj.parent is not None:
        key += [obj.parent_type, obj.parent_bone, tuple(map(tuple, obj.matrix_parent_inverse)),
                placement_key(obj.parent)]
    return tuple(key)


def rig_key(obj) -> tuple:
    """The bones' constraints and the drivers (their settings change what
    the evaluated path reads)."""
    bones = tuple((pb.name, tuple(_constraint_key(pb))) for pb in obj.pose.bones if len(pb.constraints))
    drivers = tuple((d.data_path, d.array_index, d.driver.expression, d.mute)
                    for block in (obj, obj.data) if block.animation_data is not None
                    for d in block.animation_data.drivers)
    return bones, drivers


def object_may_move(obj, actions) -> bool:
    """Whether the armature object's world matrix can change while
    ``actions`` play: a parent, object constraints, or object transform keys."""
    return (obj.parent is not None or len(obj.constraints) > 0
            or any(fc.data_path in _TRANSFORMS for action in actions for fc in compat.action_fcurves(action, obj)))


def evaluation_reasons(obj, actions=()) -> list:
    """Why ``obj``'s motion must be read through Blender's evaluation
    (empty: the F-curves say everything and the plain reading is exact)."""
    reasons = []
    constrained = [pb.name for pb in obj.pose.bones
                   if any(not c.mute and c.influence > 0 for c in pb.constraints)]
    if constrained:
        reasons.append(f"{len(constrained)} bones have constraints (e.g. {constrained[0]!r})")
    drivers = sum(len(block.animation_data.drivers) for block in (obj, obj.data)
                  if block.animation_data is not None)
    if drivers:
        reasons.append(f"{drivers} drivers")
    loose = [b.name for b in obj.data.bones if b.parent is not None and
             (not b.use_inherit_rotation or getattr(b, "inherit_scale", 'FULL') != 'FULL'
              or not b.use_local_location)]
    if loose:
        reasons.append(f"{len(loose)} bones do not follow their parent fully (e.g. {loose[0]!r})")
    parent, moving = obj.parent, len(obj.constraints) > 0
    while parent is not None and not moving:
        moving = _animated(parent) or len(parent.constraints) > 0
        parent = parent.parent
    if moving:
        reasons.append("the armature object's parent or constraints move it")
    for action in actions:
        paths = {fc.data_path for fc in compat.action_fcurves(action, obj)}
        if paths & _TRANSFORMS:
            reasons.append(f"action {action.name!r} animates the armature object")
            break
        if any(p.startswith("pose.bones[") and p.endswith("].scale") for p in paths):
            reasons.append(f"action {action.name!r} keys bone scale")
            break
    return reasons


def deform_tree(obj):
    """``{bone: parent}`` of the bones read on the evaluated path: the deform
    bones (all bones when none deforms), each below its nearest deform
    ancestor.  Rigs such as Rigify hang deform bones from non-deform ones
    (``DEF-thigh.L`` below ``ORG-spine``): such a bone joins the body at the
    deform bone whose rest segment passes nearest its head, so the skeleton
    is one tree from the pelvis (the deform root nearest the armature's root)."""
    bones = obj.data.bones
    chosen = [b for b in bones if b.use_deform] or list(bones)
    names = {b.name for b in chosen}
    parent = {b.name: _chosen_parent(b, names) for b in chosen}
    kids: dict = {}
    for child, p in parent.items():
        kids.setdefault(p, []).append(child)

    def members(root):
        out, todo = {root}, [root]
        while todo:
            for child in kids.get(todo.pop(), ()):
                out.add(child)
                todo.append(child)
        return out

    def depth(bone):
        d = 0
        while bone.parent is not None:
            bone, d = bone.parent, d + 1
        return d

    roots = sorted((b for b in chosen if parent[b.name] is None),
                   key=lambda b: (depth(b), -len(members(b.name)), b.name))
    body = members(roots[0].name)
    orphans = roots[1:]
    while orphans:
        best = None
        for orphan in orphans:
            head = np.array(orphan.head_local)
            for name in sorted(body):
                seg0, seg1 = np.array(bones[name].head_local), np.array(bones[name].tail_local)
                d = seg1 - seg0
                t = np.clip(np.dot(head - seg0, d) / max(float(np.dot(d, d)), 1e-12), 0.0, 1.0)
                dist = float(np.linalg.norm(head - (seg0 + t * d)))
                if best is None or dist < best[0] - 1e-9:
                    best = (dist, orphan, name)
        _, orphan, name = best
        parent[orphan.name] = name
        body |= members(orphan.name)
        orphans.remove(orphan)
    return parent


def deform_bones(obj) -> list:
    """Names of the bones of ``deform_tree``, parents first (depth first in
    the armature's bone order)."""
    parent = deform_tree(obj)
    kids: dict = {}
    for b in obj.data.bones:
        if b.name in parent:
            kids.setdefault(parent[b.name], []).append(b.name)
    order = []

    def visit(name):
        order.append(name)
        for child in kids.get(name, ()):
            visit(child)

    for root in kids.get(None, ()):
        visit(root)
    return order


def _chosen_parent(bone, chosen):
    p = bone.parent
    while p is not None and p.name not in chosen:
        p = p.parent
    return None if p is None else p.name


def evaluated_skeleton(obj, names) -> Skeleton:
    """Rest skeleton of the bones ``names`` (``deform_bones``; each below its
    ``deform_tree`` parent) in armature space; the world transform is in the
    channels."""
    bones = obj.data.bones
    index = {n: i for i, n in enumerate(names)}
    tree = deform_tree(obj)
    parents, offsets, rests = [], [], []
    for name in names:
        bone = bones[name]
        local = np.array(bone.matrix_local, dtype=np.float64)
        parent = tree[name]
        if parent is not None:
            local = np.linalg.inv(np.array(bones[parent].matrix_local, dtype=np.float64)) @ local
        rot = local[:3, :3] / np.linalg.norm(local[:3, :3], axis=0, keepdims=True)
        parents.append(-1 if parent is None else index[parent])
        offsets.append(local[:3, 3])
        rests.append(Rotation.from_matrix(rot).as_quat())
    return Skeleton(names=names, parents=parents, offsets=np.array(offsets), rest_rotations=np.array(rests))


EVAL_PROP = "keypose_evaluation"     # marks the temporary scene and rig copy of ``Solo``


def _remap(copy, obj):
    """Constraints and drivers of ``copy`` that point at ``obj`` (or its
    armature) point at the copy instead (Rigify's drivers read the rig's own
    properties; IK targets are its own bones)."""
    for pb in copy.pose.bones:
        for con in pb.constraints:
            for attr in ("target", "pole_target"):
                if getattr(con, attr, None) == obj:
                    setattr(con, attr, copy)
            for sub in getattr(con, "targets", ()):      # the Armature constraint's list
                if getattr(sub, "target", None) == obj:
                    sub.target = copy
    for block in (copy, copy.data):
        ad = block.animation_data
        for fc in (ad.drivers if ad is not None else ()):
            for var in fc.driver.variables:
                for t in var.targets:
                    if t.id == obj:
                        t.id = copy
                    elif t.id == obj.data:
                        t.id = copy.data


class Solo:
    """Context manager: each source action plays alone on a copy of ``obj``
    in a temporary scene of its own (active action, no NLA, replace at full
    influence; ``play`` switches actions).  The copy has the rig's bones,
    constraints and drivers (pointed at the copy) and its parent; nothing
    else is in the scene, so a frame change evaluates the rig only (not the
    meshes it deforms, nor the other rigs) and switching actions rebuilds the
    relations of that small scene only.  The user's scene, its current frame
    and the rig are never changed; the scene and the copy are removed on exit.
    ``scene``, ``rig`` and ``depsgraph`` are what ``sample_matrices`` uses."""

    _SETTINGS = (("action_blend_type", 'REPLACE'), ("action_influence", 1.0), ("action_extrapolation", 'HOLD'))

    def __init__(self, scene, obj, action):
        self.source, self.obj, self.first, self.action = scene, obj, action, None
        self.scene = self.rig = self.depsgraph = None
        self._names = ()

    def __enter__(self):
        obj = self.obj
        self.scene = bpy.data.scenes.new(f"KeyPose evaluation of {obj.name}")
        self.scene[EVAL_PROP] = True
        self.scene.render.fps, self.scene.render.fps_base = self.source.render.fps, self.source.render.fps_base
        rig = self.rig = obj.copy()
        rig.data = obj.data.copy()
        rig[EVAL_PROP] = True
        self.scene.collection.objects.link(rig)
        _remap(rig, obj)
        ad = rig.animation_data or rig.animation_data_create()
        if getattr(ad, "use_tweak_mode", False):
            ad.use_tweak_mode = False
        for track in list(ad.nla_tracks):
            ad.nla_tracks.remove(track)
        ad.use_nla = False
        for key, value in self._SETTINGS:
            if hasattr(ad, key):
                setattr(ad, key, value)
        self._names = ((bpy.data.objects, rig.name), (bpy.data.scenes, self.scene.name))
        self.play(self.first)
        return self

    def play(self, action):
        """Play ``action`` (its slot for the rig on 4.4+)."""
        if action != self.action:
            compat.assign_action(self.rig, action, compat.object_slot(self.obj, action))
            self.action = action

    def frame_set(self, frame):
        whole = math.floor(frame)
        self.scene.frame_set(int(whole), subframe=float(frame - whole))
        if self.depsgraph is None:         # made by the first frame change
            self.depsgraph = self.scene.view_layers[0].depsgraph

    def __exit__(self, *exc):
        # looked up by name: an undo or a file load may have freed them already
        for collection, name in self._names:
            block = collection.get(name)
            if block is not None and EVAL_PROP in block.keys():
                data = getattr(block, "data", None)
                collection.remove(block)
                if data is not None and not data.users:
                    bpy.data.armatures.remove(data)
        return False


def sample_matrices(scene, obj, action, frames, bones=None, solo=None):
    """Armature-space matrices ``(F, B, 4, 4)`` of the pose bones ``bones``
    (indices into ``obj.pose.bones``; all when None) and the object's world
    matrices ``(F, 4, 4)`` at the action frames ``frames`` (a fraction is a
    subframe), as Blender evaluates ``action`` playing alone (inside
    ``solo``, a ``Solo`` already entered, when given)."""
    frames = [float(f) for f in frames]
    count = len(obj.pose.bones)
    take = np.arange(count) if bones is None else np.asarray(bones, dtype=np.int64)
    mats = np.empty((len(frames), len(take), 4, 4), dtype=np.float64)
    world = np.empty((len(frames), 4, 4), dtype=np.float64)
    # the world matrix is read per frame only when something moves the object
    # (converting it costs more than reading every bone)
    moving = object_may_move(obj, [action])
    block = max(1, min(len(frames), 2**22 // (count * 16)))      # at most 16 MB of float32 per block
    buf = np.empty((block, count * 16), dtype=np.float32)
    with contextlib.nullcontext(solo) if solo is not None else Solo(scene, obj, action) as player:
        player.play(action)
        for b0 in range(0, len(frames), block):
            chunk = frames[b0:b0 + block]
            for i, f in enumerate(chunk):
                player.frame_set(f)
                evaluated = player.rig.evaluated_get(player.depsgraph)
                evaluated.pose.bones.foreach_get("matrix", buf[i])
                if moving or b0 + i == 0:
                    world[b0 + i] = np.array(evaluated.matrix_world, dtype=np.float64)
            # foreach_get flattens each matrix column by column
            mats[b0:b0 + len(chunk)] = buf[:len(chunk)].reshape(-1, count, 4, 4)[:, take].transpose(0, 1, 3, 2)
        if not moving:
            world[1:] = world[0]
    return mats, world


def matrix_quaternions(m):
    """scipy (x, y, z, w) quaternions of rotation matrices (..., 3, 3), the
    largest-component branch per matrix (Shepperd): the same rotations as
    ``Rotation.from_matrix`` on orthonormal input, without its per-matrix SVD."""
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], tr], axis=1)
    branch = np.argmax(diag, axis=1)
    q = np.empty((len(m), 4))
    for k in range(4):
        sel = branch == k
        if not sel.any():
            continue
        r = m[sel]
        if k == 3:
            w = np.sqrt(1.0 + diag[sel, 3]) * 2.0
            q[sel] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / w, (r[:, 0, 2] - r[:, 2, 0]) / w,
                               (r[:, 1, 0] - r[:, 0, 1]) / w, 0.25 * w], axis=1)
            continue
        i, j, l = k, (k + 1) % 3, (k + 2) % 3
        d = np.sqrt(np.maximum(1.0 + r[:, i, i] - r[:, j, j] - r[:, l, l], 1e-300)) * 2.0
        out = np.empty((int(sel.sum()), 4))
        out[:, i] = 0.25 * d
        out[:, j] = (r[:, j, i] + r[:, i, j]) / d
        out[:, l] = (r[:, l, i] + r[:, i, l]) / d
        out[:, 3] = (r[:, l, j] - r[:, j, l]) / d
        q[sel] = out
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(shape + (4,))


def _unit_rotations(m):
    """Rotation matrices of (..., 3, 3) transforms, scale removed per column."""
    return m / np.maximum(np.linalg.norm(m, axis=-2, keepdims=True), 1e-12)


def local_channels(skeleton, world_rot, world_pos):
    """Rotations (F, J, 4) and translations (F, J, 3) that reproduce world
    orientations ``world_rot (F, J, 3, 3)`` and heads ``world_pos (F, J, 3)``
    through ``core.database.forward_kinematics`` (world matrix identity)."""
    rest = Rotation.from_quat(skeleton.rest_rotations).as_matrix()
    parents = np.asarray(skeleton.parents)
    root = parents < 0
    # every joint at once: the parents' frames (the world's for a root)
    parent_rot = world_rot[:, np.maximum(parents, 0)].copy()
    parent_rot[:, root] = np.eye(3)
    delta = world_pos - np.where(root[None, :, None], 0.0, world_pos[:, np.maximum(parents, 0)])
    # R_j = R_p @ rest_j @ local_j ;  pos_j = pos_p + R_p @ (offset_j + rest_j @ loc_j)
    local = np.swapaxes(rest, -1, -2)[None] @ np.swapaxes(parent_rot, -1, -2) @ world_rot
    rotations = matrix_quaternions(local)
    in_parent = (np.swapaxes(parent_rot, -1, -2) @ delta[..., None])[..., 0] - skeleton.offsets[None]
    translations = (in_parent[..., None, :] @ rest[None])[..., 0, :]
    return rotations, translations


def read_evaluated_action(scene, obj, action, skeleton, frames, extra=(), solo=None):
    """Rotations, translations of ``skeleton``'s joints on the action frames
    ``frames`` (fractional ones too) as Blender plays ``action``, and the
    armature-space matrices (F, E, 4, 4) of the bones ``extra`` with the
    object's world matrices (F, 4, 4) of the same frames."""
    index = {pb.name: i for i, pb in enumerate(obj.pose.bones)}
    J = skeleton.n_joints
    frames = np.asarray(frames, dtype=np.float64)
    mats, world = sample_matrices(scene, obj, action, frames,
                                  [index[name] for name in list(skeleton.names) + list(extra)], solo)
    full = world[:, None] @ mats[:, :J]
    world_rot = _unit_rotations(full[..., :3, :3])
    world_pos = full[..., :3, 3]
    bad = ~np.isfinite(full).all(axis=(2, 3))
    if bad.any():
        f, j = map(int, np.argwhere(bad)[0])
        raise ValueError(f"Action {action.name!r}: Blender evaluates bone {skeleton.names[j]!r} to values that "
                         f"are not finite numbers at frame {frames[f]:g}; fix the rig or exclude the action")
    rotations, translations = local_channels(skeleton, world_rot, world_pos)
    return rotations, translations, mats[:, J:], world
