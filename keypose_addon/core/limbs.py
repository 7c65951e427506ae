"""Body roles found from the skeleton's structure: spine, head, legs, arms.

Names are not needed (renaming every bone changes nothing), so the same
capture gets the same joint weights under Bandai, Mixamo (``mixamorig:``)
or Rigify (``DEF-``) names.  From the pelvis (``db.root``):

* the spine is the path that climbs into the highest subtree at every branch
  (mean heights over a sample of frames); the head is the second joint after
  the spine's last branching joint (the first is the neck);
* a limb is a chain hanging from a spine joint, followed while each joint has
  one child, down to a leaf or a branching joint (a hand with fingers), of at
  least three joints.  Joints where the chain never bends (split segments
  such as Rigify's ``thigh`` / ``thigh.001``) are merged;
* the knee or elbow is the joint between the limb's two longest consecutive
  segments; the segment after it ends at the ankle or wrist.  Legs are the
  limbs whose end hangs below the pelvis.  A name that says foot / ankle or
  hand / wrist below the knee or elbow is taken as that end (a hint only).

Joint weights (Kovar et al. weigh joints by how much they matter visually):
the knee / elbow and everything below it 2, the head and below it 1.5, the
rest 1, joints above the pelvis 0 (they measure where the take was shot, not
the posture).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

MERGE_BEND_DEG = 10.0     # a split segment: straight within this angle ...
MERGE_RANGE_DEG = 2.0     # ... and its bend changes less than this over the motion
_FOOT = ("foot", "ankle")
_HAND = ("hand", "wrist")
_NOT_END = ("toe", "finger", "thumb", "index", "middle", "ring", "pinky", "palm", "ik", "pole", "target")


def name_key(name) -> str:
    """Lower-case letters of a bone name after any namespace (``mixamorig:``)."""
    return re.sub(r"[^a-z]", "", str(name).rsplit(":", 1)[-1].lower())


@dataclass(frozen=True)
class Limb:
    kind: str          # "leg" or "arm"
    chain: tuple       # joints from the limb's first joint down to its last
    upper: int         # hip / shoulder joint: start of the upper segment
    middle: int        # knee / elbow
    end: int           # ankle / wrist
    tip: int = -1      # the next joint of the chain after the end (toe), -1 if none


@dataclass
class Roles:
    root: int
    spine: tuple = ()
    head: int = -1
    limbs: list = field(default_factory=list)

    @property
    def legs(self):
        return [limb for limb in self.limbs if limb.kind == "leg"]

    @property
    def arms(self):
        return [limb for limb in self.limbs if limb.kind == "arm"]


def children(parents):
    kids = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[int(p)].append(j)
    return kids


def _subtree_top(parents, heights):
    top = np.array(heights, dtype=np.float64)
    for j in range(len(parents) - 1, -1, -1):
        p = int(parents[j])
        if p >= 0:
            top[p] = max(top[p], top[j])
    return top


def _straight_joints(positions, parents, chain):
    """Joints of ``chain`` (not its ends) where the chain never bends."""
    if len(chain) < 3 or len(positions) < 2:
        return set()
    idx = np.asarray(chain)
    inner = idx[1:-1]
    a = positions[:, inner] - positions[:, parents[inner]]
    b = positions[:, idx[2:]] - positions[:, inner]
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    cos = np.einsum("fjk,fjk->fj", a, b) / np.maximum(na * nb, 1e-12)
    bend = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    moving = np.ptp(bend, axis=0)
    if not np.any(moving > 5.0):
        return set()      # a limb that never moves says nothing about its joints
    straight = (bend.mean(axis=0) < MERGE_BEND_DEG) & (moving < MERGE_RANGE_DEG)
    return {int(j) for j in inner[straight]}


def _hinted(names, joints, keys):
    for j in joints:
        key = name_key(names[j])
        if any(k in key for k in keys) and not any(k in key for k in _NOT_END):
            return j
    return None


def _limb(skeleton, positions, chain, lengths, kind):
    merged = _straight_joints(positions, skeleton.parents, chain)
    real = [j for j in chain if j not in merged]
    if len(real) < 3:
        return None
    seg = np.array([np.linalg.norm(positions[:, real[i + 1]] - positions[:, real[i]], axis=-1).mean()
                    for i in range(len(real) - 1)]) if len(positions) else lengths[real[1:]]
    pair = int(np.argmax(seg[:-1] + seg[1:]))
    upper, middle = real[pair], real[pair + 1]
    below = real[pair + 2:]
    end = _hinted(skeleton.names, below, _FOOT if kind == "leg" else _HAND)
    if end is None:
        end = real[pair + 2]
    after = real[real.index(end) + 1:]
    return Limb(kind, tuple(chain), upper, middle, end, after[0] if after else -1)


def find_roles(skeleton, positions, root: int, up: int = 2) -> Roles:
    """Spine, head and limbs of ``skeleton`` from sample world positions
    ``(F, J, 3)`` (a few hundred frames are plenty)."""
    parents = skeleton.parents
    positions = np.asarray(positions, dtype=np.float64)
    kids = children(parents)
    heights = positions[..., up].mean(axis=0) if len(positions) else np.zeros(len(parents))
    top = _subtree_top(parents, heights)
    lengths = np.linalg.norm(skeleton.offsets, axis=1)
    spine = [int(root)]
    while kids[spine[-1]]:
        spine.append(max(kids[spine[-1]], key=lambda c: (top[c], -c)))
    on_spine = set(spine)
    branching = [i for i, j in enumerate(spine[:-1]) if len(kids[j]) > 1]
    tail = spine[branching[-1] + 1:] if branching else spine[1:]
    head = tail[1] if len(tail) >= 2 else (tail[0] if tail else -1)
    limbs = []
    for s in spine[:-1]:
        for c in kids[s]:
            if c in on_spine:
                continue
            chain = [c]
            while len(kids[chain[-1]]) == 1:
                chain.append(kids[chain[-1]][0])
            if len(chain) < 3:
                continue
            kind = "leg" if heights[chain[-1]] < heights[root] else "arm"
            limb = _limb(skeleton, positions, chain, lengths, kind)
            if limb is not None:
                limbs.append(limb)
    return Roles(root=int(root), spine=tuple(spine), head=int(head), limbs=limbs)


def _subtree(kids, j):
    out, stack = [], [j]
    while stack:
        k = stack.pop()
        out.append(k)
        stack.extend(kids[k])
    return out


def structural_joint_weights(skeleton, roles: Roles) -> np.ndarray:
    """Per-joint weights from the roles (see the module docstring)."""
    parents = skeleton.parents
    kids = children(parents)
    weights = np.ones(len(parents))
    if roles.head >= 0:
        weights[_subtree(kids, roles.head)] = 1.5
    for limb in roles.limbs:
        weights[_subtree(kids, limb.middle)] = 2.0
    j = int(parents[roles.root])
    while j >= 0 and weights.sum() - weights[j] > 0:
        weights[j] = 0.0
        j = int(parents[j])
    return weights
