"""Procedural fighting motion for the sample scene (bpy-free, numpy only).

Produces a humanoid skeleton ("Fighter", ~1.75 m, Z-up, facing -Y, T-pose rest)
and several takes of seeded, varied fighting motion in the spirit of Kovar's
test set: stance (guard idle), forward / backward steps, punches, kicks and
blocks ("guard").  The takes are choreographed as phrases: single moves
between idle stances and combos, moves flowing into each other without the
stance (punch -> kick, kick -> guard, step forward -> punch, kick -> step
backward, ...; every ordered pair of different moves is played directly).
Every take comes with its key poses (row, type) at the pose
peaks: punch = max reach, kick = max foot height, guard = block held,
stance = idle between moves, forward/backward = mid-step.

The motion is authored as a few smooth control channels (pelvis, feet and hand
targets, torso twist/lean, head) keyed per move and interpolated with a
monotone cubic (so planted feet stay exactly planted), then solved per frame
with analytic two-bone IK for arms and legs.  Results are bone-local pose
channels in Blender's pose-bone convention (see keypose_addon/core/database.py):

    P_j = P_parent @ T(offset_j) @ R(rest_j) @ T(loc_j) @ R(q_j)

Only numpy is needed so the generator runs inside any Blender/bpy build
(the bare bpy wheels ship numpy but not scipy).  Quaternions are scipy order
(x, y, z, w) like the rest of the core.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FPS = 30
TYPES = ("stance", "forward", "backward", "punch", "kick", "guard")
MOVE_TYPES = ("forward", "backward", "punch", "kick", "guard")

# (name, parent, head, tail) in metres, armature space: Z up, the character
# faces -Y (Blender's front view), its left side is +X.  All bones have roll 0;
# legs/spine lie in the YZ plane and arms along X, so every bone's local X (or
# Z for the arms) is a clean anatomical hinge axis.
_CENTER = [
    ("hips", None, (0.0, 0.0, 0.96), (0.0, 0.0, 1.08)),
    ("spine", "hips", (0.0, 0.0, 1.08), (0.0, 0.0, 1.25)),
    ("chest", "spine", (0.0, 0.0, 1.25), (0.0, 0.0, 1.45)),
    ("neck", "chest", (0.0, 0.0, 1.45), (0.0, 0.0, 1.55)),
    ("head", "neck", (0.0, 0.0, 1.55), (0.0, 0.0, 1.75)),
]
_SIDE = [  # left side (+X); the right side is mirrored
    ("shoulder", "chest", (0.03, 0.0, 1.42), (0.17, 0.0, 1.42)),
    ("upper_arm", "shoulder", (0.17, 0.0, 1.42), (0.45, 0.0, 1.42)),
    ("forearm", "upper_arm", (0.45, 0.0, 1.42), (0.70, 0.0, 1.42)),
    ("hand", "forearm", (0.70, 0.0, 1.42), (0.79, 0.0, 1.42)),
    ("thigh", "hips", (0.09, 0.0, 0.92), (0.09, 0.0, 0.50)),
    ("shin", "thigh", (0.09, 0.0, 0.50), (0.09, 0.0, 0.085)),
    ("foot", "shin", (0.09, 0.0, 0.085), (0.09, -0.12, 0.025)),
    ("toe", "foot", (0.09, -0.12, 0.025), (0.09, -0.19, 0.01)),
]


def _bone_table():
    """Bones in depth-first order (the order Blender lists pose bones in)."""
    center = {b[0] for b in _CENTER}
    sides = []
    for suffix, sign in ((".L", 1.0), (".R", -1.0)):
        for name, parent, head, tail in _SIDE:
            sides.append((name + suffix, parent if parent in center else parent + suffix,
                          (sign * head[0], head[1], head[2]), (sign * tail[0], tail[1], tail[2])))
    bones = list(_CENTER)
    arms = [b for b in sides if b[0].split(".")[0] in ("shoulder", "upper_arm", "forearm", "hand")]
    legs = [b for b in sides if b not in arms]
    return bones + arms + legs


@dataclass(frozen=True)
class SkeletonSpec:
    names: tuple
    parents: np.ndarray        # (J,) index, -1 for the root
    heads: np.ndarray          # (J, 3) rest heads, armature space
    tails: np.ndarray          # (J, 3)
    rolls: np.ndarray          # (J,) radians
    rest: np.ndarray           # (J, 3, 3) rest rotation (bone.matrix_local 3x3)
    connected: tuple           # (J,) bool: head == parent's tail

    def index(self, name):
        return self.names.index(name)


def bone_rest_matrix(head, tail, roll=0.0):
    """Blender's bone rest orientation (vec_roll_to_mat3): the minimal rotation
    taking +Y onto the bone direction, then ``roll`` about that direction."""
    n = np.asarray(tail, float) - np.asarray(head, float)
    n = n / np.linalg.norm(n)
    x, y, z = n
    if 1.0 + y > 1e-6:
        k = 1.0 / (1.0 + y)
        m = np.array([[1 - x * x * k, x, -x * z * k],
                      [-x, y, -z],
                      [-x * z * k, z, 1 - z * z * k]])
    else:  # pointing exactly -Y: Blender rotates 180 degrees about Z
        m = np.diag([-1.0, -1.0, 1.0])
    return _axis_angle(n, roll) @ m


def make_skeleton() -> SkeletonSpec:
    table = _bone_table()
    names = tuple(b[0] for b in table)
    parents = np.array([-1 if b[1] is None else names.index(b[1]) for b in table])
    heads = np.array([b[2] for b in table], float)
    tails = np.array([b[3] for b in table], float)
    rolls = np.zeros(len(names))
    rest = np.stack([bone_rest_matrix(h, t, r) for h, t, r in zip(heads, tails, rolls)])
    connected = tuple(bool(p >= 0 and np.allclose(heads[j], tails[p])) for j, p in enumerate(parents))
    return SkeletonSpec(names, parents, heads, tails, rolls, rest, connected)


# ----------------------------------------------------------------- rotations
def _axis_angle(axis, angle):
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = axis
    cx = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return c * np.eye(3) + s * cx + (1 - c) * np.outer(axis, axis)


def _rot(axis, angle):
    """Rotations about a world axis (0, 1, 2) for an array of angles -> (F, 3, 3)."""
    a = np.asarray(angle, float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(u, h):
    """Rotation matrices whose columns are (u, h, u x h) for unit, orthogonal u, h."""
    return np.stack([u, h, np.cross(u, h)], axis=-1)


def matrix_to_quat(m):
    """(..., 3, 3) rotation matrices -> (..., 4) quaternions, scipy (x, y, z, w)."""
    m = np.asarray(m, float)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = np.stack([
        np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], 1 + tr], -1),
        np.stack([1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0],
                  m[..., 2, 1] - m[..., 1, 2]], -1),
        np.stack([m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - tr, m[..., 1, 2] + m[..., 2, 1],
                  m[..., 0, 2] - m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - tr,
                  m[..., 1, 0] - m[..., 0, 1]], -1),
    ], -2)  # (..., 4 candidates, 4); pick the numerically largest
    pick = np.argmax(np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1), axis=-1)
    q = np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., 3:] < 0, -1.0, 1.0)


def quat_to_matrix(q):
    x, y, z, w = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def make_continuous(q):
    """Flip signs along axis 0 so consecutive quaternions lie in one hemisphere
    (keyframe interpolation of the raw components then never takes the long way)."""
    q = q.copy()
    for f in range(1, len(q)):
        flip = np.sum(q[f] * q[f - 1], axis=-1) < 0
        q[f, flip] *= -1
    return q


# ------------------------------------------------------------- interpolation
def pchip(x, y, xq):
    """Monotone piecewise cubic Hermite (Fritsch-Carlson) along axis 0 of ``y``.
    Equal neighbouring keys give an exactly flat segment: planted feet stay put."""
    x = np.asarray(x, float)
    y = np.asarray(y, float).reshape(len(x), -1)
    n = len(x)
    if n == 1:
        return np.repeat(y, len(xq), axis=0)
    h = np.diff(x)
    delta = np.diff(y, axis=0) / h[:, None]
    d = np.zeros_like(y)
    if n > 2:
        w1 = (2 * h[1:] + h[:-1])[:, None]
        w2 = (h[1:] + 2 * h[:-1])[:, None]
        same = (delta[:-1] * delta[1:]) > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            hm = (w1 + w2) / (w1 / delta[:-1] + w2 / delta[1:])
        d[1:-1] = np.where(same, hm, 0.0)
    # one-sided end slopes (shape preserving)
    for end, (hh0, hh1, d0, d1) in ((0, (h[0], h[1] if n > 2 else h[0], delta[0], delta[1] if n > 2 else delta[0])),
                                     (-1, (h[-1], h[-2] if n > 2 else h[-1], delta[-1], delta[-2] if n > 2 else delta[-1]))):
        s = ((2 * hh0 + hh1) * d0 - hh0 * d1) / (hh0 + hh1)
        s = np.where(np.sign(s) != np.sign(d0), 0.0, s)
        s = np.where((np.sign(d0) != np.sign(d1)) & (np.abs(s) > np.abs(3 * d0)), 3 * d0, s)
        d[end] = s
    xq = np.clip(np.asarray(xq, float), x[0], x[-1])
    i = np.clip(np.searchsorted(x, xq, side="right") - 1, 0, n - 2)
    t = ((xq - x[i]) / h[i])[:, None]
    hi = h[i][:, None]
    h00 = 2 * t ** 3 - 3 * t ** 2 + 1
    h10 = t ** 3 - 2 * t ** 2 + t
    h01 = -2 * t ** 3 + 3 * t ** 2
    h11 = t ** 3 - t ** 2
    return h00 * y[i] + h10 * hi * d[i] + h01 * y[i + 1] + h11 * hi * d[i + 1]


# ------------------------------------------------------------------ channels
ANKLE_Z = 0.085                 # ankle height with the foot flat on the floor
FACE = np.array([0.0, -1.0, 0.0])


@dataclass
class _Style:
    """Per-take style so repetitions differ (speed, reach, height, width)."""
    half_width: float
    half_depth: float
    pelvis_z: float
    speed: float
    pelvis_yaw: float
    chest_yaw: float
    lean: float


class _Channels:
    """Keyed control channels; every move keys the channels it drives."""

    def __init__(self, init: dict):
        self.value = {k: np.array(v, float) for k, v in init.items()}
        self.keys = {k: [(0.0, v.copy())] for k, v in self.value.items()}

    def set(self, t, **values):
        t = float(t)
        for name, v in values.items():
            v = np.array(v, float)
            keys = self.keys[name]
            if abs(t - keys[-1][0]) < 1e-6:
                keys[-1] = (keys[-1][0], v)
            elif t < keys[-1][0]:
                raise ValueError(f"channel {name}: key at {t} before {keys[-1][0]}")
            else:
                keys.append((t, v))
            self.value[name] = v

    def pin(self, t):
        """Key every channel at its current value (a move starts from rest here)."""
        for name, v in self.value.items():
            if self.keys[name][-1][0] < t - 1e-6:
                self.keys[name].append((float(t), v.copy()))

    def sample(self, n_frames):
        frames = np.arange(n_frames, dtype=float)
        out = {}
        for name, keys in self.keys.items():
            x = np.array([k[0] for k in keys])
            y = np.array([k[1] for k in keys]).reshape(len(keys), -1)
            out[name] = pchip(x, y, frames).reshape((n_frames,) + np.shape(keys[0][1]))
        return out


class _TakeBuilder:
    """Chains moves; keeps the stance (feet, pelvis) as state between moves."""

    def __init__(self, rng: np.random.Generator, style: _Style):
        self.rng = rng
        self.style = style
        self.t = 0.0
        self.key_poses = []
        s = style
        self.lead = np.array([s.half_width, -s.half_depth, ANKLE_Z])   # left foot in front
        self.rear = np.array([-s.half_width, s.half_depth, ANKLE_Z])
        self.ch = _Channels(self._stance_values(self.lead, self.rear))

    # -- poses -----------------------------------------------------------
    def _guard_hands(self, jitter=0.0):
        r = self.rng
        j = lambda: r.normal(0, jitter, 3) if jitter else 0.0
        lead = np.array([-0.06, 0.30, 0.10]) + j()   # (outward, forward, up) from the shoulder
        rear = np.array([-0.09, 0.24, 0.13]) + j()
        return lead, rear

    def _stance_values(self, lead, rear, jitter=0.0):
        s = self.style
        mid = 0.5 * (lead + rear)
        lh, rh = self._guard_hands(jitter)
        return dict(
            pelvis=[mid[0] + 0.01, mid[1] + 0.02, s.pelvis_z],
            pelvis_yaw=s.pelvis_yaw, pelvis_pitch=0.05, chest_yaw=s.chest_yaw, lean=s.lean, side=0.0,
            head_yaw=0.0, head_pitch=0.05,
            foot_l=lead, foot_l_yaw=-0.15, foot_l_pitch=0.0, toe_l=0.0,
            foot_r=rear, foot_r_yaw=-0.65, foot_r_pitch=0.0, toe_r=0.0,
            hand_l=lh, hand_r=rh, shrug_l=0.05, shrug_r=0.05, reach_l=0.0, reach_r=0.0,
        )

    def _rest_stance(self, t, jitter=0.0):
        self.ch.set(t, **self._stance_values(self.lead, self.rear, jitter))

    def _dur(self, frames):
        return frames * self.style.speed * self.rng.uniform(0.85, 1.18)

    def _mark(self, t, kind):
        self.key_poses.append((int(round(t)), kind))

    # -- moves -----------------------------------------------------------
    def stance(self):
        ch, r = self.ch, self.rng
        t0 = self.t
        ch.pin(t0)
        dur = round(self._dur(r.uniform(14, 24)))
        mid = t0 + dur / 2
        v = self._stance_values(self.lead, self.rear, jitter=0.012)
        v["pelvis"][2] -= r.uniform(0.0, 0.02)        # settle a little
        ch.set(mid, **v)
        self._mark(mid, "stance")
        self._rest_stance(t0 + dur, jitter=0.006)
        self.t = t0 + dur

    def punch(self):
        ch, r, s = self.ch, self.rng, self.style
        side = "l" if r.random() < 0.5 else "r"       # jab (lead) or cross (rear)
        sign = -1.0 if side == "l" else 1.0           # chest yaw towards the punch
        t0 = self.t
        ch.pin(t0)
        hand = f"hand_{side}"
        other = "hand_r" if side == "l" else "hand_l"
        guard = ch.value[hand].copy()
        # wind-up: a small counter-twist, fist drops a little
        t1 = t0 + self._dur(3)
        ch.set(t1, **{hand: guard + [0.0, -0.03, -0.02], "chest_yaw": s.chest_yaw - sign * 0.06})
        # peak: arm straight out at shoulder height (the reach and height vary)
        tp = round(t1 + self._dur(5))
        reach = r.uniform(0.46, 0.515)
        peak = np.array([r.uniform(-0.12, -0.05), reach, r.uniform(-0.03, 0.05)])
        twist = r.uniform(0.12, 0.22) if side == "l" else r.uniform(0.35, 0.55)
        ch.set(tp, **{hand: peak, "chest_yaw": s.chest_yaw + sign * twist,
                      "pelvis_yaw": s.pelvis_yaw + sign * twist * 0.35,
                      f"shrug_{side}": 0.12, f"reach_{side}": 1.0, "lean": s.lean + 0.08,
                      other: ch.value[other] + [0.01, -0.03, 0.01]})
        self._mark(tp, "punch")
        th = tp + 2
        ch.set(th, **{hand: peak - [0.0, 0.015, 0.0], f"reach_{side}": 0.9})
        t3 = th + self._dur(8)
        lh, rh = self._guard_hands(0.008)
        ch.set(t3, hand_l=lh, hand_r=rh, chest_yaw=s.chest_yaw, pelvis_yaw=s.pelvis_yaw,
               lean=s.lean, **{f"shrug_{side}": 0.05, f"reach_{side}": 0.0})
        self.t = t3

    def guard(self):
        ch, r, s = self.ch, self.rng, self.style
        t0 = self.t
        ch.pin(t0)
        t1 = t0 + self._dur(6)
        lh = np.array([-0.11, 0.21, 0.17]) + r.normal(0, 0.01, 3)   # forearms up in front of the face
        rh = np.array([-0.12, 0.19, 0.18]) + r.normal(0, 0.01, 3)
        crouch = r.uniform(0.03, 0.07)
        pel = ch.value["pelvis"].copy()
        pel[2] = s.pelvis_z - crouch
        ch.set(t1, hand_l=lh, hand_r=rh, pelvis=pel, lean=s.lean + r.uniform(0.10, 0.2),
               head_pitch=0.22, shrug_l=0.18, shrug_r=0.18, chest_yaw=s.chest_yaw * 0.5)
        hold = round(self._dur(r.uniform(8, 16)))
        tm = round(t1 + hold / 2)
        ch.set(tm, hand_l=lh + [0.0, 0.01, -0.01], hand_r=rh + [0.0, 0.01, -0.01],
               pelvis=pel - [0.0, 0.0, 0.01])
        self._mark(tm, "guard")
        t2 = t1 + hold
        ch.set(t2, hand_l=lh, hand_r=rh, pelvis=pel)
        t3 = t2 + self._dur(7)
        v = self._stance_values(self.lead, self.rear, 0.006)
        ch.set(t3, **{k: v[k] for k in ("hand_l", "hand_r", "pelvis", "lean", "head_pitch",
                                          "shrug_l", "shrug_r", "chest_yaw")})
        self.t = t3

    def kick(self):
        ch, r, s = self.ch, self.rng, self.style
        side = "r" if r.random() < 0.6 else "l"        # rear-leg kicks are the common ones
        kick_foot, support = (self.rear, self.lead) if side == "r" else (self.lead, self.rear)
        t0 = self.t
        ch.pin(t0)
        pel0 = ch.value["pelvis"].copy()
        # weight shift over the support foot, lean back a little
        t1 = t0 + self._dur(5)
        pel = pel0.copy()
        pel[:2] = 0.75 * support[:2] + 0.25 * pel0[:2]
        pel[2] = s.pelvis_z + 0.03
        yaw_k = 0.25 if side == "r" else -0.1
        ch.set(t1, pelvis=pel, lean=s.lean - 0.08, pelvis_yaw=s.pelvis_yaw + yaw_k * 0.5,
               **{f"foot_{side}": kick_foot.copy()})
        # chamber: knee up, foot hanging under it
        hip = pel + [(0.09 if side == "l" else -0.09), 0.0, -0.04]
        t2 = t1 + self._dur(6)
        chamber = np.array([hip[0], hip[1] - 0.28, r.uniform(0.42, 0.52)])
        ch.set(t2, **{f"foot_{side}": chamber, f"foot_{side}_pitch": 0.5, f"foot_{side}_yaw": 0.0,
                      "pelvis_yaw": s.pelvis_yaw + yaw_k, "lean": s.lean - 0.15})
        # peak: leg extended forward/up (height and reach vary)
        tp = round(t2 + self._dur(5))
        height = r.uniform(0.72, 1.08)
        dist = r.uniform(0.76, 0.81)
        dz = height - hip[2]
        fwd = np.sqrt(max(dist ** 2 - dz ** 2, 0.05))
        peak = np.array([hip[0] + (0.02 if side == "l" else -0.02), hip[1] - fwd, height])
        ch.set(tp, **{f"foot_{side}": peak, f"foot_{side}_pitch": -0.7, f"toe_{side}": -0.5,
                      "lean": s.lean - r.uniform(0.2, 0.32), "pelvis_yaw": s.pelvis_yaw + yaw_k * 1.3})
        self._mark(tp, "kick")
        t3 = tp + self._dur(5)
        ch.set(t3, **{f"foot_{side}": chamber + [0.0, 0.04, -0.03], f"foot_{side}_pitch": 0.45,
                      f"toe_{side}": 0.0, "lean": s.lean - 0.12})
        # put the foot down where it was (a little jitter), back to stance
        t4 = t3 + self._dur(7)
        land = kick_foot + np.array([r.normal(0, 0.015), r.normal(0, 0.02), 0.0])
        kick_foot[:] = land
        v = self._stance_values(self.lead, self.rear)
        ch.set(t4, **{f"foot_{side}": land, f"foot_{side}_pitch": 0.0,
                      f"foot_{side}_yaw": v[f"foot_{side}_yaw"],
                      "pelvis": v["pelvis"], "lean": s.lean, "pelvis_yaw": s.pelvis_yaw})
        self.t = t4 + 2

    def step(self, direction):
        """direction +1: forward (lead foot first), -1: backward (rear foot first)."""
        ch, r, s = self.ch, self.rng, self.style
        t0 = self.t
        ch.pin(t0)
        length = r.uniform(0.2, 0.42)
        move = FACE * length * direction
        # the stance width varies from step to step (the feet are in the air)
        hw = np.clip(s.half_width + r.normal(0, 0.02), 0.1, 0.2)
        hd = np.clip(s.half_depth + r.normal(0, 0.025), 0.12, 0.25)
        first, second = ("l", "r") if direction > 0 else ("r", "l")
        mid_old = 0.5 * (self.lead + self.rear)
        mid_new = mid_old + move
        new = {"l": np.array([mid_new[0] + hw, mid_new[1] - hd, ANKLE_Z]),
               "r": np.array([mid_new[0] - hw, mid_new[1] + hd, ANKLE_Z])}
        old = {"l": self.lead.copy(), "r": self.rear.copy()}
        lift = r.uniform(0.05, 0.09)
        pel0 = ch.value["pelvis"].copy()
        ta = t0 + self._dur(9)
        tb = ta + self._dur(8)
        # the key pose is the first foot in mid-swing (the second one only
        # follows): forward lifts the lead foot, backward the rear foot
        tm = round(0.5 * (t0 + ta))
        for foot, start, end in ((first, t0, ta), (second, ta, tb)):
            swing = 0.5 * (old[foot] + new[foot]) + [0.0, 0.0, lift]
            ch.set(start, **{f"foot_{foot}": old[foot]})      # planted until its turn
            ch.set(tm if foot == first else 0.5 * (start + end),
                   **{f"foot_{foot}": swing, f"foot_{foot}_pitch": 0.12})
            ch.set(end, **{f"foot_{foot}": new[foot], f"foot_{foot}_pitch": 0.0})
        self.lead[:] = new["l"]
        self.rear[:] = new["r"]
        v = self._stance_values(self.lead, self.rear)
        pel_end = np.array(v["pelvis"])
        ch.set(tm, pelvis=pel0 + 0.35 * (pel_end - pel0) - [0.0, 0.0, r.uniform(0.0, 0.015)],
               lean=s.lean + 0.05 * direction)
        ch.set(ta, pelvis=pel0 + 0.7 * (pel_end - pel0))
        self._mark(tm, "forward" if direction > 0 else "backward")
        ch.set(tb + 2, pelvis=pel_end, lean=s.lean)
        self.t = tb + 2


@dataclass
class Take:
    name: str
    rotations: np.ndarray       # (F, J, 4) local pose-bone quaternions, scipy (x, y, z, w)
    translations: np.ndarray    # (F, J, 3) local pose-bone locations (only the hips move)
    key_poses: list             # [(row, type)] rows are 0-based frames of the take
    positions: np.ndarray = field(repr=False)   # (F, J, 3) armature-space bone heads
    tails: np.ndarray = field(repr=False)       # (F, J, 3) armature-space bone tails

    @property
    def n_frames(self):
        return self.rotations.shape[0]


def _two_bone(root, target, pole, l1, l2):
    """Analytic 2-bone IK.  Returns unit directions of both bones and the unit
    hinge normal of the bend plane (F, 3) each."""
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    e = d / np.maximum(dist, 1e-9)
    dist = np.clip(dist, abs(l1 - l2) + 1e-3, (l1 + l2) * 0.999)
    a = (l1 ** 2 - l2 ** 2 + dist ** 2) / (2 * dist)
    b = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    w = _unit(pole - np.sum(pole * e, -1, keepdims=True) * e)
    knee = root + a * e + b * w
    end = root + dist * e
    u1 = _unit(knee - root)
    u2 = _unit(end - knee)
    h = _unit(np.cross(e, w))
    return u1, u2, h


def solve_pose(sk: SkeletonSpec, c: dict):
    """Control channels (per frame) -> global rotations G (F, J, 3, 3) with
    pose_rot_j = G_j @ rest_j, and bone head positions (F, J, 3)."""
    n = len(c["pelvis"])
    J = len(sk.names)
    G = np.tile(np.eye(3), (n, J, 1, 1))
    pos = np.zeros((n, J, 3))
    ix = sk.index

    def place(j):
        p = sk.parents[j]
        pos[:, j] = pos[:, p] + np.einsum("fab,b->fa", G[:, p], sk.heads[j] - sk.heads[p])

    Rz, Rx, Ry = (lambda a: _rot(2, a)), (lambda a: _rot(0, a)), (lambda a: _rot(1, a))
    hips = ix("hips")
    yaw_h = c["pelvis_yaw"]
    G[:, hips] = Rz(yaw_h) @ Rx(c["pelvis_pitch"])
    pos[:, hips] = c["pelvis"]
    yaw_c = yaw_h + c["chest_yaw"]
    G[:, ix("spine")] = Rz(yaw_h + 0.45 * c["chest_yaw"]) @ Ry(0.5 * c["side"]) @ Rx(0.5 * c["lean"])
    G[:, ix("chest")] = Rz(yaw_c) @ Ry(c["side"]) @ Rx(c["lean"])
    G[:, ix("head")] = Rz(c["head_yaw"]) @ Rx(c["head_pitch"])
    G[:, ix("neck")] = Rz(0.5 * (yaw_c + c["head_yaw"])) @ Rx(0.5 * (c["lean"] + c["head_pitch"]))
    for name in ("spine", "chest", "neck", "head"):
        place(ix(name))
    face = Rz(c["head_yaw"])

    for s, sign in (("l", 1.0), ("r", -1.0)):
        S = s.upper()
        # --- arm: clavicle shrug/protraction, then 2-bone IK to the wrist target
        sh, ua, fa, hd = (ix(f"{b}.{S}") for b in ("shoulder", "upper_arm", "forearm", "hand"))
        place(sh)
        shrug, reach = c[f"shrug_{s}"], c[f"reach_{s}"]
        G[:, sh] = G[:, ix("chest")] @ Ry(-sign * shrug) @ Rz(-sign * 0.25 * reach)
        place(ua)
        local = c[f"hand_{s}"] * [sign, -1.0, 1.0]        # (out, forward, up) -> armature axes
        target = pos[:, ua] + np.einsum("fab,fb->fa", face, local)
        pole = np.einsum("fab,b->fa", G[:, ix("chest")], [sign * 0.45, 0.25, -1.0])
        l1 = np.linalg.norm(sk.heads[fa] - sk.heads[ua])
        l2 = np.linalg.norm(sk.heads[hd] - sk.heads[fa])
        u1, u2, h = _two_bone(pos[:, ua], target, pole, l1, l2)
        d_rest = _unit(sk.tails[ua] - sk.heads[ua])
        rest_pole = np.array([0.0, 0.0, -1.0])
        h_rest = _unit(np.cross(d_rest, rest_pole))
        F_rest = _frame(d_rest, h_rest)
        G[:, ua] = _frame(u1, h) @ F_rest.T
        G[:, fa] = _frame(u2, h) @ F_rest.T
        G[:, hd] = G[:, fa]
        place(fa)
        place(hd)
        # --- leg: 2-bone IK hip -> ankle with the knee towards the toes (and up)
        th, sn, ft, to = (ix(f"{b}.{S}") for b in ("thigh", "shin", "foot", "toe"))
        place(th)
        foot_yaw = c[f"foot_{s}_yaw"]
        toes = np.einsum("fab,b->fa", Rz(foot_yaw), FACE)
        pole = toes + [0.0, 0.0, 0.6] + np.einsum("fab,b->fa", Rz(yaw_h), [sign * 0.15, 0.0, 0.0])
        l1 = np.linalg.norm(sk.heads[sn] - sk.heads[th])
        l2 = np.linalg.norm(sk.heads[ft] - sk.heads[sn])
        u1, u2, h = _two_bone(pos[:, th], c[f"foot_{s}"], pole, l1, l2)
        d_rest = np.array([0.0, 0.0, -1.0])
        h_rest = _unit(np.cross(d_rest, FACE))
        F_rest = _frame(d_rest, h_rest)
        G[:, th] = _frame(u1, h) @ F_rest.T
        G[:, sn] = _frame(u2, h) @ F_rest.T
        place(sn)
        place(ft)
        G[:, ft] = Rz(foot_yaw) @ Rx(c[f"foot_{s}_pitch"])
        place(to)
        G[:, to] = G[:, ft] @ Rx(c[f"toe_{s}"])
    return G, pos


def to_local(sk: SkeletonSpec, G, pos):
    """Global delta rotations -> Blender pose-bone channels.
    q_j = rest_j^T G_parent^T G_j rest_j ;  hips loc = rest^T (pos - rest head)."""
    n, J = G.shape[:2]
    local = np.empty_like(G)
    for j, p in enumerate(sk.parents):
        rel = G[:, j] if p < 0 else np.swapaxes(G[:, p], -1, -2) @ G[:, j]
        local[:, j] = sk.rest[j].T @ rel @ sk.rest[j]
    q = make_continuous(matrix_to_quat(local))
    loc = np.zeros((n, J, 3))
    root = int(np.flatnonzero(sk.parents < 0)[0])
    loc[:, root] = (pos[:, root] - sk.heads[root]) @ sk.rest[root]
    return q, loc


def forward_kinematics(sk: SkeletonSpec, q, loc):
    """Bone heads and tails (F, J, 3) from local channels, Blender's convention
    (used to check the round trip and by tests)."""
    R = quat_to_matrix(q)
    n, J = q.shape[:2]
    rot = np.empty((n, J, 3, 3))
    head = np.empty((n, J, 3))
    for j, p in enumerate(sk.parents):
        if p < 0:
            rot[:, j] = sk.rest[j] @ R[:, j]
            head[:, j] = sk.heads[j] + loc[:, j] @ sk.rest[j].T
        else:
            rel_rest = sk.rest[p].T @ sk.rest[j]
            off = sk.rest[p].T @ (sk.heads[j] - sk.heads[p])
            rot[:, j] = rot[:, p] @ rel_rest @ R[:, j]
            head[:, j] = head[:, p] + np.einsum("fab,b->fa", rot[:, p], off) \
                + np.einsum("fab,fb->fa", rot[:, p] @ rel_rest, loc[:, j])
    length = np.linalg.norm(sk.tails - sk.heads, axis=-1)
    tail = head + rot[:, :, :, 1] * length[None, :, None]
    return head, tail


def _euler_circuit(rng, types):
    """A random closed walk using every ordered pair of distinct ``types``
    exactly once (Hierholzer on the complete digraph; every node has equal
    in- and out-degree, so the circuit exists)."""
    out = {t: [u for u in types if u != t] for t in types}
    for t in types:
        rng.shuffle(out[t])
    stack, walk = [types[int(rng.integers(len(types)))]], []
    while stack:
        v = stack[-1]
        if out[v]:
            stack.append(out[v].pop())
        else:
            walk.append(stack.pop())
    return walk[::-1]          # len(types) * (len(types) - 1) + 1 visits


def _phrases(rng, per_type, circuits=2, doubles=(("punch", "punch"), ("forward", "forward"))):
    """Choreography as phrases (move lists played without a stance in between).

    Combos: ``circuits`` random Euler circuits over the five moves, cut into
    pieces of 1..3 consecutive pairs (mostly 2 or 3: 2..4 moves each); every ordered pair
    of different moves (punch -> kick, kick -> guard, step forward -> punch,
    kick -> step backward, ...) is played directly ``circuits`` times.  Plus a
    few same-move doubles (jab-cross, two steps) and single stance-bracketed
    moves until every move type has ``per_type`` repetitions."""
    phrases = []
    for _ in range(circuits):
        walk = _euler_circuit(rng, list(MOVE_TYPES))
        at = 0
        while at < len(walk) - 1:
            n = min(int(rng.choice([1, 2, 2, 3, 3])), len(walk) - 1 - at)
            phrases.append(walk[at: at + n + 1])
            at += n
    phrases.extend(list(d) for d in doubles)
    counts = {m: sum(p.count(m) for p in phrases) for m in MOVE_TYPES}
    for m in MOVE_TYPES:
        phrases.extend([m] for _ in range(max(per_type - counts[m], 0)))
    order = rng.permutation(len(phrases))
    return [phrases[i] for i in order]


# rough frame counts of a move / the stance between phrases (for take balancing)
_EST = {"stance": 19, "forward": 19, "backward": 19, "punch": 18, "kick": 30, "guard": 25}


def _schedule(rng, n_takes, per_type):
    """Phrases dealt to ``n_takes`` takes of about equal length."""
    phrases = _phrases(rng, per_type)
    takes = [[] for _ in range(n_takes)]
    length = np.zeros(n_takes)
    for ph in phrases:     # greedy: the next phrase to the shortest take so far
        k = int(np.argmin(length))
        takes[k].append(ph)
        length[k] += _EST["stance"] + sum(_EST[m] for m in ph)
    return takes


def generate_takes(seed: int = 4, n_takes: int = 7, per_type: int = 13):
    """Deterministic takes of phrases (see ``_phrases``): a stance at both
    ends of every take and between phrases, none inside a combo."""
    rng = np.random.default_rng(seed)
    sk = make_skeleton()
    takes = []
    for number, phrases in enumerate(_schedule(rng, n_takes, per_type), start=1):
        style = _Style(half_width=rng.uniform(0.12, 0.18), half_depth=rng.uniform(0.14, 0.21),
                       pelvis_z=rng.uniform(0.87, 0.905), speed=rng.uniform(0.85, 1.2),
                       pelvis_yaw=rng.uniform(-0.35, -0.2), chest_yaw=rng.uniform(-0.2, -0.08),
                       lean=rng.uniform(0.04, 0.12))
        b = _TakeBuilder(rng, style)
        b.stance()
        for phrase in phrases:
            for i, move in enumerate(phrase):
                if move == "forward":
                    b.step(+1)
                elif move == "backward":
                    b.step(-1)
                else:
                    getattr(b, move)()
            b.stance()
        n_frames = int(np.ceil(b.t)) + 1
        c = b.ch.sample(n_frames)
        # idle life: a light bounce and breathing that never stops
        t = np.arange(n_frames) / FPS
        phase = rng.uniform(0, 2 * np.pi, 3)
        c["pelvis"][:, 2] += 0.007 * np.sin(2 * np.pi * 1.6 * t + phase[0])
        c["lean"] = c["lean"] + 0.015 * np.sin(2 * np.pi * 0.4 * t + phase[1])
        c["head_yaw"] = c["head_yaw"] + 0.03 * np.sin(2 * np.pi * 0.3 * t + phase[2])
        G, pos = solve_pose(sk, c)
        q, loc = to_local(sk, G, pos)
        head, tail = forward_kinematics(sk, q, loc)
        takes.append(Take(f"Fighter_take{number:02d}", q, loc, sorted(b.key_poses), head, tail))
    return sk, takes


if __name__ == "__main__":  # quick summary
    sk, takes = generate_takes()
    total = sum(t.n_frames for t in takes)
    print(f"{len(sk.names)} bones, {len(takes)} takes, {total} frames = {total / FPS:.1f} s")
    for kind in TYPES:
        print(kind, sum(1 for t in takes for _, k in t.key_poses if k == kind))
