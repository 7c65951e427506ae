"""Mirrored motion: every clip played as its left/right mirror image.

A left jab mirrored is a right jab, walking left mirrored is walking right:
mirrored takes double what a small capture set holds (Continue and Fill
search them too).

The mirror of a pose puts joint ``m(j)`` (the joint's left/right partner,
itself on the spine) where ``j`` was, reflected across a vertical plane:
``p'_m(j) = M p_j``.  Its world rotation is ``G'_m(j) = M G_j S_j`` with ``S_j``
a fixed reflection in the joint's own frame.  Rigs do not share a convention
for their bones' local axes (the fight set's BVH has its left arm's offsets
along +x and its right arm's along -x, a Blender rig built with X-mirror has
rolled bones), so ``S_j`` is solved per joint, not assumed:

- it maps the offsets of ``m(j)``'s children onto those of ``j``'s, which makes
  the mirrored skeleton's positions the reflected positions;
- the twist this leaves free about a single child's bone is the one under
  which the mirrored joint's rotation relative to its parent is on average
  its partner's (orthogonal Procrustes, determinant -1; the pelvis is matched
  in the character's own mirrored frame instead), snapped to the nearest
  axis-aligned reflection within ``SNAP_DEGREES``: rigs are built with
  partners' axes mirrored or flipped, and an asymmetric fighting guard would
  otherwise tilt the twist by a few degrees.

Partners are found from the hierarchy (twin child chains of the same
lengths), not from names.  A skeleton without them, or whose mirrored takes
miss their reflection (sides that differ), is not mirrored: ``MirrorError``
says why.
"""
from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from .database import Clip, MotionDatabase, ancestors, forward_kinematics
from .postures import _lr_pairs
from .suggest_candidates import mirror_permutation

# A mirrored take may miss its reflection by this share of the body's height
# (capture solvers leave sub-millimetre asymmetries, 0.3 mm on the fight set;
# a rig with a longer arm is not a mirror of itself).
SYMMETRY_TOLERANCE = 0.01
# Weight of the offset constraint against the (per-frame averaged) data term.
_OFFSET_WEIGHT = 100.0
SUFFIX = " (mirrored)"
# A solved reflection this close to an axis-aligned one is taken to be it.
SNAP_DEGREES = 25.0
# Takes longer than this in all are not mirrored for a search: twice the
# takes is about three to four times the build, done when the first fill asks
# (the 12-minute locomotion set: 2.1 s to build, 1.5 + 6.3 s mirrored; 20
# minutes would wait about 20 s), and so much capture holds its own variety.
MAX_SECONDS = 1200.0


class MirrorError(ValueError):
    """The skeleton cannot be mirrored; the message says why."""


def mirror_map(skeleton) -> np.ndarray:
    """(J,) the left/right partner of every joint (itself on the midline),
    from the hierarchy (``suggest_candidates.mirror_permutation``: twin
    subtrees of one joint with the same bone lengths), names not needed.
    Where the hierarchy cannot tell (four alike chains of one joint: a
    face's lip corners), joints named as partners (``lip.T.L`` / ``lip.T.R``)
    hanging from partners with bones of the same length are paired too."""
    perm = mirror_permutation(skeleton)
    lengths = np.linalg.norm(skeleton.offsets, axis=1)
    tol = 0.02 * max(float(lengths.max()), 1e-12)
    for a, b in sorted(_lr_pairs(skeleton.names)):          # parents come first
        pa, pb = skeleton.parents[a], skeleton.parents[b]
        parents_partner = (pa < 0 and pb < 0) or (pa >= 0 and pb >= 0 and perm[pa] == pb)
        if perm[a] == a and perm[b] == b and parents_partner and abs(lengths[a] - lengths[b]) <= tol:
            perm[a], perm[b] = b, a
    if np.all(perm == np.arange(len(perm))):
        raise MirrorError("no left/right limbs found: no joint has two child chains of the same shape and lengths")
    return perm


def _children(parents, j):
    return np.flatnonzero(parents == j)


def _lateral(db, positions, perm):
    """(F, 3) unit floor vector across the body at every frame: the sum of
    the partner pairs' vectors from one side to the other (each pair turned
    to agree with the first pair, the side a pair's lower index is on does
    not matter), in the floor plane."""
    first = np.flatnonzero(perm > np.arange(len(perm)))
    v = positions[:, first] - positions[:, perm[first]]            # (F, P, 3)
    v[..., db.up] = 0.0
    sign = np.sign(np.einsum("fpa,fa->p", v, v[:, 0]))
    v = (v * np.where(sign == 0, 1.0, sign)[None, :, None]).sum(axis=1)
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    fallback = np.zeros(3)
    fallback[db.floor[0]] = 1.0
    return np.where(norm > 1e-9, v / np.where(norm > 1e-9, norm, 1.0), fallback)


def _reflections(n):
    """(..., 3, 3) reflections across the planes through the origin normal to ``n``."""
    return np.eye(3) - 2.0 * n[..., :, None] * n[..., None, :]


def _world_rotation_part(skeleton):
    """The rotation of the skeleton's world matrix (its scale divided out)."""
    u, _, vt = np.linalg.svd(skeleton.world_matrix[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:
        raise MirrorError("the armature's world matrix is itself a reflection")
    return r


def _improper_procrustes(h):
    """The reflection S (det -1) maximising trace(S^T h), for (J, 3, 3) h."""
    u, _, vt = np.linalg.svd(h)
    d = np.ones(h.shape[:-1])
    d[..., -1] = -np.linalg.det(u) * np.linalg.det(vt)
    return (u * d[..., None, :]) @ vt


def _offset_term(skel, perm, j):
    """The constraint part of ``S_j``'s objective: ``S_j`` maps the offset of
    ``m(c)`` onto the offset of ``c`` for every child ``c`` (offsets are
    vectors in the frame of the parent's pose, so in the frame ``S_j`` acts in)."""
    h = np.zeros((3, 3))
    for c in _children(skel.parents, j):
        u, v = skel.offsets[perm[c]], skel.offsets[c]
        if np.linalg.norm(u) > 1e-9 and np.linalg.norm(v) > 1e-9:
            h += _OFFSET_WEIGHT * np.outer(v / np.linalg.norm(v), u / np.linalg.norm(u))
    return h


def _armature_rotations(db, clip):
    """(F, J, 3, 3) the pose rotations of every joint of clip ``clip`` (the
    armature's frame, before its world matrix)."""
    c = db.clips[clip]
    return forward_kinematics(db.skeleton, c.rotations, c.translations, return_rotations=True)[1]


def local_reflections(db, perm, rotations=None) -> np.ndarray:
    """(J, 3, 3) the per-joint reflection ``S_j`` of the module doc, from
    every clip of ``db`` (``rotations``: each clip's ``_armature_rotations``,
    when the caller has them).

    Below the pelvis the twist is chosen on the joints' local rotations: the
    mirrored joint's rotation relative to its parent, ``S_p^T Q_j S_j``, should
    on average be its partner's ``Q_m(j)`` (the left elbow bends the way the
    right one does, whatever the take does with either arm).  The pelvis
    (and any joint without a mirrored parent) is matched in the world: turned
    like its partner in the character's own mirrored frame, frame by frame."""
    skel = db.skeleton
    n = skel.n_joints
    wr = _world_rotation_part(skel)
    above = ancestors(skel, db.root)
    top = (skel.parents < 0) | np.isin(skel.parents, above)     # the pelvis and joints without a mirrored parent
    h_world = np.zeros((n, 3, 3))
    mean_local = np.zeros((n, 3, 3))
    frames = 0
    for c in range(len(db.clips)):
        rot = _armature_rotations(db, c) if rotations is None else rotations[c]
        g = wr @ rot[:, top]                                # world rotations of the top joints
        mf = _reflections(_lateral(db, db.positions(c), perm))[:, None]
        h_world[top] += np.einsum("fjba,fjbc->jac", g, mf @ (wr @ rot[:, perm[top]]))
        parent_rot = np.where((skel.parents >= 0)[None, :, None, None], rot[:, np.maximum(skel.parents, 0)],
                              np.eye(3))
        mean_local += np.einsum("fjba,fjbc->jac", parent_rot, rot)
        frames += len(rot)
    h_world /= max(frames, 1)
    mean_local /= max(frames, 1)
    out = np.empty((n, 3, 3))
    for j in range(n):                                      # parents first
        p = skel.parents[j]
        h = h_world[j] if top[j] else mean_local[j].T @ out[p] @ mean_local[perm[j]]
        out[j] = _snap(_improper_procrustes((h + _offset_term(skel, perm, j))[None])[0])
    return out


def _signed_permutations():
    """The 24 signed permutation matrices of determinant -1."""
    out = []
    for order in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[range(3), order] = signs
            if np.linalg.det(m) < 0:
                out.append(m)
    return np.array(out)


_AXIS_ALIGNED = _signed_permutations()


def _snap(s):
    """``s``, or the axis-aligned reflection within ``SNAP_DEGREES`` of it."""
    near = _AXIS_ALIGNED[np.argmax(np.einsum("kab,ab->k", _AXIS_ALIGNED, s))]
    angle = np.degrees(Rotation.from_matrix(near.T @ s).magnitude())
    return near if angle <= SNAP_DEGREES else s


def mirror_clip(db, clip: int, perm, reflections, plane=None, rotations=None):
    """The mirror image of clip ``clip``: ``(Clip, error)``, a new clip on the
    same skeleton and the largest distance (m) of its joints from where the
    reflection puts them (a skeleton whose sides differ cannot follow).

    ``plane`` = (point, normal) in world coordinates, the normal horizontal;
    by default the character's sagittal plane at the clip's first frame, so
    the mirrored take starts where the take starts, facing the same way.
    ``rotations``: the clip's ``_armature_rotations``, when the caller has them."""
    skel = db.skeleton
    src = db.clips[clip]
    world = skel.world_matrix
    wr = _world_rotation_part(skel)
    pos = db.positions(clip)
    rot = _armature_rotations(db, clip) if rotations is None else rotations
    if plane is None:
        plane = (pos[0, db.root], _lateral(db, pos[:1], perm)[0])
    centre = np.asarray(plane[0], dtype=np.float64)
    m = _reflections(np.asarray(plane[1], dtype=np.float64) / np.linalg.norm(plane[1]))
    # world rotations and positions of the mirror, joint k = m(j) taking j's
    g = m @ (wr @ rot)[:, perm] @ reflections[perm]
    p = centre + (pos[:, perm] - centre) @ m.T
    # back to the armature's frame (world matrix undone), then to local channels
    inv = np.linalg.inv(world)
    pa = p @ inv[:3, :3].T + inv[:3, 3]
    ga = wr.T @ g
    # The joints above the pelvis (a static joint_Root where the take was shot)
    # stay as they are, the pelvis's own channels take the mirror: every clip
    # of the database keeps one convention above the root, the one the
    # synthesis and the gap fill's averaging of channels expect.
    above = ancestors(skel, db.root)
    if above:
        ga[:, above] = rot[:, above]
        pa[:, above] = (pos[:, above] @ inv[:3, :3].T + inv[:3, 3])
    rest = Rotation.from_quat(skel.rest_rotations).as_matrix()
    n_frames, n_joints = src.rotations.shape[:2]
    local = np.empty((n_frames, n_joints, 3, 3))
    trans = np.zeros((n_frames, n_joints, 3))
    moving = np.any(np.abs(src.translations) > 1e-9, axis=0).any(axis=1)
    moving[db.root] = True    # the mirror plane moves the pelvis off its place
    for k in range(n_joints):
        if k in above:
            local[:, k] = Rotation.from_quat(src.rotations[:, k]).as_matrix()
            trans[:, k] = src.translations[:, k]
            continue
        parent = skel.parents[k]
        frame = np.eye(3) if parent < 0 else ga[:, parent]
        local[:, k] = rest[k].T @ np.swapaxes(frame, -1, -2) @ ga[:, k]
        if moving[k] or moving[perm[k]]:
            head = pa[:, k] if parent < 0 else np.einsum("fba,fb->fa", ga[:, parent], pa[:, k] - pa[:, parent])
            trans[:, k] = (head - skel.offsets[k]) @ rest[k]
    quat = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_quat().reshape(n_frames, n_joints, 4)
    # one hemisphere along time, joint by joint (from_matrix picks w >= 0)
    flips = np.sum(quat[1:] * quat[:-1], axis=-1) < 0
    sign = np.concatenate([np.ones((1, n_joints)), np.where(np.cumsum(flips, axis=0) % 2, -1.0, 1.0)])
    quat *= sign[..., None]
    out = Clip(src.name + SUFFIX, quat, trans, fps=src.fps, first_frame=src.first_frame)
    body = np.setdiff1d(np.arange(n_joints), above)
    error = float(np.linalg.norm(forward_kinematics(skel, quat, trans)[:, body] - p[:, body], axis=-1).max())
    return out, error


def _duration(seconds) -> str:
    return f"{seconds / 60:.0f} min" if seconds >= 120 else f"{seconds:.0f} s"


def with_mirrored_clips(db, *, key_poses: bool = False):
    """``db`` with the mirror image of every clip appended (clip ``i`` of the
    original is mirrored as clip ``len(db.clips) + i``), a new database.  Its
    key poses are those of ``db``, same indices; with ``key_poses`` their
    mirror images follow (same type and row).  Raises ``MirrorError`` when
    the skeleton cannot be mirrored."""
    seconds = sum(c.n_frames / c.fps for c in db.clips)
    if seconds > MAX_SECONDS:
        raise MirrorError(f"the takes last {_duration(seconds)}, over the {_duration(MAX_SECONDS)} that "
                          "are mirrored (twice the takes would make every search four times slower)")
    perm = mirror_map(db.skeleton)
    rotations = [_armature_rotations(db, c) for c in range(len(db.clips))]     # once: both passes need them
    reflections = local_reflections(db, perm, rotations)
    mirrored = []
    for c in range(len(db.clips)):
        clip, error = mirror_clip(db, c, perm, reflections, rotations=rotations[c])
        height = float(np.ptp(db.positions(c)[..., db.up]))
        if error > SYMMETRY_TOLERANCE * max(height, 1e-9):
            worst = db.skeleton.names[int(np.argmax(np.abs(np.linalg.norm(db.skeleton.offsets, axis=1)
                                                           - np.linalg.norm(db.skeleton.offsets[perm], axis=1))))]
            raise MirrorError(f"the skeleton's left and right sides differ (clip {db.clips[c].name!r} mirrored "
                              f"is {error:.3g} m off its reflection; bone {worst!r} and its partner differ most)")
        mirrored.append(clip)
    count = len(db.clips)
    kps = list(db.key_poses)
    if key_poses:
        kps += [replace(kp, clip=kp.clip + count, label=(kp.label + SUFFIX) if kp.label else "")
                for kp in db.key_poses]
    return MotionDatabase(db.skeleton, list(db.clips) + mirrored, kps, up_axis=db.up_axis, root=db.root,
                          joint_weights=db.joint_weights)
