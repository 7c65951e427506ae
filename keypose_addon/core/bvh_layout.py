"""The armature Blender's BVH importer (``io_anim_bvh``) builds for a BVH
skeleton, and the pose channels it keys, as arrays (bpy-free).

The add-on's own importer makes the same armature and the same channels, so
a clip imported either way plays the same joint positions; this module holds
the importer's rules:

* bone head = the joint's rest position (sum of offsets, file axes, scaled);
* bone tail = the end site, else the only child's head, else the mean of
  the children's heads; a tail within 0.001 x scale of the head is moved
  +0.1 x scale along Y, and an edit bone shorter than 0.001 gets its
  parent's head-to-tail vector subtracted from its tail (or the mean bone
  length along Y);
* a bone is connected when the joint has no position channels, its parent
  is not such a zero-length bone and the parent's tail is the joint's head;
* rotation mode: the BVH rotation channels' order ('NATIVE');
* channels: ``R_basis = M^-1 E M`` and ``loc = M^-1 (p - offset)`` with M
  the bone's rest orientation in file axes, E the joint's local rotation and
  p its position channels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .bvh import BVHFile
from .euler import quat_multiply


@dataclass
class BoneLayout:
    names: tuple
    parents: np.ndarray        # (J,)
    heads: np.ndarray          # (J, 3) file axes, scaled
    tails: np.ndarray          # (J, 3)
    connected: np.ndarray      # (J,) bool
    rotation_modes: tuple      # Blender rotation mode per bone
    has_location: np.ndarray   # (J,) bool: the joint has position channels
    has_rotation: np.ndarray   # (J,) bool


def rotation_mode(channels) -> str:
    """Blender rotation mode of a joint's channels ('NATIVE' import): the
    file's channel order ('Zrotation Xrotation Yrotation' -> 'ZXY'; Blender's
    Euler 'ZXY' mode turns about Y first, the intrinsic Z-X-Y of the file)."""
    axes = "".join(c[0].upper() for c in channels if c.lower().endswith("rotation"))
    for axis in "XYZ":              # fewer than three rotation channels: the rest in X-Y-Z order
        if axis not in axes:
            axes += axis
    return axes


def _length(v) -> np.ndarray:
    # mathutils: float32 components, the length summed in double
    v = np.asarray(v, dtype=np.float32).astype(np.float64)
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def bone_layout(bvh: BVHFile) -> BoneLayout:
    """The importer's bones.  Computed in float32, in the importer's order of
    operations (mathutils vectors are float32): its tests for zero-length
    bones compare lengths with 0.001 and tails for equality, so the branches
    it takes depend on the rounding."""
    f32 = np.float32
    skel = bvh.skeleton
    n = skel.n_joints
    parents = np.asarray(skel.parents)
    scale = f32(bvh.scale)
    # the core reader already scaled the offsets in double: undo that to
    # round like the importer (float32 offset times float32 scale)
    raw = np.asarray(skel.offsets, dtype=np.float64) / float(bvh.scale)
    local = raw.astype(f32) * scale
    heads = np.zeros((n, 3), dtype=f32)
    for j in range(n):                      # parents come first
        heads[j] = local[j] + heads[parents[j]] if parents[j] >= 0 else local[j]
    children = [[] for _ in range(n)]
    for j in range(n):
        if parents[j] >= 0:
            children[parents[j]].append(j)
    tails, tails_local = heads.copy(), local.copy()
    for j in range(n):
        kids = children[j]
        if j in bvh.end_sites:
            # the importer keeps the last end site it reads for a joint
            end = (np.asarray(bvh.end_sites[j][-1], dtype=np.float64) / float(bvh.scale)).astype(f32) * scale
            tails[j], tails_local[j] = heads[j] + end, local[j] + end
        elif len(kids) == 1:
            tails[j], tails_local[j] = heads[kids[0]], local[j] + local[kids[0]]
        elif kids:
            inv = f32(1.0 / len(kids))
            world_sum, local_sum = np.zeros(3, dtype=f32), np.zeros(3, dtype=f32)
            for k in kids:
                world_sum = world_sum + heads[k]
                local_sum = local_sum + local[k]
            tails[j], tails_local[j] = world_sum * inv, local[j] + local_sum * inv
        if _length(tails_local[j] - local[j]) <= 0.001 * float(scale):
            tails_local[j, 1] += f32(float(scale) / 10)
            tails[j, 1] += f32(float(scale) / 10)
    # edit-bone pass: bones still shorter than 0.001
    lengths = _length(heads - tails)
    nonzero = _length(local - tails_local)
    mean_length = float(nonzero[nonzero > 0].mean()) if np.any(nonzero > 0) else 0.1
    zero = np.zeros(n, dtype=bool)
    for j in np.flatnonzero(lengths < 0.001):
        zero[j] = True
        p = parents[j]
        ofs = local[p] - tails_local[p] if p >= 0 else np.zeros(3, dtype=f32)
        if p >= 0 and _length(ofs) > 0:
            tails[j] = tails[j] - ofs
        else:
            tails[j, 1] += f32(mean_length)
    has_loc = np.array([any(c.lower().endswith("position") for c in chans) for chans in bvh.channels])
    has_rot = np.array([any(c.lower().endswith("rotation") for c in chans) for chans in bvh.channels])
    connected = np.zeros(n, dtype=bool)
    for j in range(n):
        p = parents[j]
        if p >= 0 and not has_loc[j] and not zero[p] and np.array_equal(tails_local[p], local[j]):
            connected[j] = True
    return BoneLayout(tuple(skel.names), parents, heads.astype(np.float64), tails.astype(np.float64),
                      connected, tuple(rotation_mode(c) for c in bvh.channels), has_loc, has_rot)


def pose_channels(bvh: BVHFile, rest_matrices):
    """The pose channels the importer keys, for the clip of ``bvh`` on bones
    whose rest orientations in FILE axes are ``rest_matrices`` (J, 3, 3)
    (an armature built from another file of the same skeleton may be given:
    the clip then plays on that armature's rest pose, as the add-on's
    retargeting does).  Returns ``(rotations (F, J, 4) xyzw, locations (F, J, 3))``."""
    m = np.asarray(rest_matrices, dtype=np.float64)
    clip = bvh.clip
    q_rest = Rotation.from_matrix(m).as_quat()                   # (J, 4), a few bones
    q_rest_inv = q_rest * np.array([-1.0, -1.0, -1.0, 1.0])
    # M^T E M as quaternions, all frames and joints at once
    rotations = quat_multiply(quat_multiply(q_rest_inv[None], clip.rotations), q_rest[None])
    locations = np.einsum("jba,fjb->fja", m, clip.translations)  # M^T (p - offset)
    return rotations, locations
