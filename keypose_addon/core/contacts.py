"""Foot contacts of the source clips: which feet are planted on which frame.

Legs.  A leg is a chain hip -> knee -> ankle (-> toe) hanging from the
pelvis side of the skeleton: the legs of the body roles (core/limbs.py,
found by structure, with foot names as hints), else the two lowest end
joints (on average over the database) on different branches, each with at
least three bones above it before the branching joint.

Contact points.  Every leg has its ankle and, when present, its toe as
contact points.  A point is planted while it is near its floor level (a
low percentile of its height over the whole database) and slow.  The test
has hysteresis, so contacts do not flicker: a contact needs a frame that is
within ``ENTER_HEIGHT_M`` of the floor level and slower than
``ENTER_SPEED_M_S``, and lasts through the connected frames that stay within
the looser ``EXIT_*`` limits (connected components of the loose mask that
hold a strict frame, ``scipy.ndimage.label``).  The exit speed is high on
purpose: a foot that starts to slide while it is still on the floor (the
foot skate the report measures) stays planted until it lifts.  Gaps of one
or two frames are closed and single-frame contacts dropped.

A foot is planted when any of its points is.  The result is computed once
per database and cached on it (``foot_contacts(db)``).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .limbs import children

ENTER_HEIGHT_M = 0.03
EXIT_HEIGHT_M = 0.05
ENTER_SPEED_M_S = 0.35
EXIT_SPEED_M_S = 2.5
FLOOR_PERCENTILE = 2.0
MIN_GAP = 3          # shorter gaps inside a contact are closed
MIN_CONTACT = 2      # shorter contacts are dropped



@dataclass(frozen=True)
class Leg:
    """Joint indices of one leg (``toe`` is -1 when the chain ends at the ankle)."""

    name: str
    hip: int
    knee: int
    ankle: int
    toe: int = -1

    @property
    def points(self) -> tuple:
        """Contact points: the ankle, then the toe when there is one."""
        return (self.ankle,) if self.toe < 0 else (self.ankle, self.toe)


@dataclass
class FootContacts:
    """Legs found on the skeleton and per-clip contacts of their points.

    ``points (P,)`` joint indices of all contact points, ``point_leg (P,)``
    the leg of each, ``clips[c] (F_c, P)`` bool, ``floor (P,)`` the floor
    level (height) of each point.  ``warning`` says why there are no legs."""

    legs: list
    points: np.ndarray
    point_leg: np.ndarray
    clips: list = field(default_factory=list)
    floor: np.ndarray | None = None
    warning: str | None = None

    @property
    def n_feet(self) -> int:
        return len(self.legs)

    def feet(self, point_contacts) -> np.ndarray:
        """(F, n_feet) bool: a foot is planted when any of its points is."""
        pc = np.asarray(point_contacts, dtype=bool)
        out = np.zeros(pc.shape[:-1] + (self.n_feet,), dtype=bool)
        for f in range(self.n_feet):
            out[..., f] = pc[..., self.point_leg == f].any(axis=-1)
        return out


def _side(name) -> str:
    key = str(name).lower()
    if re.search(r"(^|[^a-z])(l|left)([^a-z]|$)", key) or "left" in key:
        return "L"
    if re.search(r"(^|[^a-z])(r|right)([^a-z]|$)", key) or "right" in key:
        return "R"
    return ""


def _legs_by_roles(db) -> list:
    """The legs of ``db.roles`` (core/limbs.py): hip, knee, ankle and toe
    found by structure, foot names as hints; the two lowest when more."""
    roles = getattr(db, "roles", None)
    legs = list(roles.legs) if roles is not None else []
    if len(legs) > 2:
        heights = db._sample_positions()[..., db.up].mean(axis=0)
        legs = sorted(legs, key=lambda limb: heights[limb.end])[:2]
    return [Leg(db.skeleton.names[limb.end], limb.upper, limb.middle, limb.end, limb.tip) for limb in legs]


def _legs_by_structure(skeleton, heights) -> list:
    """The two lowest end joints on different branches with three bones or
    more below the branching joint."""
    parents = skeleton.parents
    kids = children(parents)
    leaves = [j for j in range(len(parents)) if not kids[j]]
    chains = []
    for leaf in leaves:
        chain = [leaf]
        j = int(parents[leaf])
        while j >= 0 and len(kids[j]) == 1:
            chain.append(j)
            j = int(parents[j])
        if j < 0:
            continue
        # chain: leaf ... first joint below the branching joint j
        if len(chain) < 3:
            continue
        chains.append((float(heights[leaf]), j, chain))
    chains.sort(key=lambda c: c[0])
    legs, used = [], set()
    for h, branch, chain in chains:
        top = chain[-1]
        if top in used:
            continue
        if legs and h > chains[0][0] + 0.25 * max(np.ptp(heights), 1e-9):
            break
        if len(chain) >= 4:
            toe, ankle, knee, hip = chain[0], chain[1], chain[2], chain[3]
        else:
            toe, ankle, knee, hip = -1, chain[0], chain[1], chain[2]
        used.add(top)
        legs.append(Leg(skeleton.names[ankle], hip, knee, ankle, toe))
        if len(legs) == 2:
            break
    return legs if len(legs) == 2 else []


def find_legs(db) -> tuple:
    """(legs, warning): the legs of the body roles, else the two lowest end
    chains; warning when none."""
    legs = _legs_by_roles(db)
    if len(legs) < 2:
        mean_height = np.concatenate([db.positions(c)[..., db.up] for c in range(len(db.clips))]).mean(axis=0)
        legs = _legs_by_structure(db.skeleton, mean_height)
    if len(legs) < 2:
        return [], ("no legs found on the skeleton (no foot/ankle joints with a hip-knee chain above, nor two "
                    "low end joints with three bones above them): generated without foot locking")
    legs.sort(key=lambda leg: (_side(leg.name) != "L", leg.ankle))
    return legs, None


def hysteresis(strict, loose) -> np.ndarray:
    """Frames of ``loose`` connected (along axis 0) to a frame of ``strict``;
    each column of a 2D mask separately."""
    strict = np.asarray(strict, dtype=bool)
    loose = np.asarray(loose, dtype=bool) | strict
    if strict.ndim == 1:
        labels, n = ndimage.label(loose)
        keep = np.zeros(n + 1, dtype=bool)
        keep[np.unique(labels[strict])] = True
        keep[0] = False
        return keep[labels]
    return np.stack([hysteresis(strict[:, i], loose[:, i]) for i in range(strict.shape[1])], axis=1)


def detect_contacts(positions, floor, up: int, fps: float) -> np.ndarray:
    """(F, P) bool contacts of the points ``positions (F, P, 3)`` with floor
    levels ``floor (P,)`` (see the module docstring)."""
    p = np.asarray(positions, dtype=np.float64)
    n = len(p)
    if n == 0:
        return np.zeros((0, p.shape[1]), dtype=bool)
    height = p[..., up] - np.asarray(floor)[None, :]
    if n > 1:
        vel = np.gradient(p, axis=0) * float(fps)
        speed = np.linalg.norm(vel, axis=-1)
    else:
        speed = np.zeros(p.shape[:2])
    strict = (height <= ENTER_HEIGHT_M) & (speed <= ENTER_SPEED_M_S)
    loose = (height <= EXIT_HEIGHT_M) & (speed <= EXIT_SPEED_M_S)
    c = close_gaps(hysteresis(strict, loose))
    if MIN_CONTACT > 1:
        c = ndimage.binary_opening(c, structure=np.ones((MIN_CONTACT, 1), dtype=bool))
    return c


def close_gaps(contacts, gap: int = MIN_GAP) -> np.ndarray:
    """(F, P) contacts with gaps shorter than ``gap`` frames filled (along axis 0)."""
    c = np.asarray(contacts, dtype=bool)
    if len(c) == 0 or gap < 2:
        return c.copy()
    closed = ndimage.binary_closing(c, structure=np.ones((gap,) + (1,) * (c.ndim - 1), dtype=bool))
    # binary_closing erodes at the array ends: keep what was there
    closed[:gap] |= c[:gap]
    closed[-gap:] |= c[-gap:]
    return closed


def blend_contacts(outgoing, incoming) -> np.ndarray:
    """Contacts of the frames of a blend: a point planted on both sides stays
    planted, and so does one planted on either side -- the blend is where the
    two takes' feet slide against each other, so that is where a lock helps
    most (on the fight set, at cost 0, planted-on-both-sides alone left three
    times as many low, unlocked steps inside blends: 1,176 against 377)."""
    return np.asarray(outgoing, dtype=bool) | np.asarray(incoming, dtype=bool)


def foot_contacts(db) -> FootContacts:
    """Legs and per-clip point contacts of a database, cached on it."""
    cached = getattr(db, "_foot_contacts", None)
    if cached is not None:
        return cached
    legs, warning = find_legs(db)
    points = np.array([j for leg in legs for j in leg.points], dtype=np.int64)
    point_leg = np.array([i for i, leg in enumerate(legs) for _ in leg.points], dtype=np.int64)
    result = FootContacts(legs, points, point_leg, warning=warning)
    if len(points):
        heights = np.concatenate([db.positions(c)[:, points, db.up] for c in range(len(db.clips))])
        result.floor = np.percentile(heights, FLOOR_PERCENTILE, axis=0)
        result.clips = [detect_contacts(db.positions(c)[:, points], result.floor, db.up, clip.fps)
                        for c, clip in enumerate(db.clips)]
    else:
        result.floor = np.zeros(0)
        result.clips = [np.zeros((clip.n_frames, 0), dtype=bool) for clip in db.clips]
    try:
        db._foot_contacts = result
    except AttributeError:  # pragma: no cover
        pass
    return result
