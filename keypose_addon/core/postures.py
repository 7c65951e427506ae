"""Detail queries over every frame of the database (the paper's Figs. 3 and 4).

* ``nearby_postures``: the frames nearest to a key pose in the posture
  distance, one per neighbourhood in time.
* ``postures_for_target``: postures that put a joint at a target position
  given in the character's own frame (see ``character_frames``).

Each result carries a colour from ``colours.result_colours``: the viewport
ghosts and the map rings of matched key poses use the same ones.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .alignment import pairwise_posture_distance
from .colours import result_colours

_BLOCK = 4096        # frames per block in the all-frames queries


# ---------------------------------------------------------------------------
# frames on the graph, frame bookkeeping
# ---------------------------------------------------------------------------
def graph_frames(graph, db) -> np.ndarray:
    """Global frame indices (clips concatenated) played by the KEPT clip edges
    of a motion graph: any of them can start or end a synthesised motion."""
    offsets = db.clip_offsets
    keep = np.zeros(db.n_frames, dtype=bool)
    kind = np.asarray(graph.edge_kind)
    for e in np.flatnonzero(kind == 0):
        c = int(graph.edge_clip[e])
        keep[offsets[c] + int(graph.edge_start[e]): offsets[c] + int(graph.edge_end[e])] = True
    return np.flatnonzero(keep)


def _frame_owner(db, frames):
    offsets = db.clip_offsets
    clip = np.searchsorted(offsets, frames, side="right") - 1
    return clip, frames - offsets[clip]


def _key_pose_of_frame(db) -> dict:
    return {int(g): k for k, g in enumerate(db.key_pose_global_frames())}


def _candidate_frames(db, frames) -> np.ndarray:
    if frames is None or (isinstance(frames, str) and frames == "all"):
        return np.arange(db.n_frames, dtype=np.int64)
    frames = np.unique(np.asarray(frames, dtype=np.int64).reshape(-1))
    if len(frames) and (frames[0] < 0 or frames[-1] >= db.n_frames):
        raise ValueError(f"frame indices must lie in 0..{db.n_frames - 1}")
    return frames


def _gather_positions(db, frames) -> np.ndarray:
    """(len(frames), J, 3) world positions of global frames, clip by clip."""
    clip, row = _frame_owner(db, frames)
    out = np.empty((len(frames), db.skeleton.n_joints, 3))
    for c in np.unique(clip):
        sel = clip == c
        out[sel] = db.positions(int(c))[row[sel]]
    return out


# ---------------------------------------------------------------------------
# detail query 1: postures near a key pose (paper Fig. 3)
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class NearbyPosture:
    rank: int
    global_frame: int   # frame index of the clips concatenated (db.clip_offsets)
    clip: int
    row: int            # row of the clip (Clip.first_frame maps it to the action)
    distance: float     # sqrt of the posture distance to the chosen key pose
    key_pose: int       # index into db.key_poses if this frame is one, else -1
    colour: tuple       # RGBA floats 0..1


def nearby_postures(db, key_pose: int, *, count: int = 8, neighbourhood: int = 15, graph=None,
                    include_self: bool = False) -> list:
    """The ``count`` frames of the database (all clips, every frame) nearest
    to key pose ``key_pose`` in posture distance, at most one per local
    neighbourhood: two returned frames of one clip are always at least
    ``neighbourhood`` frames apart (greedy non-maximum suppression, nearest
    first).  The key pose's own neighbourhood is left out unless
    ``include_self``.  With ``graph`` only frames on its kept clip edges are
    candidates, so each result can start or end a synthesised motion."""
    if not 0 <= int(key_pose) < len(db.key_poses):
        raise ValueError(f"key pose {key_pose} does not exist (database has {len(db.key_poses)})")
    neighbourhood = max(1, int(neighbourhood))
    kp = db.key_poses[int(key_pose)]
    cloud = db.positions(kp.clip)[kp.row][None]
    n = db.n_frames
    weights = db.joint_weights
    dist = np.full(n, np.inf)
    allowed = np.ones(n, dtype=bool) if graph is None else np.zeros(n, dtype=bool)
    if graph is not None:
        allowed[graph_frames(graph, db)] = True
    offsets = db.clip_offsets
    for c in range(len(db.clips)):
        lo, hi = offsets[c], offsets[c + 1]
        if not allowed[lo:hi].any():
            continue
        pos = db.positions(c)
        for b in range(0, hi - lo, _BLOCK):
            block = pos[b:b + _BLOCK]
            dist[lo + b: lo + b + len(block)] = pairwise_posture_distance(
                cloud, block, weights, up=db.up)[0]
    dist[~allowed] = np.inf
    clip_of = np.repeat(np.arange(len(db.clips)), np.diff(offsets))

    def suppress(g):
        c = clip_of[g]
        lo = max(offsets[c], g - neighbourhood + 1)
        hi = min(offsets[c + 1], g + neighbourhood)
        dist[lo:hi] = np.inf

    if not include_self:
        suppress(offsets[kp.clip] + kp.row)
    kp_of = _key_pose_of_frame(db)
    picks = []
    while len(picks) < count:
        g = int(np.argmin(dist))
        if not np.isfinite(dist[g]):
            break
        picks.append((g, float(np.sqrt(dist[g]))))
        suppress(g)
    colours = result_colours(len(picks))
    out = []
    for r, (g, d) in enumerate(picks):
        c = int(clip_of[g])
        out.append(NearbyPosture(rank=r, global_frame=g, clip=c, row=int(g - offsets[c]), distance=d,
                                 key_pose=kp_of.get(g, -1), colour=colours[r]))
    return out


# ---------------------------------------------------------------------------
# the character's frame, detail query 2: postures for a target (paper Fig. 4)
# ---------------------------------------------------------------------------
_SIDE_WORDS = (("left", "right"),)
_SIDE_LETTER = re.compile(r"(^|[._\-\s:])([lr])(?=$|[._\-\s])")


def _side_split(name: str):
    """('L' | 'R' | None, name with the side token replaced)."""
    low = name.lower()
    for left, right in _SIDE_WORDS:
        if left in low:
            return "L", low.replace(left, "#")
        if right in low:
            return "R", low.replace(right, "#")
    m = list(_SIDE_LETTER.finditer(low))
    if m:
        last = m[-1]
        side = last.group(2).upper()
        return side, low[:last.start(2)] + "#" + low[last.end(2):]
    return None, low


def _lr_pairs(names):
    """All (left, right) joint index pairs matched by name."""
    split = [_side_split(n) for n in names]
    right = {base: j for j, (side, base) in enumerate(split) if side == "R"}
    return [(j, right[base]) for j, (side, base) in enumerate(split)
            if side == "L" and base in right]


def heading_joints(db):
    """(left, right) joint pairs that define the root heading (the hip pair:
    L/R children of the root, else the first L/R pair) and the upper-body
    facing (shoulder/arm pair).  Either may be None for unnamed skeletons."""
    names = db.skeleton.names
    parents = db.skeleton.parents
    pairs = _lr_pairs(names)
    hips = [p for p in pairs if parents[p[0]] == db.root and parents[p[1]] == db.root]
    hip = hips[0] if hips else (pairs[0] if pairs else None)
    upper = [p for p in pairs if re.search(r"shoulder|clavicle|upperarm|arm", names[p[0]].lower())]
    chest = upper[0] if upper else hip
    return hip, chest


def _floor_heading(positions, pair, up, fallback):
    """Unit forward vectors (n, 3) in the floor plane from a left/right pair:
    forward = lateral x up (character's left cross up = forward)."""
    if pair is None:
        return fallback
    lateral = positions[:, pair[0]] - positions[:, pair[1]]
    lateral[:, up] = 0.0
    upv = np.zeros(3)
    upv[up] = 1.0
    fwd = np.cross(lateral, upv)
    norm = np.linalg.norm(fwd, axis=1, keepdims=True)
    bad = norm[:, 0] < 1e-9
    fwd = fwd / np.where(norm < 1e-9, 1.0, norm)
    if fallback is not None and bad.any():
        fwd[bad] = fallback[bad]
    return fwd


def character_frames(db, positions):
    """The character's own frame for each posture of ``positions`` (n, J, 3):
    ``origin`` (n, 3) = the root (pelvis) projected on the floor (vertical
    component 0), ``forward`` (n, 3) = the root heading in the floor plane
    (perpendicular to the left->right hip line, pointing where the pelvis
    faces), ``left`` = up x forward, ``up`` = the axis ``db.up``.  A point's
    character coordinates are ``(forward, left, up)`` metres: e.g. a fist
    0.6 m in front at chest height is about ``(0.6, 0, 1.3)``."""
    positions = np.asarray(positions, dtype=np.float64)
    up = db.up
    hip, _ = heading_joints(db)
    fallback = np.zeros((len(positions), 3))
    fallback[:, db.floor[0]] = 1.0
    forward = _floor_heading(positions, hip, up, fallback)
    upv = np.zeros(3)
    upv[up] = 1.0
    left = np.cross(upv, forward)
    origin = positions[:, db.root].copy()
    origin[:, up] = 0.0
    return origin, forward, left, upv


def to_character_frame(db, positions, points):
    """Points (n, 3) (one per posture) in the character frame of each posture
    of ``positions`` (n, J, 3): columns (forward, left, up)."""
    origin, forward, left, upv = character_frames(db, positions)
    rel = np.asarray(points, dtype=np.float64) - origin
    return np.column_stack([np.einsum("ij,ij->i", rel, forward),
                            np.einsum("ij,ij->i", rel, left), rel @ upv])


@dataclass(frozen=True)
class TargetMatch:
    rank: int
    global_frame: int      # frame index of the clips concatenated
    clip: int
    row: int
    key_pose: int          # index into db.key_poses, or -1
    error: float           # ranking cost (metres; see postures_for_target)
    distance: float        # |joint - target| in metres
    position: tuple        # the joint in the character frame (forward, left, up)
    facing_error: float    # degrees between the upper-body facing and ``facing`` (0 if unused)
    colour: tuple          # RGBA floats 0..1, same as render_map's highlight


def _joint_index(db, joint) -> int:
    if isinstance(joint, str):
        return db.skeleton.index(joint)
    j = int(joint)
    if not 0 <= j < db.skeleton.n_joints:
        raise ValueError(f"joint index {j} out of range 0..{db.skeleton.n_joints - 1}")
    return j


def postures_for_target(db, joint, target, *, facing=None, count: int = 8, frames=None,
                        facing_weight: float = 0.5) -> list:
    """Postures that best put ``joint`` (index or name) at ``target``, a
    point ``(forward, left, up)`` in metres in the character's frame (see
    ``character_frames``: origin = pelvis on the floor, forward = pelvis
    heading, up = ``db.up``).  ``facing`` optionally asks for the upper body
    (shoulder line) to face a direction, given in the same frame as a
    ``(forward, left)`` or 3-vector (only its floor part counts) or an angle
    in degrees counter-clockwise from forward; its miss adds
    ``facing_weight * (1 - cos angle)`` metres to the cost.

    Candidates: the key poses (``frames=None``), every frame (``"all"``) or
    the given global frame indices (e.g. ``graph_frames(graph, db)``).
    Returns up to ``count`` TargetMatch, best first, each with its own
    colour (``colours.result_colours``; render_map draws the same colour
    around a matched key pose when given them as ``highlights``)."""
    j = _joint_index(db, joint)
    target = np.asarray(target, dtype=np.float64).reshape(3)
    if frames is None:
        cand = db.key_pose_global_frames()
    else:
        cand = _candidate_frames(db, frames)
    if len(cand) == 0:
        return []
    want = None
    if facing is not None:
        if np.ndim(facing) == 0:
            a = np.radians(float(facing))
            want = np.array([np.cos(a), np.sin(a)])
        else:
            f = np.asarray(facing, dtype=np.float64).reshape(-1)[:2]
            if np.linalg.norm(f) < 1e-9:
                raise ValueError("facing direction must not be zero")
            want = f / np.linalg.norm(f)
    kp_of = _key_pose_of_frame(db)
    cost = np.empty(len(cand))
    dist = np.empty(len(cand))
    local = np.empty((len(cand), 3))
    face_err = np.zeros(len(cand))
    _, chest = heading_joints(db)
    for b in range(0, len(cand), _BLOCK):
        sl = slice(b, b + _BLOCK)
        pos = _gather_positions(db, cand[sl])
        origin, forward, left, upv = character_frames(db, pos)
        rel = pos[:, j] - origin
        loc = np.column_stack([np.einsum("ij,ij->i", rel, forward),
                               np.einsum("ij,ij->i", rel, left), rel @ upv])
        local[sl] = loc
        dist[sl] = np.linalg.norm(loc - target, axis=1)
        cost[sl] = dist[sl]
        if want is not None:
            face = _floor_heading(pos, chest, db.up, forward)
            fx = np.einsum("ij,ij->i", face, forward)
            fy = np.einsum("ij,ij->i", face, left)
            cosang = np.clip(fx * want[0] + fy * want[1], -1.0, 1.0)
            face_err[sl] = np.degrees(np.arccos(cosang))
            cost[sl] += facing_weight * (1.0 - cosang)
    order = np.argsort(cost, kind="stable")[:count]
    colours = result_colours(len(order))
    clip, row = _frame_owner(db, cand[order])
    return [TargetMatch(rank=r, global_frame=int(cand[i]), clip=int(clip[r]), row=int(row[r]),
                        key_pose=kp_of.get(int(cand[i]), -1), error=float(cost[i]),
                        distance=float(dist[i]), position=tuple(float(x) for x in local[i]),
                        facing_error=float(face_err[i]), colour=colours[r])
            for r, i in enumerate(order)]
