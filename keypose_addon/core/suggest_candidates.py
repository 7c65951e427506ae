"""Candidate frames for suggested key poses (see suggest.py): the limbs of any
skeleton found from its hierarchy, per-clip signals of reach, height and
speed, and their extremes, holds and contact changes, all in seconds."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.signal import find_peaks

UNKNOWN = "unknown"      # the type of a suggestion like nothing labelled
SMOOTH_S = 0.05          # Gaussian sigma of the position smoothing (mocap jitter)
MIN_SPACING_S = 0.25     # default minimum time between two suggestions in a clip
PROMINENCE_WINDOW_S = 0.6   # an extreme must stand out within this window
PROMINENCE = 0.10        # ... by this fraction of the signal's spread over the clip
DEEP_HOLD = 0.5          # a hold too: whole-body speed this share of its spread below the motion on both sides
CONTEXT_S = (-0.15, 0.0, 0.15)   # frames compared around a pose (Kovar's window)
MIRROR_MAX_SIDEWAYS = 0.2    # body heights per second, over MIRROR_SPAN_S
MIRROR_SPAN_S = 1.2          # long enough that a punch's weight shift and back cancels out
SPEED_FEATURE_S = 0.3    # effector speeds enter the pose features times this (seconds)


@dataclass(frozen=True)
class Limbs:
    """End effectors of a skeleton found from its hierarchy.

    ``effectors``: leaf joints; ``anchors``: for each, the nearest ancestor
    that branches (where the limb hangs from: the chest for a hand, the
    pelvis for a foot); ``feet``: the effectors that sit lowest on average
    (at most two), used for contacts and stance width."""

    effectors: tuple
    anchors: tuple
    feet: tuple


def find_limbs(skeleton, positions=None, up: int = 2) -> Limbs:
    """Leaf joints of ``skeleton`` that end a limb (one of a mirrored pair,
    when there are pairs) and the joints they hang from.  With
    ``positions`` (F, J, 3) the feet are the two leaves lowest on average;
    without, the two leaves farthest below their anchor in the rest pose."""
    parents = np.asarray(skeleton.parents)
    n = len(parents)
    n_children = np.bincount(parents[parents >= 0], minlength=n)
    leaves = np.flatnonzero(n_children == 0)
    # limbs come in mirrored pairs; a lone leaf (the head, a tail) ends the
    # spine and its extremes are mostly those of the whole body
    perm = mirror_permutation(skeleton)
    paired = leaves[perm[leaves] != leaves]
    if len(paired):
        leaves = paired
    anchors = []
    for leaf in leaves:
        j = int(parents[leaf])
        while j >= 0 and n_children[j] < 2:
            j = int(parents[j])
        anchors.append(max(j, 0))
    if positions is not None and len(positions):
        height = np.asarray(positions)[:, leaves, up].mean(axis=0)
        spread = float(np.ptp(np.asarray(positions)[:, :, up].mean(axis=0))) or 1.0
    else:
        height = -np.array([_chain_length(skeleton, leaf, a) for leaf, a in zip(leaves, anchors)])
        spread = float(np.ptp(height)) or 1.0
    order = np.argsort(height, kind="stable")
    # feet: the lowest leaves, as long as they sit clearly below the rest
    feet = [int(leaves[order[0]])] if len(leaves) > 1 else []
    if len(leaves) > 2 and height[order[1]] - height[order[0]] < 0.25 * spread:
        feet.append(int(leaves[order[1]]))
    return Limbs(tuple(int(x) for x in leaves), tuple(anchors), tuple(feet))


def _chain_length(skeleton, leaf, anchor) -> float:
    total, j = 0.0, int(leaf)
    while j != anchor and j >= 0:
        total += float(np.linalg.norm(skeleton.offsets[j]))
        j = int(skeleton.parents[j])
    return total


def mirror_permutation(skeleton) -> np.ndarray:
    """For each joint its mirror image (left <-> right), found from the
    hierarchy: two children of one joint whose subtrees have the same shape
    and bone lengths are mirror images, and so are their descendants in
    order.  Joints without a twin (the spine, a lone tail) map to
    themselves."""
    parents = np.asarray(skeleton.parents)
    n = len(parents)
    lengths = np.linalg.norm(np.asarray(skeleton.offsets, dtype=np.float64), axis=1)
    unit = max(float(lengths.max()), 1e-12) / 50.0
    children = [[] for _ in range(n)]
    for j in range(n):
        if parents[j] >= 0:
            children[int(parents[j])].append(j)
    sig = [None] * n
    for j in range(n - 1, -1, -1):           # parents come first: children are done before their parent
        sig[j] = (int(round(lengths[j] / unit)), tuple(sorted(sig[c] for c in children[j])))
    perm = np.arange(n)

    def pair(a, b):
        perm[a], perm[b] = b, a
        ca = sorted(children[a], key=lambda c: sig[c])
        cb = sorted(children[b], key=lambda c: sig[c])
        for x, y in zip(ca, cb):
            pair(x, y)

    for j in range(n):
        groups = {}
        for c in children[j]:
            groups.setdefault(sig[c], []).append(c)
        for members in groups.values():
            if len(members) == 2 and perm[members[0]] == members[0]:
                pair(*members)
    return perm


def lateral_speed(positions, rows, fps, perm, root, up=2, span=None):
    """Sideways speed of the pelvis around ``rows`` (per second, in body
    heights): the part of travel a mirror image reverses.  Without a
    mirrored pair of joints every direction of travel counts."""
    travel = body_travel(positions, fps, perm, root, up, span, rows=rows)
    return np.abs(travel[:, 1]) if _side_joint(perm) is not None else travel[:, 0]


def _side_joint(perm):
    """The first joint of a mirrored pair (the hips, below the pelvis), or None."""
    side = [j for j in np.flatnonzero(np.asarray(perm) != np.arange(len(perm))) if j > perm[j]]
    return int(side[0]) if side else None


def body_travel(positions, fps, perm, root, up=2, span=None, rows=None):
    """Travel of the pelvis in the body's own frame at ``rows`` (default every
    frame), (n, 2): forward and sideways speed (per second, in body heights),
    averaged over ``span`` seconds so a strike's shift of weight cancels out.
    Sideways is the line through the first mirrored pair of joints (the
    hips); without one the first column is the speed and the second 0."""
    p = np.asarray(positions, dtype=np.float64)
    span = MIRROR_SPAN_S if span is None else span
    floor = [a for a in range(3) if a != up]
    half = max(1, int(round(span * fps / 2)))
    rows = np.arange(len(p)) if rows is None else np.asarray(rows, dtype=np.int64)
    lo, hi = np.clip(rows - half, 0, len(p) - 1), np.clip(rows + half, 0, len(p) - 1)
    travel = (p[hi, root][:, floor] - p[lo, root][:, floor]) / np.maximum(hi - lo, 1)[:, None] * fps
    height = float(np.median(np.ptp(p[:, :, up], axis=1))) or 1.0
    j = _side_joint(perm)
    if j is None:
        return np.stack([np.linalg.norm(travel, axis=1), np.zeros(len(rows))], axis=1) / height
    side = p[rows, j][:, floor] - p[rows, perm[j]][:, floor]
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-9)
    ahead = np.stack([-side[:, 1], side[:, 0]], axis=1)
    return np.stack([np.sum(travel * ahead, axis=1), np.sum(travel * side, axis=1)], axis=1) / height


def mirror_clouds(clouds, perm, n_joints, up=2):
    """Point clouds (m, W * J, 3) reflected through a vertical plane with left
    and right joints swapped: a left punch becomes a right punch.  Any
    vertical plane will do, the posture distance aligns the heading anyway."""
    a = [ax for ax in range(3) if ax != up][0]
    m = np.array(clouds, dtype=np.float64).reshape(len(clouds), -1, n_joints, 3)[:, :, perm]
    m[..., a] *= -1.0
    return m.reshape(len(clouds), -1, 3)


# ---------------------------------------------------------------------------
# candidates
# ---------------------------------------------------------------------------
def _frames(seconds, fps) -> int:
    return max(1, int(round(seconds * fps)))


def _extremes(signal, fps, spacing_s, *, maximum=True):
    """Rows where ``signal`` (F, S) is a local maximum (or minimum) over
    +-spacing/2 and stands out by ``PROMINENCE`` of its spread over the clip
    within ``PROMINENCE_WINDOW_S``.  Returns (rows, signal index, strength)."""
    x = np.asarray(signal, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if not maximum:
        x = -x
    n = len(x)
    if n < 3:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    size = 2 * max(1, _frames(spacing_s / 2, fps)) + 1
    peak = x == ndimage.maximum_filter1d(x, size, axis=0, mode="nearest")
    wide = 2 * _frames(PROMINENCE_WINDOW_S / 2, fps) + 1
    floor = ndimage.minimum_filter1d(x, wide, axis=0, mode="nearest")
    low, high = np.percentile(x, [5, 95], axis=0)
    spread = high - low
    strength = (x - floor) / np.maximum(spread, 1e-9)
    keep = peak & (strength >= PROMINENCE)
    # plateaus: keep the first row of a run of equal values
    keep[1:] &= ~(keep[:-1] & (x[1:] == x[:-1]))
    # near the clip's ends the window is cut short: an extreme there is
    # only one of the recording (the take starts or stops mid-motion)
    edge = min(size // 2, n)
    keep[:edge] = keep[n - edge:] = False
    rows, which = np.nonzero(keep)
    return rows.astype(np.int64), which.astype(np.int64), strength[rows, which]


def _deep_minima(signal, fps, spacing_s):
    """Rows where the 1-D ``signal`` dips below the higher ground on both
    sides (its topographic prominence, scipy.signal.find_peaks) by
    ``DEEP_HOLD`` of its spread over the clip, at least spacing/2 apart.  A
    fighter's guard between two strikes is a long, shallow-bottomed lull:
    within ``PROMINENCE_WINDOW_S`` it does not stand out, between the two
    strikes it does.  Returns (rows, strength) as ``_extremes``."""
    x = -np.asarray(signal, dtype=np.float64).ravel()
    if len(x) < 3:
        return np.zeros(0, np.int64), np.zeros(0)
    low, high = np.percentile(x, [5, 95])
    spread = max(float(high - low), 1e-9)
    half = _frames(spacing_s / 2, fps)
    rows, props = find_peaks(x, prominence=DEEP_HOLD * spread, distance=half)
    inside = (rows >= half) & (rows < len(x) - half)      # as _extremes: not where the window is cut short
    return rows[inside].astype(np.int64), props["prominences"][inside] / spread


def body_height(skeleton, limbs: Limbs) -> float:
    """The character's size from its bones: the longest chain from a foot to
    the top of the hierarchy plus the longest from there to another leaf
    (legs plus torso and head), in world units."""
    def chain(j):
        total = 0.0
        while j >= 0:
            total += float(np.linalg.norm(skeleton.offsets[j]))
            j = int(skeleton.parents[j])
        return total
    scale = abs(float(np.linalg.det(np.asarray(skeleton.world_matrix)[:3, :3]))) ** (1.0 / 3.0) or 1.0
    feet = [chain(j) for j in limbs.feet] or [0.0]
    others = [chain(j) for j in limbs.effectors if j not in limbs.feet] or [0.0]
    size = (max(feet) + max(others)) * scale
    return size if size > 1e-9 else 1.0


def clip_signals(positions, fps, limbs: Limbs, weights, root: int, up: int = 2, height: float = 1.0):
    """The per-frame signals of one clip whose extremes are candidates, as a
    list of ``(kind, (F, S) array, maximum?)``, and the pose features (F, 3E)
    the typing compares: each effector's reach and height and its speed
    relative to the pelvis, in body heights (and per second)."""
    p = ndimage.gaussian_filter1d(np.asarray(positions, dtype=np.float64), SMOOTH_S * fps, axis=0,
                                  mode="nearest")
    floor_axes = [a for a in range(3) if a != up]
    eff = list(limbs.effectors)
    anc = list(limbs.anchors)
    reach = np.linalg.norm(p[:, eff][:, :, floor_axes] - p[:, anc][:, :, floor_axes], axis=2)
    ground = np.percentile(p[:, :, up].min(axis=1), 5)
    lift = p[:, eff, up] - ground
    rel = p - p[:, root:root + 1]
    vel = np.gradient(rel, axis=0) * fps if len(p) > 1 else np.zeros_like(rel)
    eff_speed = np.linalg.norm(vel[:, eff], axis=2)
    w = np.asarray(weights, dtype=np.float64)
    body = np.sqrt((np.sum(vel * vel, axis=2) @ w) / w.sum())
    out = [("reach", reach, True), ("height", lift, True), ("turn", eff_speed, False),
           ("hold", body[:, None], False)]
    feet = list(limbs.feet)
    if len(feet) == 2:
        width = np.linalg.norm(p[:, feet[0], floor_axes] - p[:, feet[1], floor_axes], axis=1)
        out.append(("stance", width[:, None], True))
    features = np.concatenate([reach, lift, SPEED_FEATURE_S * eff_speed], axis=1) / height
    return out, features


def mirror_features(features, limbs: Limbs, perm):
    """Pose features of the mirror image: the effector columns swapped."""
    where = {j: i for i, j in enumerate(limbs.effectors)}
    cols = np.array([where.get(int(perm[j]), i) for i, j in enumerate(limbs.effectors)])
    e = len(cols)
    return np.asarray(features)[..., np.concatenate([cols, cols + e, cols + 2 * e])]


def contact_changes(positions, fps, feet, up: int = 2):
    """Rows where a foot touches down or lifts off: a foot is in contact while
    it is near the clip's floor and nearly still (thresholds relative to the
    clip, so no units or body size are assumed)."""
    if not feet:
        return np.zeros(0, np.int64)
    p = ndimage.gaussian_filter1d(np.asarray(positions, dtype=np.float64)[:, list(feet)], SMOOTH_S * fps,
                                  axis=0, mode="nearest")
    if len(p) < 3:
        return np.zeros(0, np.int64)
    h = p[:, :, up]
    low, high = np.percentile(h, [5, 95], axis=0)
    speed = np.linalg.norm(np.gradient(p, axis=0), axis=2) * fps
    slow = np.percentile(speed, 50, axis=0)
    contact = (h < low + 0.2 * np.maximum(high - low, 1e-9)) & (speed <= slow)
    # ignore flickers shorter than a tenth of a second
    contact = ndimage.binary_opening(contact, structure=np.ones((_frames(0.1, fps), 1), bool))
    change = contact[1:] != contact[:-1]
    rows = np.flatnonzero(change.any(axis=1)) + 1
    return rows.astype(np.int64)


@dataclass
class Candidate:
    clip: int
    frame: int
    kinds: tuple          # e.g. ("reach:Hand_R", "hold")
    strength: float


def clip_candidates(positions, fps, limbs: Limbs, weights, root: int, names, *, up: int = 2,
                    min_spacing: float = MIN_SPACING_S, height: float = 1.0):
    """Candidate rows of one clip, ``(rows, kinds, strength, features)``: the
    union of every signal's extremes (sorted, a row may repeat with another
    kind) and the pose features of every frame."""
    rows, kinds, strength = [], [], []
    signals, features = clip_signals(positions, fps, limbs, weights, root, up, height)
    for kind, sig, maximum in signals:
        r, which, s = _extremes(sig, fps, min_spacing, maximum=maximum)
        if kind == "hold":
            deep, deep_s = _deep_minima(sig, fps, min_spacing)
            new = ~np.isin(deep, r)
            r = np.concatenate([r, deep[new]])
            which = np.concatenate([which, np.zeros(np.count_nonzero(new), np.int64)])
            s = np.concatenate([s, deep_s[new]])
        rows.append(r)
        strength.append(s)
        if sig.shape[1] == len(limbs.effectors) and kind != "hold":
            kinds.extend(f"{kind}:{names[limbs.effectors[i]]}" for i in which)
        else:
            kinds.extend([kind] * len(r))
    r = contact_changes(positions, fps, limbs.feet, up)
    rows.append(r)
    strength.append(np.full(len(r), PROMINENCE))
    kinds.extend(["contact"] * len(r))
    rows = np.concatenate(rows)
    strength = np.concatenate(strength)
    kinds = np.array(kinds, dtype=object)
    order = np.argsort(rows, kind="stable")
    return rows[order], kinds[order], strength[order], features


# ---------------------------------------------------------------------------
# what the user has already reviewed
# ---------------------------------------------------------------------------
REVIEWED_GAP_S = 2.0     # two marks closer than this: the user went through what lies between
NEAR_MARKED_S = 0.2      # passed over: not this close to a mark (the same pose, a frame off)


def _gap_to(rows, marked):
    """Frames from each of ``rows`` to the nearest of ``marked`` (sorted)."""
    rows = np.asarray(rows, dtype=np.int64)
    if not len(marked):
        return np.full(len(rows), np.iinfo(np.int64).max)
    slot = np.searchsorted(marked, rows)
    lo = marked[np.clip(slot - 1, 0, len(marked) - 1)]
    hi = marked[np.clip(slot, 0, len(marked) - 1)]
    return np.minimum(np.abs(rows - lo), np.abs(hi - rows))


def reviewed(rows, marked, fps, *, reviewed_gap: float = REVIEWED_GAP_S, margin: float = NEAR_MARKED_S):
    """Which of ``rows`` lie in a stretch the user went through: between two
    marked frames (sorted) less than ``reviewed_gap`` seconds apart, or
    within ``margin`` seconds of a mark.  Also returns whether each row is
    within ``margin`` of a mark."""
    rows = np.asarray(rows, dtype=np.int64)
    marked = np.asarray(marked, dtype=np.int64)
    if not len(marked) or not len(rows):
        return np.zeros(len(rows), bool), np.zeros(len(rows), bool)
    slot = np.searchsorted(marked, rows)                     # marked[slot-1] < row <= marked[slot]
    lo = marked[np.clip(slot - 1, 0, len(marked) - 1)]
    hi = marked[np.clip(slot, 0, len(marked) - 1)]
    near = np.minimum(np.abs(rows - lo), np.abs(hi - rows)) <= margin * fps
    between = (slot > 0) & (slot < len(marked)) & (hi - lo <= reviewed_gap * fps)
    return between | near, near


def kind_reliability(per_clip, canonical) -> dict:
    """For each kind of extreme (effectors named by their mirror-canonical
    joint), how often it fell on a marked key pose where the user went
    through the motion: ``(hits + 1) / (candidates + 2)``.  ``per_clip``:
    ``[(kinds, seen, near), ...]`` per labelled clip (arrays over its
    candidates)."""
    hits, total = {}, {}
    for kinds, seen, near in per_clip:
        for kind, s, n in zip(kinds, seen, near):
            if s:
                key = canonical.get(kind, kind)
                total[key] = total.get(key, 0) + 1
                hits[key] = hits.get(key, 0) + int(n)
    return {k: (hits[k] + 1.0) / (total[k] + 2.0) for k in total}


def passed_over(rows, marked, fps, *, reviewed_gap: float = REVIEWED_GAP_S, margin: float = NEAR_MARKED_S):
    """Candidate ``rows`` the user skipped: between two marked frames (sorted)
    less than ``reviewed_gap`` seconds apart and farther than ``margin``
    seconds from either, the stretch the user evidently went through."""
    rows = np.asarray(rows, dtype=np.int64)
    marked = np.asarray(marked, dtype=np.int64)
    if len(marked) < 2 or not len(rows):
        return np.zeros(0, np.int64)
    slot = np.searchsorted(marked, rows)                     # marked[slot-1] < row <= marked[slot]
    inside = (slot > 0) & (slot < len(marked))
    lo = marked[np.clip(slot - 1, 0, len(marked) - 1)]
    hi = marked[np.clip(slot, 0, len(marked) - 1)]
    ok = inside & (hi - lo <= reviewed_gap * fps) & (rows - lo > margin * fps) & (hi - rows > margin * fps)
    return np.unique(rows[ok])
