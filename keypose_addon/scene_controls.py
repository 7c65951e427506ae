"""The channels the source actions animate, carried through the synthesis so
a result keys exactly those (and plays the same wherever it sits).

A rig read on the evaluated path (scene_evaluate.py) has a point cloud of
deform bones, but what plays it are the controls the animator keyed (IK
targets, Rigify's FK/IK controls, a custom property such as ``IK_FK``).  A
result therefore keys those, blended the same way as the deform bones: the
database is extended with one zero-weight joint per keyed control bone (and
one per three scalar channels), hanging from the pelvis, and synthesised on
the same graph and paths.

* A control whose parent does not move (a top-level control: IK targets,
  poles, the torso) is carried by its world transform relative to the
  pelvis, so the path's floor alignment moves it with the body; the result's
  channels are solved back through its (constant) parent matrix.
* Any other control (FK chains) is carried by its own channel values.
* Scalar channels (custom properties, bone scale, constraint influences)
  are carried as joint translations, blended linearly.

On the plain FK path the bones are the database's own, so only the scalar
channels are extended; the bones keyed are the ones the sources key.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from . import compat
from .core.database import Clip, MotionDatabase, Skeleton, forward_kinematics

PREFIX = "ctl:"          # control joint names (never a body role: roles come from structure)


@dataclass
class Controls:
    """What the sources animate and how the result carries it."""

    bones: list                      # keyed bones carried as control joints (evaluated path)
    location: set                    # bones whose location is keyed
    rotation: set                    # bones whose rotation is keyed
    scalars: list                    # (data_path, index) of the other keyed channels
    top: dict = field(default_factory=dict)    # bone -> (rotscale (4,4), loc_mat (4,4)) of top-level controls
    db: MotionDatabase | None = None           # the database extended with the control joints
    first_joint: int = 0                       # index of the first control joint in ``db``
    world: np.ndarray | None = None            # armature world matrix the top-level controls were read with


def keyed_channels(obj, actions, bone_pattern):
    """(location bones, rotation bones, scalar channels) the ``actions``
    animate on ``obj`` (muted curves left out)."""
    location, rotation, scalars = set(), set(), []
    bones = obj.pose.bones
    for action in actions:
        for fc in compat.action_fcurves(action, obj):
            if fc.mute:
                continue
            m = bone_pattern.match(fc.data_path)
            if m:
                name = m.group(1).replace('\\"', '"').replace("\\\\", "\\")
                if name in bones:
                    (location if m.group(2) == "location" else rotation).add(name)
                continue
            key = (fc.data_path, fc.array_index)
            if key not in scalars:
                scalars.append(key)
    return location, rotation, scalars


def _rest_relative(bone):
    local = np.array(bone.matrix_local, dtype=np.float64)
    if bone.parent is not None:
        local = np.linalg.inv(np.array(bone.parent.matrix_local, dtype=np.float64)) @ local
    return local


def top_level(obj, bone_name, parent_mats):
    """(rotscale, loc_mat) of a control whose parent pose ``parent_mats``
    (F, 4, 4) never changes, else None.  Blender: pose = rotscale @ basis
    with the location through loc_mat (rotscale itself when Local Location
    is on, the parent's frame at the bone's head when it is off)."""
    bone = obj.data.bones[bone_name]
    if parent_mats is not None and np.abs(parent_mats - parent_mats[:1]).max() > 1e-5:
        return None
    mp = np.eye(4) if parent_mats is None else parent_mats[0]
    rel = _rest_relative(bone)
    rotscale = mp @ rel
    if bone.use_local_location:
        return rotscale, rotscale
    head = np.eye(4)
    head[:3, 3] = rel[:3, 3]
    return rotscale, mp @ head


def scalar_values(obj, action, key, first, n, sample, at=None):
    """Values of one scalar channel over an action's frames (or the action
    frames ``at``; its current value where the action does not key it)."""
    data_path, index = key
    for fc in compat.action_fcurves(action, obj):
        if fc.data_path == data_path and fc.array_index == index and not fc.mute:
            return sample(fc, first, n, at)
    try:
        value = obj.path_resolve(data_path)
    except (ValueError, AttributeError):
        return np.zeros(n)
    try:
        value = value[index]
    except (TypeError, IndexError, KeyError):
        pass
    try:
        return np.full(n, float(value))
    except (TypeError, ValueError):
        return np.zeros(n)


def extended_database(db, controls, control_channels, scalar_rows):
    """``db`` plus the control joints: ``control_channels[c]`` is
    ``(rotations (F, B, 4), translations (F, B, 3))`` of the keyed bones in
    clip ``c`` (already relative to the pelvis for top-level ones),
    ``scalar_rows[c]`` ``(F, S)`` the scalar channels."""
    sk = db.skeleton
    n_bones, n_scalar = len(controls.bones), len(controls.scalars)
    n_pack = (n_scalar + 2) // 3
    names = list(sk.names) + [PREFIX + b for b in controls.bones] + [f"{PREFIX}scalars{i}" for i in range(n_pack)]
    extra = n_bones + n_pack
    skeleton = Skeleton(names=names, parents=list(sk.parents) + [db.root] * extra,
                        offsets=np.vstack([sk.offsets, np.zeros((extra, 3))]),
                        rest_rotations=np.vstack([sk.rest_rotations, np.tile([0.0, 0.0, 0.0, 1.0], (extra, 1))]),
                        world_matrix=sk.world_matrix)
    clips = []
    for c, clip in enumerate(db.clips):
        n = clip.n_frames
        rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, len(names), 1))
        trans = np.zeros((n, len(names), 3))
        rot[:, :sk.n_joints], trans[:, :sk.n_joints] = clip.rotations, clip.translations
        if n_bones:
            crot, ctrans = control_channels[c]
            rot[:, sk.n_joints:sk.n_joints + n_bones] = crot
            trans[:, sk.n_joints:sk.n_joints + n_bones] = ctrans
        if n_scalar:
            packed = np.zeros((n, n_pack * 3))
            packed[:, :n_scalar] = scalar_rows[c]
            trans[:, sk.n_joints + n_bones:] = packed.reshape(n, n_pack, 3)
        clips.append(Clip(clip.name, rot, trans, fps=clip.fps, first_frame=clip.first_frame))
    weights = np.concatenate([db.joint_weights, np.zeros(extra)])
    out = MotionDatabase(skeleton, clips, db.key_poses, up_axis=db.up_axis, root=db.root, joint_weights=weights)
    out.roles = db.roles       # the body is the deform skeleton's: control joints are no limbs
    controls.db = out
    controls.first_joint = sk.n_joints
    return out


def extra_bones(obj, bones):
    """The keyed ``bones`` and their parents: the pose bones whose evaluated
    matrices the controls need."""
    out = list(bones)
    for name in bones:
        parent = obj.data.bones[name].parent
        if parent is not None and parent.name not in out:
            out.append(parent.name)
    return out


def build_controls(obj, db, actions, evaluated, readers):
    """The ``Controls`` of ``obj``'s source ``actions`` for database ``db``.
    ``evaluated``: None on the plain path, else per clip ``(matrices (F, E, 4, 4)
    armature space, world (F, 4, 4))`` of ``extra_bones(obj, keyed bones)``.
    ``readers``: scene_read's ``(bone path pattern, read_action, sample,
    timings)``, ``timings`` the ``nla.Timing`` of each clip."""
    pattern, read_action, sample, timings = readers
    location, rotation, scalars = keyed_channels(obj, actions, pattern)
    order = {b.name: i for i, b in enumerate(obj.data.bones)}
    bones = sorted(location | rotation, key=order.get) if evaluated is not None else []
    controls = Controls(bones=bones, location=location, rotation=rotation, scalars=scalars,
                        world=np.array(obj.matrix_world, dtype=np.float64))
    if not bones and not scalars:
        return controls
    names = extra_bones(obj, bones)
    channels = []
    if bones:
        for b, bone in enumerate(bones):
            parent = obj.data.bones[bone].parent
            mats = None if parent is None else np.concatenate([m[:, names.index(parent.name)] for m, _ in evaluated])
            top = top_level(obj, bone, mats)
            if top is not None:
                controls.top[bone] = top
        for c, action in enumerate(actions):
            rot, trans, _ = read_action(action, obj, bones, timings[c])
            mats, world = evaluated[c]
            pos, wrot = forward_kinematics(db.skeleton, db.clips[c].rotations, db.clips[c].translations,
                                           return_rotations=True)
            root_rot, root_pos = wrot[:, db.root], pos[:, db.root]
            for b, bone in enumerate(bones):
                if bone not in controls.top:
                    continue
                m = np.einsum("fab,fbc->fac", world, mats[:, b])
                r = m[:, :3, :3] / np.maximum(np.linalg.norm(m[:, :3, :3], axis=1, keepdims=True), 1e-12)
                rot[:, b] = Rotation.from_matrix(np.einsum("fba,fbc->fac", root_rot, r)).as_quat()
                trans[:, b] = np.einsum("fba,fb->fa", root_rot, m[:, :3, 3] - root_pos)
            channels.append((rot, trans))
    rows = []
    for c, action in enumerate(actions):
        timing = timings[c]
        at = None if timing.plain else timing.action_frames()
        rows.append(np.stack([scalar_values(obj, action, key, int(timing.start), timing.rows, sample, at)
                              for key in scalars], axis=1) if scalars else np.zeros((timing.rows, 0)))
    extended_database(db, controls, channels, rows)
    return controls


def blended_switches(controls, paths, tolerance=1e-2):
    """The scalar channels (custom properties such as Rigify's ``IK_FK``,
    constraint influences) on which the two takes a transition of ``paths``
    blends disagree: there the result blends the rig's switches, and what
    Blender computes from half-switched controls is not the blend of the
    deform bones the graph measured.  ``[(data path, index, from clip, to
    clip, largest difference)]``."""
    db = controls.db if controls is not None else None
    if db is None or not controls.scalars:
        return []
    j0, count = controls.first_joint + len(controls.bones), len(controls.scalars)

    def values(clip, a, b):
        return db.clips[clip].translations[a:b, j0:].reshape(b - a, -1)[:, :count]

    found = []
    for path in paths:
        for sg in path.segments:
            if sg.kind == "clip":
                continue
            diff = np.abs(values(sg.clip, sg.start, sg.end) - values(sg.to_clip, sg.to_start, sg.to_end)).max(axis=0)
            for s in np.flatnonzero(diff > tolerance):
                found.append((*controls.scalars[s], db.clips[sg.clip].name, db.clips[sg.to_clip].name,
                              float(diff[s])))
    return found


def switch_warning(found) -> str:
    """One line for the panel and the report ('' when nothing was blended)."""
    if not found:
        return ""
    path, index, a, b, diff = max(found, key=lambda f: f[-1])
    channels = sorted({f"{p}[{i}]" if not p.endswith('"]') else p for p, i, *_ in found})
    n = len(found)
    return (f"{n} transition{'s' if n != 1 else ''} blend{'' if n != 1 else 's'} rig switches the two takes set "
            f"differently (e.g. {path} from "
            f"{a!r} to {b!r}, by {diff:.2f}; channels: {', '.join(channels[:3])}"
            f"{' ...' if len(channels) > 3 else ''}): Blender's pose there is not the blend of the deform bones; "
            f"for an exact result press Bake for KeyPose and generate on the baked copy")


def result_channels(controls, motion):
    """Per keyed bone ``(quaternions (F, 4) xyzw, location (F, 3))`` of the
    result, and the scalar values ``(F, S)``."""
    db = controls.db
    j0 = controls.first_joint
    n_bones = len(controls.bones)
    out = {}
    if n_bones:
        pos, rot = forward_kinematics(db.skeleton, motion.rotations, motion.translations, return_rotations=True)
        inv_world = np.linalg.inv(controls.world)
        for b, bone in enumerate(controls.bones):
            j = j0 + b
            if bone in controls.top:
                rotscale, loc_mat = controls.top[bone]
                m = np.zeros((len(pos), 4, 4))
                m[:, :3, :3] = rot[:, j]
                m[:, :3, 3] = pos[:, j]
                m[:, 3, 3] = 1.0
                m = inv_world @ m
                rs = rotscale[:3, :3] / np.linalg.norm(rotscale[:3, :3], axis=0, keepdims=True)
                basis_rot = np.einsum("ba,fbc->fac", rs, m[:, :3, :3])
                basis_rot /= np.linalg.norm(basis_rot, axis=1, keepdims=True)
                loc = (np.linalg.inv(loc_mat) @ np.concatenate([m[:, :3, 3], np.ones((len(m), 1))], 1).T).T[:, :3]
                out[bone] = (Rotation.from_matrix(basis_rot).as_quat(), loc)
            else:
                out[bone] = (motion.rotations[:, j], motion.translations[:, j])
    scalars = motion.translations[:, j0 + n_bones:].reshape(motion.n_frames, -1)[:, :len(controls.scalars)]
    return out, scalars
