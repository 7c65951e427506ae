"""Motion database on plain arrays: skeleton, clips, key poses, forward kinematics.

Transform convention (the one Blender uses for pose bones, so data read from
a scene round-trips exactly): the pose matrix of joint ``j`` is

    P_j = P_parent @ T(offset_j) @ R(rest_j) @ T(loc_j) @ R(q_j)

with ``offset_j``/``rest_j`` the rest transform relative to the parent and
``loc_j``/``q_j`` the animated local location and rotation.  A BVH file is the
special case ``rest_j = identity`` and ``loc_j = channel - offset_j``.
World positions are ``world_matrix @ P_j`` (the armature object transform,
or the axis/unit conversion of a BVH file).

Quaternions are in scipy order (x, y, z, w) throughout the core.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .alignment import floor_axes
from .limbs import find_roles, structural_joint_weights

AXES = {"X": 0, "Y": 1, "Z": 2}

_SUFFIX = re.compile(r"^(.*?)[._\-\s]+\d+$")


def key_pose_type(name: str) -> str:
    """The key-pose type of a marker name: the name without Blender's numeric
    suffix (``punch.003`` -> ``punch``, ``kick_2`` -> ``kick``).  Surrounding
    whitespace is dropped; the case is kept.  A name that is only digits (or
    empty) has no type and gives ``""``."""
    text = (name or "").strip()
    match = _SUFFIX.match(text)
    if match and match.group(1).strip():
        text = match.group(1).strip()
    if not text or text.isdigit():
        return ""
    return text


def _as_quat_array(q, shape_prefix) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape != tuple(shape_prefix) + (4,):
        raise ValueError(f"expected quaternions of shape {tuple(shape_prefix) + (4,)}, got {q.shape}")
    norms = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(norms < 1e-12):
        raise ValueError("quaternions must be finite and non-zero")
    return q / norms


@dataclass
class Skeleton:
    """Joint hierarchy.  ``parents[j] < j`` (parents come first), -1 for roots."""

    names: tuple
    parents: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray | None = None
    world_matrix: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        self.names = tuple(self.names)
        n = len(self.names)
        self.parents = np.asarray(self.parents, dtype=np.int64).reshape(n)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(n, 3)
        if self.rest_rotations is None:
            self.rest_rotations = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        self.rest_rotations = _as_quat_array(self.rest_rotations, (n,))
        self.world_matrix = np.asarray(self.world_matrix, dtype=np.float64).reshape(4, 4)
        if n == 0:
            raise ValueError("a skeleton needs at least one joint")
        if len(set(self.names)) != n:
            raise ValueError("joint names must be unique")
        for j, p in enumerate(self.parents):
            if p >= j or p < -1:
                raise ValueError(f"joint {self.names[j]!r}: parent index {p} must be -1 or come before it")
        if not np.all(np.isfinite(self.offsets)) or not np.all(np.isfinite(self.world_matrix)):
            raise ValueError("skeleton offsets and world matrix must be finite")

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r}; joints are: {', '.join(self.names)}") from None


@dataclass
class Clip:
    """One action/BVH take: ``rotations`` (F, J, 4) and ``translations`` (F, J, 3)
    are the animated local channels; row 0 is source frame ``first_frame``."""

    name: str
    rotations: np.ndarray
    translations: np.ndarray | None = None
    fps: float = 30.0
    first_frame: int = 0

    def __post_init__(self):
        rot = np.asarray(self.rotations, dtype=np.float64)
        if rot.ndim != 3 or rot.shape[-1] != 4:
            raise ValueError(f"clip {self.name!r}: rotations must be (frames, joints, 4), got {rot.shape}")
        self.rotations = _as_quat_array(rot, rot.shape[:2])
        if self.translations is None:
            self.translations = np.zeros(rot.shape[:2] + (3,))
        self.translations = np.asarray(self.translations, dtype=np.float64)
        if self.translations.shape != rot.shape[:2] + (3,):
            raise ValueError(f"clip {self.name!r}: translations must be {rot.shape[:2] + (3,)}")
        if not np.all(np.isfinite(self.translations)):
            raise ValueError(f"clip {self.name!r}: translations must be finite")
        if rot.shape[0] < 1:
            raise ValueError(f"clip {self.name!r} has no frames")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"clip {self.name!r}: fps must be positive")

    @property
    def n_frames(self) -> int:
        return self.rotations.shape[0]


@dataclass(frozen=True)
class KeyPose:
    """A marked posture: row ``row`` of clip ``clip`` (index into the database)."""

    clip: int
    row: int
    type: str
    label: str = ""


def _quat_matrices(quat, block: int = 32768) -> np.ndarray:
    """``Rotation.from_quat(quat).as_matrix()`` for (N, 4) xyzw quaternions,
    bit for bit (same normalisation and products, same order), in plain
    numpy over blocks that stay in cache: scipy's per-quaternion loop was
    most of the forward-kinematics time."""
    quat = np.asarray(quat, dtype=np.float64)
    out = np.empty((len(quat), 3, 3))
    for lo in range(0, len(quat), block):
        q = np.ascontiguousarray(quat[lo:lo + block].T)
        norm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if not np.all(norm > 0):      # let scipy raise its own error
            return Rotation.from_quat(quat).as_matrix()
        x, y, z, w = q / norm
        x2, y2, z2, w2 = x * x, y * y, z * z, w * w
        xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
        m = out[lo:lo + block]
        m[:, 0, 0] = x2 - y2 - z2 + w2
        m[:, 1, 0] = 2 * (xy + zw)
        m[:, 2, 0] = 2 * (xz - yw)
        m[:, 0, 1] = 2 * (xy - zw)
        m[:, 1, 1] = - x2 + y2 - z2 + w2
        m[:, 2, 1] = 2 * (yz + xw)
        m[:, 0, 2] = 2 * (xz + yw)
        m[:, 1, 2] = 2 * (yz - xw)
        m[:, 2, 2] = - x2 - y2 + z2 + w2
    return out


def forward_kinematics(skeleton: Skeleton, rotations, translations=None, *, return_rotations=False):
    """World joint positions (F, J, 3) for all frames at once.

    The loop is over joints (a few dozen), every step is vectorised over
    frames.  With ``return_rotations`` also returns the world rotation
    matrices (F, J, 3, 3) of the pose (before ``world_matrix``)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    n_frames, n_joints = rotations.shape[:2]
    if n_joints != skeleton.n_joints:
        raise ValueError(f"pose has {n_joints} joints, skeleton has {skeleton.n_joints}")
    # Joint-major (J, F, ...) so every per-joint slice is contiguous: numpy's
    # batched 3x3 matmul on strided slices is about 20x slower.
    local = _quat_matrices(rotations.transpose(1, 0, 2).reshape(-1, 4))
    local = local.reshape(n_joints, n_frames, 3, 3)
    rest = Rotation.from_quat(skeleton.rest_rotations).as_matrix()
    if translations is None:
        translations = np.zeros((n_frames, n_joints, 3))
    trans = np.ascontiguousarray(np.asarray(translations, dtype=np.float64).transpose(1, 0, 2))
    world_rot = np.empty((n_joints, n_frames, 3, 3))
    world_pos = np.empty((n_joints, n_frames, 3))
    for j, p in enumerate(skeleton.parents):
        head = skeleton.offsets[j] + trans[j] @ rest[j].T
        rot = rest[j] @ local[j]
        if p < 0:
            world_pos[j] = head
            world_rot[j] = rot
        else:
            world_pos[j] = world_pos[p] + (world_rot[p] @ head[:, :, None])[:, :, 0]
            world_rot[j] = world_rot[p] @ rot
    world_pos = world_pos.transpose(1, 0, 2)
    m = skeleton.world_matrix
    world_pos = world_pos @ m[:3, :3].T + m[:3, 3]
    if return_rotations:
        return world_pos, world_rot.transpose(1, 0, 2, 3)
    return world_pos


class MotionDatabase:
    """Skeleton + clips + key poses, with cached world positions.

    ``up_axis`` is the vertical axis of the positions (Blender: ``"Z"``); the
    two others span the floor.  ``root`` is the joint that carries the travel
    (for a BVH with a ``joint_Root`` above ``Hips`` it is ``Hips``); by default
    the first joint below the top of the hierarchy that has several children."""

    def __init__(self, skeleton: Skeleton, clips, key_poses=(), *, up_axis: str = "Z",
                 root: int | None = None, joint_weights=None):
        self.skeleton = skeleton
        self.clips = list(clips)
        if not self.clips:
            raise ValueError("the motion database needs at least one clip")
        for clip in self.clips:
            if clip.rotations.shape[1] != skeleton.n_joints:
                raise ValueError(f"clip {clip.name!r} has {clip.rotations.shape[1]} joints, "
                                 f"skeleton has {skeleton.n_joints}")
        up_axis = up_axis.upper()
        if up_axis not in AXES:
            raise ValueError(f"up_axis must be X, Y or Z, not {up_axis!r}")
        self.up_axis = up_axis
        self.up = AXES[up_axis]
        self.floor = floor_axes(self.up)
        self.key_poses = list(key_poses)
        for kp in self.key_poses:
            if not 0 <= kp.clip < len(self.clips):
                raise ValueError(f"key pose {kp.label or kp.type!r}: clip index {kp.clip} out of range")
            if not 0 <= kp.row < self.clips[kp.clip].n_frames:
                raise ValueError(f"key pose {kp.label or kp.type!r}: row {kp.row} outside clip "
                                 f"{self.clips[kp.clip].name!r} (0..{self.clips[kp.clip].n_frames - 1})")
        self.root = self._detect_root() if root is None else int(root)
        self._positions: dict[int, np.ndarray] = {}
        # Joint weights and feet come from the skeleton's structure
        # (core/limbs.py), on a sample of frames: renaming bones changes nothing.
        self.roles = find_roles(skeleton, self._sample_positions(), self.root, self.up)
        if joint_weights is None:
            joint_weights = structural_joint_weights(skeleton, self.roles)
        self.joint_weights = np.asarray(joint_weights, dtype=np.float64).reshape(skeleton.n_joints)
        if np.any(self.joint_weights < 0) or self.joint_weights.sum() <= 0:
            raise ValueError("joint weights must be non-negative with a positive sum")

    def _sample_positions(self, count: int = 600) -> np.ndarray:
        """World positions of about ``count`` frames spread over all clips."""
        step = max(1, int(np.ceil(self.n_frames / count)))
        rot = np.concatenate([c.rotations[::step] for c in self.clips])
        trans = np.concatenate([c.translations[::step] for c in self.clips])
        return forward_kinematics(self.skeleton, rot, trans)

    def _detect_root(self) -> int:
        # The pelvis: walk down the single-child chain from the first root to
        # the first joint that branches.  A static "joint_Root"/"root" bone
        # above the hips is skipped; the synthesis bakes such ancestors into
        # the root's world transform.
        parents = self.skeleton.parents
        j = 0
        while True:
            children = np.flatnonzero(parents == j)
            if len(children) != 1:
                return j
            j = int(children[0])

    # -- sizes and indexing -------------------------------------------------
    @property
    def n_frames(self) -> int:
        return int(sum(c.n_frames for c in self.clips))

    @property
    def clip_offsets(self) -> np.ndarray:
        """(C + 1,) start of each clip in the concatenated frame index."""
        return np.concatenate([[0], np.cumsum([c.n_frames for c in self.clips])]).astype(np.int64)

    @property
    def types(self) -> list[str]:
        return sorted({kp.type for kp in self.key_poses})

    def key_pose_index(self, key, *, types: bool = True) -> int:
        """Index of a key pose: an index (checked), a marker label, or with
        ``types`` a type name (its first key pose).  A key pose without a
        label answers to its type.  Raises ``IndexError`` for an index out of
        range and ``KeyError`` for an unknown name; callers turn both into
        their own user-facing message."""
        if isinstance(key, (int, np.integer)):
            if not 0 <= int(key) < len(self.key_poses):
                raise IndexError(int(key))
            return int(key)
        text = str(key)
        for i, kp in enumerate(self.key_poses):
            if (kp.label or kp.type) == text:
                return i
        if types:
            for i, kp in enumerate(self.key_poses):
                if kp.type == text:
                    return i
        raise KeyError(text)

    def key_pose_global_frames(self) -> np.ndarray:
        offsets = self.clip_offsets
        return np.array([offsets[kp.clip] + kp.row for kp in self.key_poses], dtype=np.int64)

    # -- poses ----------------------------------------------------------------
    def positions(self, clip: int) -> np.ndarray:
        """World joint positions of one clip, (F, J, 3), cached."""
        if clip not in self._positions:
            c = self.clips[clip]
            self._positions[clip] = forward_kinematics(self.skeleton, c.rotations, c.translations)
        return self._positions[clip]

    def all_positions(self) -> np.ndarray:
        """World joint positions of every frame, clips concatenated, (N, J, 3)."""
        return np.concatenate([self.positions(c) for c in range(len(self.clips))], axis=0)

    def key_pose_positions(self) -> np.ndarray:
        """(K, J, 3) joint positions of the key poses."""
        if not self.key_poses:
            return np.zeros((0, self.skeleton.n_joints, 3))
        return np.stack([self.positions(kp.clip)[kp.row] for kp in self.key_poses])

    def estimate_bytes(self, window: int = 1) -> int:
        """Rough memory the core needs for this database (positions and the
        per-block work of the windowed distance), for refusing oversized input
        before allocating it."""
        return estimate_database_bytes(self.n_frames, self.skeleton.n_joints, window)


def ancestors(skeleton, joint: int) -> list:
    """The joints above ``joint``, nearest first (for the pelvis: a static
    ``joint_Root`` where the take was shot)."""
    out, j = [], int(skeleton.parents[joint])
    while j >= 0:
        out.append(j)
        j = int(skeleton.parents[j])
    return out


def estimate_database_bytes(n_frames: int, n_joints: int, window: int = 1) -> int:
    """``MotionDatabase.estimate_bytes`` from sizes alone, so the glue can
    refuse oversized input before reading it."""
    n, joints = int(n_frames), int(n_joints)
    return int(n * joints * (3 * 8 + 4 * 8 + 3 * 8) + n * 3 * joints * 4 * 4)
