"""Foot locking: planted feet stay where they were planted, legs solved by IK.

Two-bone IK (``two_bone_ik``).  Hip, knee and ankle positions and a target
for the ankle: the ankle goes to the target along the hip -> target axis
(the leg straightens toward a target it cannot reach, never past its
length), the knee keeps its side: its offset from the pose's hip -> ankle
line (the pose's bend) is carried onto the new axis, so the knee direction
of the pose is kept and cannot flip; an almost straight leg takes the
motion's average knee-forward direction in the thigh's frame.
Bone lengths are kept exactly.  Everything is vectorised over frames.

Writing back (``solve_legs``).  The new joint positions become local
rotations (x, y, z, w) in the joint model of ``core.database``
(``P_j = P_parent @ T(offset_j) @ R(rest_j) @ T(loc_j) @ R(q_j)``): the
thigh turns by the smallest rotation taking the old knee onto the new one,
the shin likewise for the ankle, and the ankle's local rotation is solved
so that the foot keeps its world orientation, turned about the vertical by
the foot's heading offset when one is given -- the toe moves rigidly with
the ankle.

Locking (``lock_feet``).  Per leg and per frame one contact point is the
pivot: the toe when it is planted, else the ankle when it is.  When and
where each foot is held is planned by ``core.lockplan.plan_lock``: plants
(a floor position held exactly: the two horizontal axes; height stays the
pose's), slides between them and smooth eases in and out; a flat foot (ankle
and toe planted) also holds its heading, the same way (at most ``MAX_YAW``
off the pose's).  Key-pose frames (the requested poses, endpoints included)
keep their pose.  A plant holds the foot at most ``MAX_OFFSET_M`` from where
the pose has it; beyond, the foot re-plants.  The pelvis is lowered only on
frames where a leg cannot reach its target (more than ``REACH`` of its
length, or the pose's own reach if that is larger), by the smallest amount
that lets it, smoothed over a few frames, at most ``MAX_DROP_M``.  A target
within ``SOFT_REACH`` of the leg's full length is eased toward it
(``soft_reach``: the knee straightens smoothly instead of snapping, which
on the fight set halved the frames over the source's acceleration p99); the
foot then falls a little short there and is not held.  A foot
is *planted* on a frame when its contact flag says so and its lock is fully
on there (``held``: a plant frame whose ankle reaches its target within
``REACH_MISS_M``); the tests check those frames stay within 1 cm.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from .alignment import floor_axes
from .database import forward_kinematics
from .lockplan import REFERENCE_FPS, frames_at as _frames, plan_lock, smoothstep
from .resample import nominal_fps

# Frame counts below are frames at 30 fps (REFERENCE_FPS); at another rate
# they cover the same time (``frame_scale``).
KEY_FRAMES = 6          # frames over which the lock fades out toward a key pose
REACH = 0.98            # share of the leg length a lock may use before the pelvis is lowered
PELVIS_SMOOTH = 4       # half-width (frames) of the pelvis drop's smoothing
MAX_OFFSET_M = 0.3      # a plant holds the foot at most this far from the pose (else it re-plants)
SOFT_REACH = 0.02       # share of the leg length over which a reach eases toward full length
REACH_MISS_M = 0.002    # an ankle further than this from its target is not held
MAX_DROP_M = 0.06       # the pelvis comes down at most this far
MAX_YAW = 0.25          # radians a flat foot's heading is held at most from the pose's


def _unit(v, eps=1e-12):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps), n[..., 0]


def swing(a, b) -> np.ndarray:
    """(n, 3, 3) smallest rotations taking the directions of ``a`` onto those of ``b``."""
    a, _ = _unit(np.asarray(a, dtype=np.float64))
    b, _ = _unit(np.asarray(b, dtype=np.float64))
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.einsum("...i,...i->...", a, b)
    angle = np.arctan2(s, c)
    # opposite vectors: any axis perpendicular to a
    perp = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    axis = np.where((s < 1e-12)[..., None] & (c < 0)[..., None], perp, axis)
    axis, _ = _unit(axis)
    return Rotation.from_rotvec((axis * angle[..., None]).reshape(-1, 3)).as_matrix().reshape(a.shape + (3,))


def knee_bend(hip, knee, ankle):
    """(n, 3) the knee's offset from the hip -> ankle line: the pose's bend direction."""
    rel = knee - hip
    ua, _ = _unit(ankle - hip)
    return rel - np.einsum("ni,ni->n", rel, ua)[:, None] * ua


def two_bone_ik(hip, knee, ankle, target, hint=None):
    """New (knee, ankle) positions (n, 3) reaching ``target`` with the
    thigh and shin lengths of the pose, the knee bent the way the pose
    bends it (its offset from the hip -> ankle line, carried onto the hip ->
    target axis; ``hint`` (n, 3), a steady knee-forward direction, decides for
    an almost straight leg).  An unreachable target straightens the leg toward it."""
    hip, knee, ankle, target = (np.asarray(x, dtype=np.float64) for x in (hip, knee, ankle, target))
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(ankle - knee, axis=-1)
    u, d = _unit(target - hip)
    lo = np.abs(l1 - l2) + 1e-9
    hi = (l1 + l2) * (1.0 - 1e-9)
    dc = np.clip(d, lo, hi)
    pole = knee_bend(hip, knee, ankle)
    if hint is not None:
        h_unit, _ = _unit(np.asarray(hint, dtype=np.float64))
        pole = pole + 0.02 * l1[:, None] * h_unit
    pole = pole - np.einsum("ni,ni->n", pole, u)[:, None] * u
    still = np.linalg.norm(pole, axis=-1) < 1e-9
    fallback = np.cross(u, np.where(np.abs(u[:, :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    n, _ = _unit(np.where(still[:, None], fallback, pole))
    a = (l1 * l1 - l2 * l2 + dc * dc) / (2.0 * dc)
    h = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
    new_knee = hip + a[:, None] * u + h[:, None] * n
    new_ankle = hip + dc[:, None] * u
    return new_knee, new_ankle


def _local_from_world(rest, parent_world, world):
    """R(q) = R(rest)^T W_parent^T W (pose space), as xyzw quaternions."""
    m = rest.T @ np.swapaxes(parent_world, -1, -2) @ world
    return Rotation.from_matrix(m).as_quat()


def _same_sign(q, ref):
    flip = np.sum(q * ref, axis=-1) < 0
    q = q.copy()
    q[flip] *= -1.0
    return q


def solve_legs(skeleton, rotations, translations, legs, targets, frames=None, turns=None, up=2):
    """Local rotations with each leg's ankle moved to ``targets[i] (F, 3)``
    (world positions; NaN rows = leave the leg) and the foot turned by
    ``turns[i] (F,)`` radians about the vertical axis ``up`` (None: the
    foot keeps its world orientation).  ``frames``: FK output
    ``(positions, pose-space world rotations)`` of the input, if at hand."""
    rotations = np.array(rotations, dtype=np.float64)
    if frames is None:
        frames = forward_kinematics(skeleton, rotations, translations, return_rotations=True)
    pos, wrot = frames
    w = skeleton.world_matrix[:3, :3]
    scale = float(np.cbrt(np.linalg.det(w))) if np.linalg.det(w) > 0 else 1.0
    m = w / scale
    rest = Rotation.from_quat(skeleton.rest_rotations).as_matrix()
    turns = [None] * len(legs) if turns is None else turns
    axis = np.zeros(3)
    axis[up] = 1.0
    for leg, target, turn in zip(legs, targets, turns):
        target = np.asarray(target, dtype=np.float64)
        sel = np.flatnonzero(np.all(np.isfinite(target), axis=1))
        if not len(sel):
            continue
        # the knee's forward direction in the thigh's frame, averaged over the
        # motion (weighted by how bent the knee is), for legs almost straight
        bend = knee_bend(pos[:, leg.hip], pos[:, leg.knee], pos[:, leg.ankle])
        local = (np.swapaxes(wrot[:, leg.hip], -1, -2) @ (bend @ m)[:, :, None])[:, :, 0].sum(axis=0)
        hint = (wrot[sel, leg.hip] @ local) @ m.T
        hip, knee, ankle = pos[sel, leg.hip], pos[sel, leg.knee], pos[sel, leg.ankle]
        new_knee, new_ankle = two_bone_ik(hip, knee, ankle, target[sel], hint=hint)
        d1 = swing(knee - hip, new_knee - hip)                               # world space
        d2 = swing((d1 @ (ankle - knee)[:, :, None])[:, :, 0], new_ankle - new_knee)
        p1 = m.T @ d1 @ m                                                   # pose space: M^T D M
        p2 = m.T @ d2 @ m
        par = int(skeleton.parents[leg.hip])
        w_par = wrot[sel, par] if par >= 0 else np.broadcast_to(np.eye(3), (len(sel), 3, 3))
        w_hip = p1 @ wrot[sel, leg.hip]
        w_knee = p2 @ p1 @ wrot[sel, leg.knee]
        w_ankle = wrot[sel, leg.ankle]
        if turn is not None:
            yaw = Rotation.from_rotvec(np.asarray(turn, dtype=np.float64)[sel, None] * axis).as_matrix()
            w_ankle = m.T @ yaw @ m @ w_ankle
        for j, parent_w, world in ((leg.hip, w_par, w_hip), (leg.knee, w_hip, w_knee),
                                   (leg.ankle, w_knee, w_ankle)):
            q = _local_from_world(rest[j], parent_w, world)
            rotations[sel, j] = _same_sign(q, rotations[sel, j])
    return rotations


def frame_scale(fps) -> float:
    """Frames at ``fps`` per frame at 30 fps (1.0 for 30 fps capture)."""
    return nominal_fps(fps) / REFERENCE_FPS


def key_weights(n, key_frames, width=KEY_FRAMES):
    """(n,) 0 on the key-pose frames, rising smoothly to 1 ``width`` frames away."""
    if n == 0:
        return np.zeros(0)
    keys = np.unique(np.clip(np.asarray(list(key_frames), dtype=np.int64), 0, n - 1))
    if not len(keys):
        return np.ones(n)
    t = np.arange(n)
    idx = np.searchsorted(keys, t)
    left = keys[np.maximum(idx - 1, 0)]
    right = keys[np.minimum(idx, len(keys) - 1)]
    dist = np.minimum(np.abs(t - left), np.abs(t - right))
    return smoothstep(dist / float(max(width, 1)))


def _pelvis_drop(pos, legs, targets, up):
    """(F,) how far the pelvis must come down for every leg to reach."""
    drop = np.zeros(len(pos))
    for leg, target in zip(legs, targets):
        ok = np.all(np.isfinite(target), axis=1)
        hip = pos[:, leg.hip]
        length = (np.linalg.norm(pos[:, leg.knee] - hip, axis=-1)
                  + np.linalg.norm(pos[:, leg.ankle] - pos[:, leg.knee], axis=-1))
        own = np.linalg.norm(pos[:, leg.ankle] - hip, axis=-1)
        reach = np.minimum(np.maximum(REACH * length, own), length * (1.0 - 1e-6))
        d = np.where(ok[:, None], target, pos[:, leg.ankle]) - hip
        dz = d[:, up]
        horiz2 = np.sum(d * d, axis=1) - dz * dz
        room = np.sqrt(np.maximum(reach * reach - horiz2, 0.0))
        need = np.maximum(-dz - room, 0.0)                 # target below the hip: dz < 0
        need[np.linalg.norm(d, axis=1) <= reach] = 0.0
        drop = np.maximum(drop, np.where(ok, need, 0.0))
    return drop


def lower_pelvis(skeleton, translations, wrot, root, drop, up):
    """Local translations with the root moved down by ``drop (F,)`` metres (world)."""
    trans = np.array(translations, dtype=np.float64)
    w = skeleton.world_matrix[:3, :3]
    scale = float(np.cbrt(np.linalg.det(w))) if np.linalg.det(w) > 0 else 1.0
    m = w / scale
    rest = Rotation.from_quat(skeleton.rest_rotations).as_matrix()
    delta = np.zeros((len(drop), 3))
    delta[:, up] = -drop / scale
    par = int(skeleton.parents[root])
    w_par = wrot[:, par] if par >= 0 else np.broadcast_to(np.eye(3), (len(drop), 3, 3))
    # world delta = scale * M W_parent R(rest_root) dloc
    dloc = (np.swapaxes(w_par, -1, -2) @ (delta @ m)[:, :, None])[:, :, 0] @ rest[root]
    trans[:, root] += dloc
    return trans


def _descendants(parents, root):
    """Indices of ``root`` and every joint below it (parents come first)."""
    below = np.zeros(len(parents), dtype=bool)
    below[root] = True
    for j, p in enumerate(parents):
        if p >= 0 and below[p]:
            below[j] = True
    return np.flatnonzero(below)


def soft_reach(pos, leg, target, soft=SOFT_REACH):
    """Targets (F, 3) pulled toward the hip where they come within ``soft`` x
    the leg's length of its full reach: the distance eases exponentially
    toward the length instead of hitting it, so the knee straightens smoothly
    rather than snapping (the foot then falls short, and is not held)."""
    hip = pos[:, leg.hip]
    length = (np.linalg.norm(pos[:, leg.knee] - hip, axis=-1)
              + np.linalg.norm(pos[:, leg.ankle] - pos[:, leg.knee], axis=-1))
    d = np.linalg.norm(target - hip, axis=-1)
    zone = soft * length
    start = length - zone
    eased = start + zone * (1.0 - np.exp(-np.maximum(d - start, 0.0) / np.maximum(zone, 1e-12)))
    far = np.isfinite(d) & (d > start)
    out = target.copy()
    out[far] = hip[far] + (target[far] - hip[far]) * (eased[far] / d[far])[:, None]
    return out


def _drop_pelvis(db, translations, pos, wrot, legs, targets, weight, scale):
    """``(translations, positions, drop (F,))`` with the pelvis lowered where a
    leg cannot reach its target (smoothed, zero on key-pose frames: ``weight``,
    at most ``MAX_DROP_M``); feet without a target stay where they were."""
    sk = db.skeleton
    drop = _pelvis_drop(pos, legs, targets, db.up)
    if drop.max() <= 0:
        return translations, pos, drop
    width = 2 * _frames(PELVIS_SMOOTH, scale) + 1
    drop = ndimage.uniform_filter1d(ndimage.maximum_filter1d(drop, width, mode="nearest"), width,
                                    mode="nearest") * weight
    drop = MAX_DROP_M * np.tanh(drop / MAX_DROP_M)
    translations = lower_pelvis(sk, translations, wrot, db.root, drop, db.up)
    low = drop > 0
    for leg, target in zip(legs, targets):      # feet stay where they were while the pelvis drops
        keep = low & ~np.all(np.isfinite(target), axis=1)
        target[keep] = pos[keep, leg.ankle]
    # the root and everything below it come down; rotations do not change
    pos = pos.copy()
    pos[:, _descendants(sk.parents, db.root), db.up] -= drop[:, None]
    return translations, pos, drop


def lock_feet(db, rotations, translations, point_contacts, key_frames, *, contacts=None):
    """Foot-locked local channels of an output motion.

    ``point_contacts (F, P)``: planted contact points (``FootContacts.points``
    order) of every output frame; ``key_frames``: output frames that must
    keep their pose.  Returns ``(rotations, translations, info, held)``;
    info is a JSON-safe dict (locked frames, largest foot offset, pelvis
    drop), ``held (F, n_feet)`` the frames where a foot's lock is fully on
    and its leg reaches (core/lockplan.py: ease and slide frames are not
    held; with the contact flag, held frames are the *planted* ones)."""
    from .contacts import foot_contacts

    fc = contacts if contacts is not None else foot_contacts(db)
    sk = db.skeleton
    info = {"foot_lock": False, "locked_frames": 0, "foot_lock_offset_max_m": 0.0, "pelvis_drop_max_m": 0.0}
    if not fc.legs or len(rotations) < 2:
        if fc.warning:
            info["foot_lock_warning"] = fc.warning
        return rotations, translations, info, np.zeros((len(rotations), len(fc.legs)), dtype=bool)
    pc = np.asarray(point_contacts, dtype=bool)
    pos, wrot = forward_kinematics(sk, rotations, translations, return_rotations=True)
    a, b = floor_axes(db.up)
    n = len(pos)
    scale = frame_scale(db.clips[0].fps)
    targets, locked = [], np.zeros(n, dtype=bool)
    largest = 0.0
    turns, held = [], np.zeros((n, len(fc.legs)), dtype=bool)
    for f, leg in enumerate(fc.legs):
        cols = np.flatnonzero(fc.point_leg == f)
        joints = fc.points[cols]
        floor_xy = pos[:, joints][..., [a, b]]
        # pivot: the last planted point of the leg (the toe before the ankle)
        planted = pc[:, cols]
        order = np.arange(len(cols))[None, :]
        pivots = np.where(planted.any(axis=1), np.max(np.where(planted, order, -1), axis=1), -1)
        off, held[:, f] = plan_lock(floor_xy, pivots, key_frames, limit=MAX_OFFSET_M, scale=scale)
        turn = np.zeros(n)
        if len(cols) > 1:
            # a flat foot (both points planted) also keeps its heading
            toe_dir = floor_xy[:, 1] - floor_xy[:, 0]
            heading = np.unwrap(np.arctan2(toe_dir[:, 1], toe_dir[:, 0]))
            flat = np.where(planted.all(axis=1), 0, -1)
            turn = plan_lock(np.stack([heading, np.zeros(n)], axis=1)[:, None, :], flat, key_frames,
                             limit=MAX_YAW, scale=scale)[0][:, 0]
        size = np.linalg.norm(off, axis=1)
        largest = max(largest, float(size.max()))
        moved = (size > 1e-9) | (np.abs(turn) > 1e-9)
        locked |= pivots >= 0
        # ankle target: the pivot moved by the offset, the ankle turned about it
        piv = np.take_along_axis(floor_xy, np.maximum(pivots, 0)[:, None, None], axis=1)[:, 0]
        arm = floor_xy[:, 0] - piv
        c, si = np.cos(turn), np.sin(turn)
        ankle_xy = piv + off + np.stack([c * arm[:, 0] - si * arm[:, 1], si * arm[:, 0] + c * arm[:, 1]], axis=1)
        target = np.full((n, 3), np.nan)
        target[moved] = pos[moved, leg.ankle]
        target[moved, a] = ankle_xy[moved, 0]
        target[moved, b] = ankle_xy[moved, 1]
        targets.append(target)
        turns.append(turn)
    translations, pos, drop = _drop_pelvis(db, translations, pos, wrot, fc.legs, targets,
                                           key_weights(n, key_frames, _frames(KEY_FRAMES, scale)), scale)
    soft = [soft_reach(pos, leg, target) for leg, target in zip(fc.legs, targets)]
    rotations = solve_legs(sk, rotations, translations, fc.legs, soft, frames=(pos, wrot), turns=turns, up=db.up)
    # a frame whose leg cannot reach its target is not held
    ankles = forward_kinematics(sk, rotations, translations)[:, [leg.ankle for leg in fc.legs]]
    miss = np.linalg.norm(ankles - np.stack(targets, axis=1), axis=-1)
    held &= ~(miss > REACH_MISS_M)
    info.update({"foot_lock": True, "locked_frames": int(locked.sum()), "foot_lock_offset_max_m": largest,
                 "pelvis_drop_max_m": float(drop.max()), "held_foot_frames": [int(h) for h in held.sum(axis=0)]})
    return rotations, translations, info, held
