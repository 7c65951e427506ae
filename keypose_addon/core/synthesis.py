"""Motion synthesis: play the segments of one or more paths, blend transitions.

Clip pieces replay the original frames.  A transition piece blends the
outgoing rows ``A[i .. i+k-1]`` with the incoming rows ``B[j-k+1 .. j]``
(the incoming clip first moved by the edge's 2D alignment) with Kovar's ease

    alpha(p) = 2((p+1)/k)^3 - 3((p+1)/k)^2 + 1,   p = 0 .. k-1,

alpha weighing the outgoing clip: joint rotations by slerp (geodesic, via
scipy Rotation), the root's world position (height included) linearly and
its world orientation by slerp, other local translations linearly.

Root handling.  ``db.root`` is the pelvis.  Its ancestors (e.g. a static
``joint_Root`` above ``Hips``) are baked into the root's world transform
(forward kinematics down to the root, ``skeleton.world_matrix`` included);
alignment and blending act on that world transform, and the output keeps the
ancestors at rest (identity rotation, zero location) with the root's local
channels solved so that forward kinematics of the output reproduces the
intended world transform.

Placement.  The first frame stays where key pose A is in the source.  Every
transition composes its alignment onto the running placement, so each piece
continues where the previous one left off -- across the segments of a
sequence too (segment i+1 starts on segment i's last frame, the shared key
pose, which is written once).

Timing.  A path with ``target_frames = N`` is resampled to exactly N frames
by a uniform (linear) time warp ``t(n) = n (M-1)/(N-1)``: monotone, smooth,
endpoints exact; rotations by slerp between the neighbouring frames,
translations linearly.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .alignment import floor_rotation_matrix, floor_axes
from .contacts import blend_contacts, close_gaps, foot_contacts
from .database import _quat_matrices, ancestors, forward_kinematics
from .footik import lock_feet
from .inertialize import inertialize
from .placement import key_pose_floor_pose, warp_root
from .quality import motion_quality

# Transition blending: Kovar's cross-fade, or inertialization (core/inertialize.py).
# Inertialization is the default: on the fight set's 56 pairs (tools/bench_quality.py,
# with foot locking) it gives less toe skate (0.105 against 0.114 m/s), smaller
# joint jumps (0.177 against 0.179 m mean largest) and fewer frames over the
# source's acceleration p99 (2.1% against 2.4%); foot skate is a tie (0.148 / 0.147).
BLEND_MODES = ("crossfade", "inertialize")
DEFAULT_BLEND_MODE = "inertialize"


@dataclass
class Motion:
    rotations: np.ndarray           # (F, J, 4) local, xyzw
    translations: np.ndarray        # (F, J, 3) local
    fps: float
    report: dict = field(default_factory=dict)
    transition_frames: np.ndarray | None = None   # (F,) bool: frame is a blended frame
    key_pose_frames: list = field(default_factory=list)  # output frame of each requested key pose
    # (F-1,) the larger source clip's own largest joint step at each step a
    # transition touches (NaN elsewhere): the blend's reference for "no pop"
    reference_steps: np.ndarray | None = None
    # (F, n_feet) planted feet (core/contacts.py legs order); (F, P) their contact points
    contacts: np.ndarray | None = None
    contact_points: np.ndarray | None = None
    # (F, n_feet) frames where the foot lock holds the foot fully (not easing
    # or sliding, the leg reaching): with ``contacts``, the planted frames
    held: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])


def ease(k: int) -> np.ndarray:
    """Kovar's blend weights alpha(p) of the outgoing clip, p = 0 .. k-1."""
    x = (np.arange(k) + 1.0) / k
    return 2.0 * x ** 3 - 3.0 * x ** 2 + 1.0


def blend_weights(window: int, blend: int) -> np.ndarray:
    """Weights of the outgoing clip over a transition of ``window`` frames
    when blending over ``blend`` <= window of them (centred; before it the
    outgoing clip alone, after it the incoming one)."""
    blend = int(min(max(blend, 1), window))
    lead = (window - blend) // 2
    w = np.zeros(window)
    w[:lead] = 1.0
    w[lead:lead + blend] = ease(blend)
    return w


def slerp(qa, qb, t, shortest=True):
    """Geodesic interpolation between quaternion arrays (..., 4) xyzw,
    ``t`` broadcast over the leading axes (0 gives qa, 1 gives qb).

    ``shortest=True``: the shorter of the two arcs between the rotations
    (signs of the inputs do not matter).  ``shortest=False``: the great arc
    between the quaternions exactly as signed, which may turn more than 180
    degrees; the blend uses it with signs chosen once per transition, so the
    arc cannot flip sides from one frame to the next when the two poses are
    about half a turn apart."""
    qa = np.asarray(qa, dtype=np.float64)
    qb = np.asarray(qb, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(qa.shape, qb.shape, t.shape + (4,))
    qa = np.broadcast_to(qa, shape).reshape(-1, 4)
    qb = np.broadcast_to(qb, shape).reshape(-1, 4)
    t = np.broadcast_to(t[..., None], shape[:-1] + (1,)).reshape(-1, 1)
    if shortest:
        ra, rb = Rotation.from_quat(qa), Rotation.from_quat(qb)
        rel = (ra.inv() * rb).as_rotvec()
        return (ra * Rotation.from_rotvec(rel * t)).as_quat().reshape(shape)
    qa = qa / _row_norm4(qa)
    qb = qb / _row_norm4(qb)
    dot = np.clip(_row_sum4(qa * qb), -1.0, 1.0)
    omega = np.arccos(dot)
    so = np.sin(omega)
    small = so[:, 0] < 1e-9
    wa = np.where(small[:, None], 1.0 - t, np.sin((1.0 - t) * omega) / np.where(small[:, None], 1.0, so))
    wb = np.where(small[:, None], t, np.sin(t * omega) / np.where(small[:, None], 1.0, so))
    q = wa * qa + wb * qb
    return (q / _row_norm4(q)).reshape(shape)


# Sums over the 4 quaternion components written out in numpy's own order
# (same bits as ``np.sum(.., axis=1)`` / ``np.linalg.norm``); a reduction
# over a length-4 axis costs several times more per row.
def _row_sum4(p):
    return (((p[:, 0] + p[:, 1]) + p[:, 2]) + p[:, 3])[:, None]


def _row_norm4(q):
    return np.sqrt(_row_sum4(q * q))


def _continuous(q):
    """Sign-continuous quaternion sequence along axis 0 (same rotations)."""
    if len(q) < 2:
        return q
    p = q[1:] * q[:-1]
    dots = ((p[..., 0] + p[..., 1]) + p[..., 2]) + p[..., 3]       # = np.sum(p, axis=-1), bit for bit
    flips = np.concatenate([np.ones((1,) + dots.shape[1:]), np.where(dots < 0, -1.0, 1.0)])
    return q * np.cumprod(flips, axis=0)[..., None]


def blend_rotations(qa, qb, w):
    """Slerp two rotation sequences (n, ..., 4) with per-frame weight ``w``
    (n,) of ``qb``.  Each sequence is made sign-continuous and ``qb`` gets
    one sign per channel for the whole blend (the hemisphere of most
    frames), so the interpolating arc is continuous in time."""
    qa = _continuous(np.asarray(qa, dtype=np.float64))
    qb = _continuous(np.asarray(qb, dtype=np.float64))
    side = np.where(np.sum(qa * qb, axis=(0, -1)) < 0, -1.0, 1.0)
    w = np.asarray(w, dtype=np.float64).reshape((-1,) + (1,) * (qa.ndim - 2))
    return slerp(qa, qb * side[..., None], np.broadcast_to(w, qa.shape[:-1]), shortest=False)


# ---------------------------------------------------------------------------
class _Frames:
    """A run of output frames: local channels plus the root's world transform."""

    def __init__(self, rot, trans, root_rot, root_pos):
        self.rot = rot            # (n, J, 4)
        self.trans = trans        # (n, J, 3)
        self.root_rot = root_rot  # (n, 4) world orientation of the root (pure rotation)
        self.root_pos = root_pos  # (n, 3) world position of the root

    def __len__(self):
        return len(self.rot)

    @staticmethod
    def concat(parts):
        return _Frames(*(np.concatenate([getattr(p, a) for p in parts]) for a in
                         ("rot", "trans", "root_rot", "root_pos")))


class _Rig:
    """Skeleton facts the synthesis needs, computed once per database."""

    def __init__(self, db):
        sk = db.skeleton
        self.db = db
        self.root = int(db.root)
        self.ancestors = ancestors(sk, self.root)[::-1]
        w = sk.world_matrix
        det = np.linalg.det(w[:3, :3])
        self.scale = float(np.cbrt(det)) if det > 0 else 1.0
        self.world_rot = w[:3, :3] / self.scale          # assumed uniform scale
        rest = Rotation.from_quat(sk.rest_rotations).as_matrix()
        # G = W @ P_parent(at rest) @ T(offset_root) @ R(rest_root)
        g = w.copy()
        for a in self.ancestors + [self.root]:
            m = np.eye(4)
            m[:3, :3] = rest[a]
            m[:3, 3] = sk.offsets[a]
            g = g @ m
        self.g_inv = np.linalg.inv(g)
        # the root's world transform per clip, kept on the database like its
        # positions (clips do not change once in a database)
        self._cache = db.__dict__.setdefault("_root_world", {})

    def clip_frames(self, clip: int, start: int, end: int) -> _Frames:
        """Rows start..end-1 of a clip with the root's world transform."""
        key = clip
        if key not in self._cache:
            c = self.db.clips[clip]
            pos, rot = forward_kinematics(self.db.skeleton, c.rotations, c.translations,
                                          return_rotations=True)
            root_rot = Rotation.from_matrix(self.world_rot @ rot[:, self.root]).as_quat()
            self._cache[key] = (root_rot, pos[:, self.root].copy())
        rr, rp = self._cache[key]
        c = self.db.clips[clip]
        return _Frames(c.rotations[start:end].copy(), c.translations[start:end].copy(),
                       rr[start:end].copy(), rp[start:end].copy())

    def solve_root(self, frames: _Frames):
        """Write the root's local channels from its world transform, ancestors at rest."""
        rot, trans = frames.rot.copy(), frames.trans.copy()
        rw = _quat_matrices(frames.root_rot)                             # (n,3,3)
        # T(loc) R(q) = G^-1 X, X = [scale * Rw | root_pos]; W's uniform scale cancels
        local_rot = np.einsum("ab,nbc->nac", self.g_inv[:3, :3] * self.scale, rw)
        loc = frames.root_pos @ self.g_inv[:3, :3].T + self.g_inv[:3, 3]
        rot[:, self.root] = Rotation.from_matrix(local_rot).as_quat()
        trans[:, self.root] = loc
        for a in self.ancestors:
            rot[:, a] = (0.0, 0.0, 0.0, 1.0)
            trans[:, a] = 0.0
        return rot, trans


class _Placement:
    """2D rigid transform: rotation about ``up`` and a floor translation."""

    def __init__(self, up, matrix=None, offset=None):
        self.up = up
        self.m = np.eye(3) if matrix is None else matrix
        self.t = np.zeros(3) if offset is None else offset

    @classmethod
    def from_align(cls, up, theta, x0, z0):
        a, b = floor_axes(up)
        t = np.zeros(3)
        t[a], t[b] = x0, z0
        return cls(up, floor_rotation_matrix(theta, up), t)

    def compose(self, other):
        """self after other: p -> self(other(p))."""
        return _Placement(self.up, self.m @ other.m, self.m @ other.t + self.t)

    def apply(self, frames: _Frames) -> _Frames:
        rr = (Rotation.from_matrix(self.m) * Rotation.from_quat(frames.root_rot)).as_quat()
        return _Frames(frames.rot, frames.trans, rr, frames.root_pos @ self.m.T + self.t)


def _blend(out: _Frames, inc: _Frames, alpha) -> _Frames:
    """Blend two runs frame by frame; time is axis 0 (further leading axes,
    e.g. a batch of transitions, broadcast)."""
    w_in = 1.0 - np.asarray(alpha, dtype=np.float64)

    def w(x):
        return w_in.reshape((-1,) + (1,) * (x.ndim - 1))

    rot = blend_rotations(out.rot, inc.rot, w_in)
    trans = out.trans + (inc.trans - out.trans) * w(out.trans)
    root_rot = blend_rotations(out.root_rot, inc.root_rot, w_in)
    root_pos = out.root_pos + (inc.root_pos - out.root_pos) * w(out.root_pos)
    return _Frames(rot, trans, root_rot, root_pos)


def _retime(frames: _Frames, n_out: int):
    """Uniform time warp of a run of M frames to n_out frames, endpoints exact.
    Returns (frames, source times)."""
    m = len(frames)
    if n_out == m:
        return frames, np.arange(m, dtype=np.float64)
    t = np.linspace(0.0, m - 1.0, n_out)
    i0 = np.clip(np.floor(t).astype(np.int64), 0, max(m - 2, 0))
    i1 = np.minimum(i0 + 1, m - 1)
    u = t - i0
    u[-1] = 1.0 if m > 1 else 0.0
    rot = slerp(frames.rot[i0], frames.rot[i1], u[:, None])
    trans = frames.trans[i0] + (frames.trans[i1] - frames.trans[i0]) * u[:, None, None]
    root_rot = slerp(frames.root_rot[i0], frames.root_rot[i1], u)
    root_pos = frames.root_pos[i0] + (frames.root_pos[i1] - frames.root_pos[i0]) * u[:, None]
    out = _Frames(rot, trans, root_rot, root_pos)
    # exact endpoints
    for dst, src in ((0, 0), (n_out - 1, m - 1)):
        for a in ("rot", "trans", "root_rot", "root_pos"):
            getattr(out, a)[dst] = getattr(frames, a)[src]
    return out, t


def _source_steps(db, sg, k):
    """Largest joint step of each source clip at the steps a transition
    touches (entering, inside), the larger of the two sources per step:
    what the blend would show if it added no motion of its own."""
    steps = np.arange(-1, k - 1)

    def jumps(clip, first):
        p = db.positions(clip)
        a = np.clip(first + steps, 0, len(p) - 1)
        b = np.clip(first + steps + 1, 0, len(p) - 1)
        return np.linalg.norm(p[b] - p[a], axis=-1).max(axis=1)

    return np.maximum(jumps(sg.clip, sg.start), jumps(sg.to_clip, sg.to_start))


def _label(db, k):
    kp = db.key_poses[k]
    return kp.label or kp.type


def synthesize(db, graph, paths, *, blend=None, blend_mode=None, foot_lock=True, placement=None) -> Motion:
    """One motion from one PathResult or a list of consecutive ones (each
    starting at the previous one's end key pose).  ``blend``: frames of each
    transition blend, default ``graph.window`` (at most the window).
    ``blend_mode``: "crossfade" or "inertialize" (None: DEFAULT_BLEND_MODE).
    ``foot_lock``: hold planted feet (core/footik.py); the requested key
    poses keep their exact pose.  ``placement``: a core.placement.Placement
    (where the motion starts, end targets reached by the root warp)."""
    # Over 80 lines: one pass over the segments carrying the root placement and the blend state from piece to piece.
    mode = DEFAULT_BLEND_MODE if blend_mode is None else str(blend_mode).lower()
    if mode not in BLEND_MODES:
        raise ValueError(f"blend mode must be one of {', '.join(BLEND_MODES)}, not {blend_mode!r}")
    if not isinstance(paths, (list, tuple)):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise ValueError("nothing to synthesize: no path given")
    for p, q in zip(paths[:-1], paths[1:]):
        if p.end != q.start:
            raise ValueError(f"paths do not chain: a segment ends at {_label(db, p.end)!r} but the next "
                             f"starts at {_label(db, q.start)!r}")
    k = int(graph.window)
    blend_k = k if blend is None else int(blend)
    if blend_k < 1:
        raise ValueError(f"blend must be at least 1 frame, not {blend}")
    blend_k = min(blend_k, k)
    alpha = blend_weights(k, blend_k)
    rig = _Rig(db)
    up = db.up
    place = _Placement(up) if placement is None else _Placement.from_align(up, *placement.start)
    blended = (alpha > 0.0) & (alpha < 1.0)
    cut = np.flatnonzero((alpha[:-1] == 1.0) & (alpha[1:] == 0.0))   # hard cut (blend 1)
    blended[cut] = blended[cut + 1] = True
    fc = foot_contacts(db)
    runs, masks, refs, touches = [], [], [], []
    key_pose_frames = [0]
    seg_report, passed = [], []
    fps = float(db.clips[paths[0].segments[0].clip].fps)
    total = 0
    for n_path, path in enumerate(paths):
        parts, mask, ref_steps, touch = [], [], [], []
        row = 0
        for sg in path.segments:
            if sg.kind == "clip":
                parts.append(place.apply(rig.clip_frames(sg.clip, sg.start, sg.end)))
                mask.append(np.zeros(sg.length, dtype=bool))
                touch.append(fc.clips[sg.clip][sg.start:sg.end])
                seg_report.append({"clip": db.clips[sg.clip].name, "start": sg.start, "end": sg.end,
                                   "transition": False})
            else:
                out = place.apply(rig.clip_frames(sg.clip, sg.start, sg.end))
                place = place.compose(_Placement.from_align(up, *sg.align))
                inc = place.apply(rig.clip_frames(sg.to_clip, sg.to_start, sg.to_end))
                parts.append(_blend(out, inc, alpha) if mode == "crossfade" else
                             _Frames(*inertialize(out, inc, lead=(k - blend_k) // 2, span=blend_k)))
                mask.append(blended.copy())
                touch.append(blend_contacts(fc.clips[sg.clip][sg.start:sg.end],
                                            fc.clips[sg.to_clip][sg.to_start:sg.to_end]))
                ref_steps.append((row, _source_steps(db, sg, k)))
                seg_report.append({"clip": db.clips[sg.clip].name, "start": sg.start, "end": sg.end,
                                   "transition": True, "to_clip": db.clips[sg.to_clip].name,
                                   "to_start": sg.to_start, "to_end": sg.to_end})
            row += sg.length
        run = _Frames.concat(parts)
        m = np.concatenate(mask)
        planted = np.concatenate(touch)
        # the sources' own largest joint step at the steps around each transition
        ref = np.full(max(len(run) - 1, 0), np.nan)
        for r0, steps in ref_steps:
            idx = r0 - 1 + np.arange(len(steps))
            ok = (idx >= 0) & (idx < len(ref))
            ref[idx[ok]] = steps[ok]
        n_out = path.output_frames
        natural = len(run)
        run, times = _retime(run, n_out)
        if n_out != natural:
            lo = np.minimum(np.floor(times).astype(int), natural - 1)
            m = m[lo] | m[np.minimum(lo + 1, natural - 1)]
            planted = planted[lo] & planted[np.minimum(lo + 1, natural - 1)]
            rate = (natural - 1) / max(n_out - 1, 1)
            ref = ref[np.minimum(lo[:-1], len(ref) - 1)] * rate if len(ref) else ref
        if n_path > 0:   # the shared key pose is already the last frame written
            run = _Frames(run.rot[1:], run.trans[1:], run.root_rot[1:], run.root_pos[1:])
            m = m[1:]
            planted = planted[1:]
            # its internal steps all stay: step 0 leaves the shared frame
        runs.append(run)
        masks.append(m)
        touches.append(planted)
        refs.append(ref)
        total += len(run)
        key_pose_frames.append(total - 1)
        kp_list = [(int(i), t) for i, t in path.key_poses_passed]
        if passed and kp_list and passed[-1][0] == kp_list[0][0]:
            kp_list = kp_list[1:]
        passed.extend(kp_list)
    frames = _Frames.concat(runs)
    point_contacts = close_gaps(np.concatenate(touches))
    if placement is not None:   # end targets: the root warp (core/placement.py), before foot locking
        ends = [(rig.clip_frames(db.key_poses[p.end].clip, db.key_poses[p.end].row,
                                 db.key_poses[p.end].row + 1).root_rot[0], key_pose_floor_pose(db, p.end))
                for p in paths]
        frames.root_rot, frames.root_pos, place_report = warp_root(db, frames.root_rot, frames.root_pos,
                                                                   key_pose_frames, ends, placement,
                                                                   planted=fc.feet(point_contacts))
    rotations, translations = rig.solve_root(frames)
    rotations = _continuous(rotations)
    transition_frames = np.concatenate(masks)
    lock_info = {"foot_lock": False}
    held = np.zeros((len(rotations), fc.n_feet), dtype=bool)
    if foot_lock:
        rotations, translations, lock_info, held = lock_feet(db, rotations, translations, point_contacts,
                                                             key_pose_frames, contacts=fc)
    elif fc.warning:
        lock_info["foot_lock_warning"] = fc.warning
    reference = np.concatenate(refs) if refs else np.zeros(0)
    positions = forward_kinematics(db.skeleton, rotations, translations)
    requested = {db.key_poses[p.start].type for p in paths} | {db.key_poses[paths[-1].end].type}
    unspecified = sorted(set().union(*[set(p.unspecified_types) for p in paths]))
    report = {
        "from": _label(db, paths[0].start),
        "to": _label(db, paths[-1].end),
        "via": [_label(db, p.end) for p in paths[:-1]],
        "frames": int(len(frames)),
        "fps": fps,
        "segments": seg_report,
        "key_poses_passed": [{"index": i, "label": _label(db, i), "type": t} for i, t in passed],
        "unspecified_types": unspecified,
        "transitions": int(sum(p.transitions for p in paths)),
        "avoid_unspecified": bool(all(p.avoid_unspecified for p in paths)),
        "blend_frames": int(blend_k),
        "natural_frames": int(sum(p.frames for p in paths) - (len(paths) - 1)),
        # per segment: played source frames per output frame (1 = real time)
        "time_scale": [float((p.frames - 1) / max(p.output_frames - 1, 1)) for p in paths],
        "requested_types": sorted(requested),
        "blend_mode": mode,
        "feet": [leg.name for leg in fc.legs],
        "planted_foot_frames": [int(n) for n in fc.feet(point_contacts).sum(axis=0)],
    }
    report.update(lock_info)
    if placement is not None:
        report["placement"] = place_report
    if lock_info.get("foot_lock_warning"):
        report.setdefault("warnings", []).append(lock_info["foot_lock_warning"])
    report.update(motion_quality(db, positions, transition_frames, fps, reference_steps=reference))
    return Motion(rotations=rotations, translations=translations, fps=fps, report=report,
                  transition_frames=transition_frames, key_pose_frames=key_pose_frames,
                  reference_steps=reference, contacts=fc.feet(point_contacts), contact_points=point_contacts, held=held)
