"""Where a generated motion goes in the scene: its start, its end target, the root warp.

Floor poses.  A posture's floor pose is ``(heading, x, y)``: the root (pelvis)
on the floor axes ``db.floor`` and the character's heading (perpendicular to
the hip line, ``postures.character_frames``) in radians counter-clockwise
from the first floor axis (Blender: from +X, seen from above).  A floor
transform ``(theta, x, y)`` -- the paper's T: a turn about ``db.up`` by
theta, then a floor shift, as ``alignment.apply_floor_transform`` -- maps a
floor pose ``(h, p)`` to ``(h + theta, R(theta) p + t)``.  Transforms compose
as the synthesis places its pieces: a path ends at
``start o A_1 o ... o A_n`` applied to the end key pose's captured floor
pose, ``A_i`` the alignments of its transitions (clip pieces do not move it).

Start.  ``source``: the motion starts where key pose A was captured (start
= identity, the add-on's behaviour before placement).  ``here``: the start
transform maps A's captured floor pose onto a given one (the armature's
root and heading at the playhead), so the motion begins where the character
stands, facing the way it faces.

Root warp.  What the chosen path misses of a target is removed by bending
the root's floor trajectory gradually over the segment that ends on the
targeted key pose: every frame the body turns by at most ``MAX_TURN_DEG``
more than the source (about the root, and each step of the root is turned
with it, so the rest of the motion follows the new facing) and the root
steps at most ``MAX_STEP_M`` further than the source's step so turned.  The
corrections rise over ``RAMP_FRAMES`` frames, hold, and fall again (no jolt
at the key poses); the root's shift goes mostly to frames where a foot is in
the air (``AIR_FLOOR``; a foot counts as in the air from ``AIR_MARGIN_S``
after it lifts to as long before it lands), the turn to every frame; the start frame never moves, and a segment without a
target continues rigidly.  A target that needs more than the bound allows
is corrected as far as the bound goes and reported unreachable.  The warp
acts on the root's world transform before foot locking, so planted feet
stay where they land (the legs take up the difference).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from .database import forward_kinematics
from .postures import character_frames

# Largest root correction per frame (documented bound; the report states the largest applied).
MAX_STEP_M = 0.02
MAX_TURN_DEG = 2.0
# frames over which the correction rate rises at a segment's start and falls before its end
RAMP_FRAMES = 4
# correction weight of a step with every foot planted, against 1 more per foot share in the air
AIR_FLOOR = 0.1
# the air share counted at most (one foot of two lifted): a frame or two of both feet
# off the floor would otherwise take the peak, and the peak sets the whole segment's capacity
AIR_CAP = 0.5
# seconds after lift-off and before touch-down that take no shift (the foot is still near the floor)
AIR_MARGIN_S = 0.034
IDENTITY = np.zeros(3)
START_MODES = ("source", "here")


def wrap(angle):
    """Angles in radians wrapped to [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def _rot2(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def compose(first, second):
    """``first o second`` of floor transforms (..., 3) ``(theta, x, y)``: second applied first."""
    first = np.asarray(first, dtype=np.float64)
    second = np.asarray(second, dtype=np.float64)
    c, s = np.cos(first[..., 0]), np.sin(first[..., 0])
    x, y = second[..., 1], second[..., 2]
    out = np.empty(np.broadcast_shapes(first.shape, second.shape))
    out[..., 0] = first[..., 0] + second[..., 0]
    out[..., 1] = c * x - s * y + first[..., 1]
    out[..., 2] = s * x + c * y + first[..., 2]
    return out


def apply(transform, pose):
    """A floor transform (..., 3) applied to floor poses (..., 3) ``(heading, x, y)``."""
    return compose(transform, pose)


def transform_to(pose_from, pose_to):
    """The floor transform that maps floor pose ``pose_from`` onto ``pose_to``."""
    pose_from = np.asarray(pose_from, dtype=np.float64)
    pose_to = np.asarray(pose_to, dtype=np.float64)
    theta = pose_to[..., 0] - pose_from[..., 0]
    t = pose_to[..., 1:] - np.einsum("...ij,...j->...i", _rot2(theta), pose_from[..., 1:])
    return np.concatenate([theta[..., None], t], axis=-1)


def floor_poses(db, positions):
    """Floor poses (n, 3) of postures (n, J, 3) in world space."""
    origin, forward, _, _ = character_frames(db, np.asarray(positions, dtype=np.float64).reshape(
        -1, db.skeleton.n_joints, 3))
    a, b = db.floor
    return np.column_stack([np.arctan2(forward[:, b], forward[:, a]), origin[:, a], origin[:, b]])


def key_pose_floor_pose(db, k):
    """Floor pose (3,) of key pose ``k`` where it was captured (all key poses
    computed once, kept on the database like its positions)."""
    cached = db.__dict__.get("_key_pose_floor_poses")
    if cached is None or len(cached) != len(db.key_poses):
        frames = np.stack([db.positions(kp.clip)[kp.row] for kp in db.key_poses]) if len(db.key_poses) else \
            np.zeros((0, db.skeleton.n_joints, 3))
        cached = db.__dict__["_key_pose_floor_poses"] = floor_poses(db, frames)
    return cached[int(k)].copy()


@dataclass(frozen=True)
class Target:
    """Where a key pose must be reached: a floor position (x, y), a heading
    (radians, counter-clockwise from the first floor axis), or both."""
    position: tuple | None = None
    heading: float | None = None
    name: str = ""

    @classmethod
    def make(cls, position=None, heading_deg=None, name="", use="BOTH"):
        """From a floor position and a heading in degrees; ``use`` keeps
        POSITION, FACING or BOTH of them."""
        use = str(use).upper()
        if use not in ("POSITION", "FACING", "BOTH"):
            raise ValueError(f"target use must be POSITION, FACING or BOTH, not {use!r}")
        pos = None if position is None or use == "FACING" else tuple(float(v) for v in position[:2])
        head = None if heading_deg is None or use == "POSITION" else float(np.radians(heading_deg))
        if pos is not None and not np.all(np.isfinite(pos)) or head is not None and not np.isfinite(head):
            raise ValueError("the target position and heading must be finite numbers")
        return cls(pos, head, name)

    @property
    def empty(self):
        return self.position is None and self.heading is None

    def as_dict(self):
        return {"name": self.name,
                "position": None if self.position is None else [round(v, 4) for v in self.position],
                "heading_deg": None if self.heading is None else round(float(np.degrees(self.heading)), 2)}


@dataclass
class Placement:
    """A placement request: the start transform and one target (or None)
    per segment (its end key pose), with the per-frame bounds of the warp."""
    start: np.ndarray = field(default_factory=lambda: IDENTITY.copy())
    start_mode: str = "source"
    targets: list = field(default_factory=list)
    max_step: float = MAX_STEP_M
    max_turn: float = float(np.radians(MAX_TURN_DEG))
    start_pose: np.ndarray | None = None     # floor pose where the start key pose is placed (report)

    def target(self, segment):
        t = self.targets[segment] if segment < len(self.targets) else None
        return None if t is None or t.empty else t


def start_placement(db, start_key, mode="source", here=None):
    """The start transform: identity for ``source``; for ``here`` the one that
    puts key pose ``start_key`` at floor pose ``here`` (3,)."""
    mode = str(mode).lower()
    if mode not in START_MODES:
        raise ValueError(f"start placement must be one of {', '.join(START_MODES)}, not {mode!r}")
    if mode == "source" or here is None:
        return IDENTITY.copy()
    return transform_to(key_pose_floor_pose(db, start_key), here)


def ramp(n):
    """Share of a segment's correction applied at each of its ``n`` steps:
    rising over RAMP_FRAMES, flat, falling; sums to 1."""
    if n <= 0:
        return np.zeros(0)
    r = min(RAMP_FRAMES, max(n // 3, 0))
    s = np.arange(n, dtype=np.float64)
    u = np.minimum(1.0, np.minimum((s + 1.0) / (r + 1.0), (n - s) / (r + 1.0)))
    return u / u.sum()


def capacity(n):
    """Full-rate frames of correction a segment of ``n`` steps holds (1 / the ramp's peak)."""
    w = ramp(n)
    return float(1.0 / w.max()) if len(w) else 0.0


def needed_frames(error_distance, error_turn, max_step=MAX_STEP_M, max_turn=np.radians(MAX_TURN_DEG)):
    """Frames of full-rate correction an end error (metres, radians) needs."""
    return np.maximum(np.asarray(error_distance) / max_step, np.abs(np.asarray(error_turn)) / max_turn)


def end_error(end_pose, target):
    """(distance m, signed turn rad) from floor poses (..., 3) to a Target (0 for unused parts)."""
    end_pose = np.asarray(end_pose, dtype=np.float64)
    d = np.zeros(end_pose.shape[:-1])
    a = np.zeros(end_pose.shape[:-1])
    if target.position is not None:
        d = np.linalg.norm(end_pose[..., 1:] - np.asarray(target.position), axis=-1)
    if target.heading is not None:
        a = wrap(target.heading - end_pose[..., 0])
    return d, a


def _yaw(quats, floor):
    """Turn about the vertical (radians) of rotations (n, 4) xyzw: the first floor axis's turn."""
    a, b = floor
    e = np.zeros(3)
    e[a] = 1.0
    v = Rotation.from_quat(quats).apply(e)
    return np.arctan2(v[:, b], v[:, a])


def step_weights(n, planted=None, air_floor=None, margin=0):
    """Share of a segment's correction at each of its ``n`` steps: the ramp,
    weighted toward steps where feet are in the air (``planted`` (n, feet)
    bool at the frame each step arrives on; ``AIR_FLOOR`` where all are planted).
    A foot counts as in the air ``margin`` frames after lift-off and before
    touch-down, when it is clear of the floor (near it, a moved foot slides)."""
    w = ramp(n)
    if planted is None or not len(w) or np.shape(planted)[-1] == 0:
        return w
    planted = np.asarray(planted, dtype=bool)
    lifted = ~planted
    if margin > 0:
        lifted = ndimage.binary_erosion(lifted, structure=np.ones((2 * int(margin) + 1, 1), dtype=bool))
    air = np.minimum(lifted.mean(axis=-1), AIR_CAP)
    w = w * ((AIR_FLOOR if air_floor is None else air_floor) + air)
    # nothing in the last stance before the key pose: the key pose keeps its pose, so a lock
    # offset gathered there would have to slide back before it
    lifted = np.flatnonzero(~planted.all(axis=-1))
    if len(lifted) and lifted[-1] + 1 < n:
        w[lifted[-1] + 1:] = 0.0
    return w / w.sum() if w.sum() > 0 else ramp(n)


def air_margin(db):
    """``AIR_MARGIN_S`` in frames of the database's rate."""
    return int(round(AIR_MARGIN_S * float(db.clips[0].fps))) if db.clips else 0


def bend(origin, steps, phi0, weights, d_turn, target_position, placement):
    """One targeted segment's warp on the floor: the turn ``d_turn`` (radians)
    spread over every step as far as the turn bound allows, each step of the
    root turned with the body, then the shift that is still missing to
    ``target_position`` (or none) spread by ``weights`` as far as the step
    bound allows.  ``origin`` (2,): where the segment starts (already warped),
    ``steps`` (n, 2): the root's steps as synthesised, ``phi0``: the turn
    accumulated before.  Returns (turn (n,), shift (n, 2), the bent positions
    (n, 2) after each step, the turn applied, the share of the missing shift
    applied)."""
    wt = ramp(len(steps))        # turning in place skates little: spread over every step
    cap_turn = placement.max_turn / wt.max()
    applied_turn = float(np.clip(d_turn, -cap_turn, cap_turn))
    turn = wt * applied_turn
    phi = phi0 + np.cumsum(turn)
    bent = origin + np.cumsum(np.einsum("nij,nj->ni", _rot2(phi), steps), axis=0)
    miss = np.asarray(target_position) - bent[-1] if target_position is not None else np.zeros(2)
    dist = float(np.linalg.norm(miss))
    scale = min(1.0, placement.max_step / weights.max() / dist) if dist > 0 else 1.0
    shift = weights[:, None] * miss * scale
    return turn, shift, bent + np.cumsum(shift, axis=0), applied_turn, scale


def warp_root(db, root_rot, root_pos, key_frames, ends, placement, planted=None):
    """Bend the root's world trajectory (root_rot (F, 4), root_pos (F, 3)) so
    that the key pose ending each targeted segment reaches its target.
    ``key_frames``: output frame of each segment boundary (0, end_1, ...);
    ``ends``: per segment the captured root rotation (4,) and floor pose (3,)
    of its end key pose.  Returns (root_rot, root_pos, report dict)."""
    a, b = db.floor
    fl = [a, b]
    p = root_pos[:, fl]
    steps = np.diff(p, axis=0)
    phi = np.zeros(len(p))
    out = p.copy()
    seg_reports = []
    largest = [0.0, 0.0]
    for s in range(len(key_frames) - 1):
        k0, k1 = int(key_frames[s]), int(key_frames[s + 1])
        n = k1 - k0
        w = step_weights(n, None if planted is None else planted[k0 + 1:k1 + 1], margin=air_margin(db))
        target = placement.target(s)
        src_rot, src_pose = ends[s]
        # heading of the end key pose as played, before this segment's correction
        rel = Rotation.from_quat(root_rot[k1]) * Rotation.from_quat(src_rot).inv()
        heading = src_pose[0] + _yaw(rel.as_quat()[None], db.floor)[0] + phi[k0]
        rep = {"segment": s, "target": None, "reachable": True}
        if target is not None and n > 0:
            d_turn = wrap(target.heading - heading) if target.heading is not None else 0.0
            natural = out[k0] + _rot2(phi[k0]) @ steps[k0:k1].sum(axis=0)
            turn, shift, bent, applied_turn, scale = bend(out[k0], steps[k0:k1], phi[k0], w, d_turn,
                                                          target.position, placement)
            phi[k0 + 1:k1 + 1] = phi[k0] + np.cumsum(turn)
            reach_t = abs(applied_turn - d_turn) < 1e-9
            left = float(np.linalg.norm(np.asarray(target.position) - bent[-1])) if target.position is not None else 0.0
            rep.update(target=target.as_dict(), reachable=bool(reach_t and scale >= 1.0),
                       missed={"distance_cm": round(100.0 * left, 2),
                               "turn_deg": round(float(np.degrees(d_turn - applied_turn)), 2)},
                       error_before_warp={"distance_cm": round(100.0 * float(
                           np.linalg.norm(np.asarray(target.position) - natural)) if target.position is not None
                           else 0.0, 2),
                                          "turn_deg": round(float(np.degrees(d_turn)), 2)},
                       correction={"distance_cm": round(100.0 * float(np.linalg.norm(bent[-1] - natural)), 2),
                                   "turn_deg": round(float(np.degrees(applied_turn)), 2),
                                   "largest_step_cm": round(100.0 * float(np.linalg.norm(shift, axis=1).max()), 3),
                                   "largest_turn_deg": round(float(np.degrees(np.abs(turn).max())), 3)})
            largest = [max(largest[0], float(np.linalg.norm(shift, axis=1).max())),
                       max(largest[1], float(np.abs(turn).max()))]
        else:
            phi[k0 + 1:k1 + 1] = phi[k0]
            # the steps turned with the body (the rest of the motion follows rigidly)
            if phi[k0] == 0.0 and np.array_equal(out[k0], p[k0]):
                bent = p[k0 + 1:k1 + 1]         # untouched so far: exactly the motion as synthesised
            else:
                bent = out[k0] + np.cumsum(np.einsum("nij,nj->ni", _rot2(phi[k0 + 1:k1 + 1]), steps[k0:k1]), axis=0)
        out[k0 + 1:k1 + 1] = bent
        end_heading = heading + (phi[k1] - phi[k0])
        rep["end"] = _pose_dict((end_heading, *out[k1]))
        seg_reports.append(rep)
    if len(phi) > key_frames[-1] + 1 and (np.any(phi) or not np.array_equal(out, p)):      # frames after the last key pose keep the last correction
        k = int(key_frames[-1])
        phi[k + 1:] = phi[k]
        out[k + 1:] = out[k] + np.cumsum(np.einsum("nij,nj->ni", _rot2(phi[k + 1:]), steps[k:]), axis=0)
    report = _summary(seg_reports, placement, largest)
    if not np.any(phi) and np.array_equal(out, p):     # nothing targeted: the motion as it was
        return root_rot, root_pos, report
    up = np.zeros(3)
    up[db.up] = 1.0
    new_rot = (Rotation.from_rotvec(phi[:, None] * up) * Rotation.from_quat(root_rot)).as_quat()
    new_pos = root_pos.copy()
    new_pos[:, fl] = out
    return new_rot, new_pos, report


def _summary(seg_reports, placement, largest):
    """The ``placement`` report: the last targeted segment's figures, all segments, the bound."""
    targeted = [r for r in seg_reports if r["target"] is not None]
    last = targeted[-1] if targeted else seg_reports[-1] if seg_reports else {}
    travel = None
    if placement.start_pose is not None and seg_reports:
        end = seg_reports[-1]["end"]
        travel = {"distance_m": round(float(np.hypot(*(np.asarray(end["position"]) - placement.start_pose[1:]))), 4),
                  "turn_deg": round(float(np.degrees(wrap(np.radians(end["heading_deg"]) - placement.start_pose[0]))), 2)}
    return {
        "travel": travel,
        "start_mode": placement.start_mode,
        "start": None if placement.start_pose is None else _pose_dict(placement.start_pose),
        "end": last.get("end"),
        "target": last.get("target"),
        "error_before_warp": last.get("error_before_warp"),
        "missed": last.get("missed"),
        "correction": dict(last.get("correction") or {}, largest_step_cm_all=round(100.0 * largest[0], 3),
                           largest_turn_deg_all=round(float(np.degrees(largest[1])), 3)),
        "bound": {"step_cm_per_frame": round(100.0 * placement.max_step, 3),
                  "turn_deg_per_frame": round(float(np.degrees(placement.max_turn)), 3)},
        "unreachable": [r["segment"] for r in targeted if not r["reachable"]],
        "segments": seg_reports,
    }


def _pose_dict(pose):
    return {"position": [round(float(v), 4) for v in pose[1:]],
            "heading_deg": round(float(np.degrees(wrap(pose[0]))), 2)}


def route(db, motion):
    """What the viewport previews of a generated motion: the root's floor
    trajectory (F, 3) (vertical component at the end pose's lowest joint),
    the end pose's world joint positions (J, 3), and the distance (m) and
    turn (degrees) from the start key pose to the end key pose."""
    pos = forward_kinematics(db.skeleton, motion.rotations, motion.translations)
    track = pos[:, db.root].copy()
    track[:, db.up] = pos[-1][:, db.up].min()
    poses = floor_poses(db, pos[[0, -1]])
    return track, pos[-1], float(np.hypot(*(poses[1, 1:] - poses[0, 1:]))), \
        float(np.degrees(wrap(poses[1, 0] - poses[0, 0])))
