"""Pose runs for gap filling (core/gapfill.py): a pose given as frames of any
motion, and the frame arithmetic of playing graph segments, placing a pose,
blending offsets in and fading them out."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .alignment import pairwise_posture_distance, posture_distance
from .database import forward_kinematics
from .inertialize import _apply_rotation_offset, _rotation_offset, decay
from .paths import PathError
from .synthesis import _blend, _Frames, _Placement, blend_weights

# windows compared per matrix product
BLOCK = 4096


@dataclass
class PoseFrames:
    """Frames of a pose sequence outside the graph, skeleton of the database:
    ``rotations`` (n, J, 4) xyzw and ``translations`` (n, J, 3) local channels.
    As a start: the frames up to and including the start pose (the last one).
    As an end: the target pose first, then any frames after it."""

    rotations: np.ndarray
    translations: np.ndarray | None = None
    label: str = ""

    def __post_init__(self):
        rot = np.asarray(self.rotations, dtype=np.float64)
        if rot.ndim == 2:
            rot = rot[None]
        if rot.ndim != 3 or rot.shape[-1] != 4 or len(rot) < 1:
            raise PathError(f"pose {self.label or ''!r}: rotations must be (frames, joints, 4), got {rot.shape}")
        norm = np.linalg.norm(rot, axis=-1, keepdims=True)
        if not np.all(np.isfinite(rot)) or np.any(norm < 1e-9):
            raise PathError(f"pose {self.label or ''!r}: rotations must be finite, non-zero quaternions")
        self.rotations = rot / norm
        tr = np.zeros(rot.shape[:2] + (3,)) if self.translations is None else \
            np.asarray(self.translations, dtype=np.float64)
        if tr.ndim == 2:
            tr = tr[None]
        if tr.shape != rot.shape[:2] + (3,) or not np.all(np.isfinite(tr)):
            raise PathError(f"pose {self.label or ''!r}: translations must be finite, {rot.shape[:2] + (3,)}")
        self.translations = tr

    def __len__(self):
        return len(self.rotations)


def clip_pose(db, clip: int, frame: int, *, before: int = 0, after: int = 0, label: str = "") -> PoseFrames:
    """Rows ``frame - before .. frame + after`` of a database clip (clamped to
    the clip) as PoseFrames: a start with context, or an end with frames after."""
    c = db.clips[int(clip)]
    if not 0 <= frame < c.n_frames:
        raise PathError(f"frame {frame} is outside clip {c.name!r} (0..{c.n_frames - 1})")
    a, b = max(0, frame - before), min(c.n_frames, frame + after + 1)
    return PoseFrames(c.rotations[a:b], c.translations[a:b], label or f"{c.name}:{frame}")


def smoothstep(m: int) -> np.ndarray:
    """``3x^2 - 2x^3`` at x = 1/m .. 1 (m values, the last exactly 1)."""
    x = np.arange(1, m + 1) / float(m)
    return x * x * (3.0 - 2.0 * x)


def _pose_run(rig, pose: PoseFrames) -> _Frames:
    """A pose sequence as a run of frames with the root's world transform."""
    pos, rot = forward_kinematics(rig.db.skeleton, pose.rotations, pose.translations, return_rotations=True)
    root_rot = Rotation.from_matrix(rig.world_rot @ rot[:, rig.root]).as_quat()
    return _Frames(pose.rotations.copy(), pose.translations.copy(), root_rot, pos[:, rig.root].copy())


def _row(frames: _Frames, i: int) -> _Frames:
    return _Frames(frames.rot[i:i + 1], frames.trans[i:i + 1], frames.root_rot[i:i + 1], frames.root_pos[i:i + 1])


def window_row(db, positions, window: int) -> np.ndarray:
    """Windowed distance (m^2 per weighted point) of the cloud ``positions``
    (window, J, 3) against every window of every clip, indexed by the global
    row (``db.clip_offsets``) where the clip's window starts; ``inf`` where no
    window starts (the last window-1 rows of each clip).  One matrix product
    per block of windows (``alignment.pairwise_posture_distance`` on the
    stacked k x J clouds)."""
    k = int(window)
    w = np.tile(np.asarray(db.joint_weights, dtype=np.float64), k)
    keep = w > 0
    query = np.asarray(positions, dtype=np.float64).reshape(1, -1, 3)[:, keep]
    offsets = db.clip_offsets
    out = np.full(int(offsets[-1]), np.inf)
    for c in range(len(db.clips)):
        p = db.positions(c)
        n = len(p) - k + 1
        for b0 in range(0, max(n, 0), BLOCK):
            starts = np.arange(b0, min(b0 + BLOCK, n))
            clouds = p[starts[:, None] + np.arange(k)[None, :]].reshape(len(starts), -1, 3)[:, keep]
            out[offsets[c] + starts] = pairwise_posture_distance(query, clouds, w[keep], up=db.up)[0]
    return out / w.sum()


def _play(rig, db, graph, segments, place):
    """Play segments from a placement: (frames, blended mask, final placement)."""
    k = int(graph.window)
    alpha = blend_weights(k, k)
    blended = (alpha > 0.0) & (alpha < 1.0)
    parts, mask = [], []
    for sg in segments:
        out = place.apply(rig.clip_frames(sg.clip, sg.start, sg.end))
        if sg.kind == "clip":
            parts.append(out)
            mask.append(np.zeros(sg.length, dtype=bool))
        else:
            place = place.compose(_Placement.from_align(db.up, *sg.align))
            inc = place.apply(rig.clip_frames(sg.to_clip, sg.to_start, sg.to_end))
            parts.append(_blend(out, inc, alpha))
            mask.append(blended.copy())
    return _Frames.concat(parts), np.concatenate(mask), place


def _end_row(rig, db, segments, place) -> _Frames:
    """The last played row, placed (placements composed, nothing blended)."""
    for sg in segments[:-1]:
        if sg.kind != "clip":
            place = place.compose(_Placement.from_align(db.up, *sg.align))
    last = segments[-1]
    return place.apply(rig.clip_frames(last.clip, last.end - 1, last.end))


def _add_offset(frames: _Frames, frm: _Frames, to: _Frames, w_local, w_root):
    """Add ``w * (to - frm)`` to every frame: rotations as a fraction of the
    rotation from ``frm`` to ``to`` (left-multiplied), translations linearly.
    ``frm``/``to``: one frame each; ``w_local`` (n,) for the joints' local
    channels, ``w_root`` (n,) for the root's world transform."""
    d = _rotation_offset(to.rot[0], frm.rot[0])                                 # (J, 3)
    rot = _apply_rotation_offset(w_local[:, None, None] * d[None], frames.rot)
    trans = frames.trans + w_local[:, None, None] * (to.trans[0] - frm.trans[0])[None]
    dr = _rotation_offset(to.root_rot[:1], frm.root_rot[:1])[0]
    root_rot = _apply_rotation_offset(w_root[:, None] * dr[None], frames.root_rot)
    root_pos = frames.root_pos + w_root[:, None] * (to.root_pos[0] - frm.root_pos[0])[None]
    return _Frames(rot, trans, root_rot, root_pos)


def _steps(frames: _Frames) -> tuple:
    """Per-frame steps of a run (k-1, ...) per channel: rotations as rotation
    vectors of q[t] * q[t-1]^-1 (left-multiplied, as in _add_offset),
    translations as differences."""
    return (_rotation_offset(frames.rot[1:], frames.rot[:-1]), np.diff(frames.trans, axis=0),
            _rotation_offset(frames.root_rot[1:], frames.root_rot[:-1]), np.diff(frames.root_pos, axis=0))


def carry_velocity(run: _Frames, context: _Frames, span: int, acceleration: float = 0.0) -> _Frames:
    """``run`` (the frames after the start pose) moving off the way the
    ``context`` (frames up to and including the start pose, at least two)
    was moving: its last step, plus ``acceleration`` times its last change
    of step when it holds three frames.  The difference between that step
    and the run's own first one is carried as an offset that starts at zero
    at that rate and decays to zero (``inertialize.decay``) over ``span``
    frames.  A straight blend, or a mean of candidates, otherwise leaves the
    start at its average speed: a fist that was flying stops dead, then
    drifts.  Frames from ``span`` on, and the end pose (the last frame)
    always, are left as they are."""
    n = len(run)
    span = int(min(span, n - 1))
    if span < 1 or len(context) < 2:
        return run
    fields = ("rot", "trans", "root_rot", "root_pos")
    # the context's last two steps (one with a two-frame context), then the run's first
    steps = _steps(_Frames(*(np.concatenate([getattr(context, f)[-3:], getattr(run, f)[:1]]) for f in fields)))
    gap = []
    for s in steps:
        want = s[-2] + (acceleration * (s[-2] - s[-3]) if len(s) > 2 else 0.0)
        gap.append(want - s[-1])
    d_rot, d_trans, d_root, d_pos = gap
    # decay over span + 1 steps from the start pose (t = 0, offset 0): frames t = 1 .. span of the run
    w = decay(span + 1, np.zeros(1), np.ones(1))[1:, 0]                     # (span,)
    rot, trans = run.rot.copy(), run.trans.copy()
    root_rot, root_pos = run.root_rot.copy(), run.root_pos.copy()
    rot[:span] = _apply_rotation_offset(w[:, None, None] * d_rot[None], rot[:span])
    trans[:span] += w[:, None, None] * d_trans[None]
    root_rot[:span] = _apply_rotation_offset(w[:, None] * d_root[None], root_rot[:span])
    root_pos[:span] += w[:, None] * d_pos[None]
    return _Frames(rot, trans, root_rot, root_pos)


def _interpolated(a: _Frames, b: _Frames, n: int) -> _Frames:
    """n frames from just after ``a`` to ``b`` (the last): slerp, lerp."""
    t = np.arange(1, n + 1) / float(n)
    return _blend(_Frames(*(np.repeat(getattr(a, f), n, axis=0) for f in ("rot", "trans", "root_rot", "root_pos"))),
                  _Frames(*(np.repeat(getattr(b, f), n, axis=0) for f in ("rot", "trans", "root_rot", "root_pos"))),
                  1.0 - t)


def _fade(run: _Frames, mask, entry_row, start_row, end_row, k):
    """Offset the played frames so they leave the start pose and arrive on
    the end pose (None: a key pose, reached as played).  Returns (frames,
    blended mask)."""
    n = len(run)
    if end_row is not None:
        # both differences over the whole gap: the straight blend of the two
        # poses plus the played motion's own detail around its endpoints
        ramp = np.arange(1, n + 1) / float(n)
        run = _add_offset(run, entry_row, start_row, 1.0 - ramp, 1.0 - ramp)
        run = _add_offset(run, _row(run, n - 1), end_row, ramp, ramp)
        return run, np.ones(n, dtype=bool)
    m_s = min(k, n)
    w_s = np.zeros(n)
    w_s[:m_s] = 1.0 - smoothstep(m_s)
    return _add_offset(run, entry_row, start_row, w_s, w_s), mask | (w_s > 0)


def _placed_onto(rig, db, pose: _Frames, onto: _Frames) -> _Frames:
    """``pose`` rotated about the vertical and moved on the floor onto ``onto``
    (the 2D transform of the posture distance between their joint clouds)."""
    p = _root_local_cloud(rig, onto)[0]
    q = _root_local_cloud(rig, pose)[0]
    _, th, x0, z0 = posture_distance(p, q, db.joint_weights, up=db.up)
    return _Placement.from_align(db.up, float(th), float(x0), float(z0)).apply(pose)


def _root_local_cloud(rig, run: _Frames) -> np.ndarray:
    """Joint positions (n, J, 3) of a run: the body in the root's world frame
    plus the root's world position (what a viewer compares)."""
    rot, trans = rig.solve_root(run)
    return forward_kinematics(rig.db.skeleton, rot, trans)
