"""Suggested key poses: frames that are natural key poses of a motion, typed
from the key poses the user has already marked.

Candidates (per clip, on world joint positions smoothed over a few
hundredths of a second):

* extremes of reach: local maxima of an end effector's horizontal distance
  from the joint its limb hangs from (a punch, a slash, a step), and of its
  height above the clip's floor (a kick, a raised hand);
* turning points: local minima of an end effector's speed relative to the
  pelvis (the chamber of a kick, the end of a swing);
* holds: local minima of whole-body speed (a guard between strikes);
* contact changes: a foot touching down or lifting off, and the frames of
  widest stance (largest distance between the feet).

End effectors are found from the hierarchy alone (the leaf joints); feet are
the leaves that sit lowest on average, so other skeletons, other frame
rates and single long takes need no names.  Every window and spacing is in
seconds and converted with the clip's own fps.

Types: each candidate is compared with the labelled key poses (k-nearest
vote, ``k`` = 5) under a dissimilarity made of the paper's posture distance
(``alignment.pairwise_posture_distance``, weights ``db.joint_weights``) over
a short window of frames around the pose, so a step forward and a step back
differ, plus the distance of a few pose features (each limb end's reach,
height and speed in body heights), so a punch thrown from a crouch still
reads as a punch.  The examples that vote are

* the labelled key poses;
* their mirror images (left and right swapped, found from the hierarchy),
  except for key poses that travel sideways and for types that are each
  other's mirror image (a step left, a step right);
* the candidates the user passed over between two close marks, voting for
  "not a key pose" with a small weight: a candidate they win is dropped.

The confidence is the winning share of the vote times the closeness of the
nearest example of that type.  A candidate farther from every labelled
pose than about half the way from that pose's type to its nearest other
type is ``"unknown"``; unknown candidates that resemble each other are
grouped (average linkage on the square root of the dissimilarity) and
offered as possible new types.

Of the candidates closer together than the minimum spacing one is kept: the
best scored (vote, closeness, and how often its kind of extreme fell on a
marked key pose).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from .alignment import pairwise_posture_distance

UNKNOWN = "unknown"
NOT_KEY = ""             # the vote of candidates the user passed over

# candidates (times in seconds)
SMOOTH_S = 0.05          # Gaussian sigma of the position smoothing (mocap jitter)
MIN_SPACING_S = 0.25     # default minimum time between two suggestions in a clip
PROMINENCE_WINDOW_S = 0.6   # an extreme must stand out within this window
PROMINENCE = 0.10        # ... by this fraction of the signal's spread over the clip
CONTEXT_S = (-0.15, 0.0, 0.15)   # frames compared around a pose (Kovar's window)
# typing
SPEED_FEATURE_S = 0.3    # effector speeds enter the pose features times this (seconds)
FEATURE_WEIGHT = 4.0     # pose features against the posture distance, each over its median
VOTE_WIDTH = 0.25        # width of the vote's kernel, in type separations
UNKNOWN_AT = 0.55        # unknown beyond this share of the way from every labelled pose to its nearest other type
WELL_KNOWN = 20          # examples (with mirror images) after which a type's spread is taken as it is
REVIEWED_GAP_S = 2.0     # two marks closer than this: the user went through what lies between
NEAR_MARKED_S = 0.2      # passed over: not this close to a mark (the same pose, a frame off)
NEGATIVE_VOTE = 0.1      # a passed-over candidate's vote against a labelled key pose's
MIRROR_MAX_SIDEWAYS = 0.2    # body heights per second, over MIRROR_SPAN_S
MIRROR_SPAN_S = 1.2          # long enough that a punch's weight shift and back cancels out
# memory
BLOCK_ELEMENTS = 1_000_000   # distance-matrix entries per block (candidates x examples)
MAX_GROUPED = 2000       # unknown suggestions clustered directly; the rest join their nearest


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
    heights): the part of travel a mirror image reverses.  Sideways is the
    line through the first mirrored pair of joints below the pelvis (the
    hips); without one every direction of travel counts."""
    p = np.asarray(positions, dtype=np.float64)
    span = MIRROR_SPAN_S if span is None else span
    floor = [a for a in range(3) if a != up]
    half = max(1, int(round(span * fps / 2)))
    rows = np.asarray(rows, dtype=np.int64)
    lo, hi = np.clip(rows - half, 0, len(p) - 1), np.clip(rows + half, 0, len(p) - 1)
    travel = (p[hi, root][:, floor] - p[lo, root][:, floor]) / np.maximum(hi - lo, 1)[:, None] * fps
    height = float(np.median(np.ptp(p[:, :, up], axis=1))) or 1.0
    children = np.flatnonzero(np.asarray(perm) != np.arange(len(perm)))
    side = [j for j in children if j > perm[j]]
    if side:
        j = int(side[0])
        axis = p[rows, j][:, floor] - p[rows, perm[j]][:, floor]
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
        return np.abs(np.sum(travel * axis, axis=1)) / height
    return np.linalg.norm(travel, axis=1) / height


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
    # the first and last rows are extremes only of the recording
    keep[0] = keep[-1] = False
    rows, which = np.nonzero(keep)
    return rows.astype(np.int64), which.astype(np.int64), strength[rows, which]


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
# typing
# ---------------------------------------------------------------------------
@dataclass
class Suggestion:
    """A proposed key pose: row ``frame`` of clip ``clip``, its type (or
    ``"unknown"``), a confidence in [0, 1], the extremes that produced it,
    the posture distance (m^2 per unit weight) to the nearest labelled key
    pose, and for unknown ones the index of its possible new type (-1)."""

    clip: int
    frame: int
    type: str
    confidence: float
    kinds: tuple = ()
    distance: float = float("nan")
    nearest: int = -1
    group: int = -1


@dataclass
class NewType:
    """Unknown suggestions that look alike: a possible type not labelled yet."""

    members: list                       # indices into SuggestionResult.suggestions
    representative: int                 # the member closest to the others


@dataclass
class SuggestionResult:
    suggestions: list
    new_types: list = field(default_factory=list)
    scale: float = float("nan")          # the labelled spread used for "unknown" (m^2 per point)
    stats: dict = field(default_factory=dict)

    def above(self, min_confidence: float) -> list:
        return [s for s in self.suggestions if s.confidence >= min_confidence]


def context_clouds(positions, rows, fps, context=None):
    """Point clouds of the frames around each of ``rows``, (len(rows), W * J, 3):
    the posture plus where it is going, so a step forward and a step back
    (alike frozen) differ.  Offsets in seconds; clamped at the clip's ends."""
    positions = np.asarray(positions)
    offsets = np.array([int(round(t * fps)) for t in (CONTEXT_S if context is None else context)])
    idx = np.clip(np.asarray(rows, dtype=np.int64)[:, None] + offsets[None, :], 0, len(positions) - 1)
    return positions[idx].reshape(len(idx), -1, 3)


def _context_weights(weights, context=None):
    return np.tile(np.asarray(weights, dtype=np.float64), len(CONTEXT_S if context is None else context))


def _sq_distances(a, b):
    """Squared Euclidean distances between the rows of ``a`` and ``b`` (GEMM)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    d = (a * a).sum(axis=1)[:, None] + (b * b).sum(axis=1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0)


class Dissimilarity:
    """How unlike two candidate poses are: the paper's posture distance over
    the context window (per unit weight) plus ``FEATURE_WEIGHT`` times the
    squared distance of the pose features, each divided by its median over
    the labelled key poses so neither unit dominates.  The posture distance
    tells a crouched guard from an upright one; the features say which
    effector is out, whatever the rest of the body does (a punch thrown from
    a crouch is still a punch)."""

    def __init__(self, weights, up, clouds=None, features=None):
        self.w = np.asarray(weights, dtype=np.float64)
        self.up = up
        self.posture_scale, self.feature_scale = 0.02, 0.05
        if clouds is not None and len(clouds) >= 2:
            off = ~np.eye(len(clouds), dtype=bool)
            dp = self.posture(clouds, clouds)[off]
            df = _sq_distances(features, features)[off]
            self.posture_scale = float(np.median(dp)) or self.posture_scale
            self.feature_scale = float(np.median(df)) or self.feature_scale

    def posture(self, a, b):
        # float32 like the windowed distance: half the memory traffic, and
        # its rounding (~1e-5 m^2) is far below the differences that matter
        d = pairwise_posture_distance(a, b, self.w, up=self.up, dtype=np.float32)
        return d.astype(np.float64) / float(self.w.sum())

    def __call__(self, clouds_a, feats_a, clouds_b, feats_b):
        return (self.posture(clouds_a, clouds_b) / self.posture_scale
                + FEATURE_WEIGHT * _sq_distances(feats_a, feats_b) / self.feature_scale)


def type_separation(d, types) -> float:
    """How far apart the labelled types are: the median, over the labelled
    key poses, of the dissimilarity (``d``, square) to the nearest key pose
    of ANOTHER type; and the same per type (how far each type is from its
    nearest neighbour type).  A candidate much closer than this to a labelled pose
    is of its type; one as far from every labelled pose as the types are
    from each other is something new.  Scale-free and meaningful from a
    single key pose per type (the spread within a type is not: the repeats
    of one take are nearly identical)."""
    types = np.asarray(types, dtype=object)
    if len(types) < 2 or len(set(types)) < 2:
        return 1.0, {}
    other = np.where(types[:, None] != types[None, :], np.asarray(d, dtype=np.float64), np.inf).min(axis=1)
    per_type = {t: max(float(np.median(other[types == t])), 1e-9) for t in set(types)}
    return max(float(np.median(other)), 1e-9), per_type


def suggest_key_poses(db, *, clips=None, labelled=None, k: int = 5, min_spacing: float = MIN_SPACING_S,
                      unknown_at: float = UNKNOWN_AT, skip_marked: bool = True, mirror: bool = True,
                      negatives: bool = True, weigh_kinds: bool = True) -> SuggestionResult:
    """Suggested key poses for the clips ``clips`` (default all) of ``db``,
    typed from the key poses ``labelled`` (indices into ``db.key_poses``,
    default all).  ``min_spacing`` is in seconds.  With ``skip_marked`` no
    suggestion falls within ``min_spacing`` of a labelled key pose of the
    same clip (it is already marked).  A candidate is "unknown" when it is
    farther from every labelled key pose than ``unknown_at`` times the
    distance from that pose's type to its nearest other type (see
    ``type_separation``; more lenient for types with few examples).  With ``mirror`` a labelled key pose
    also stands for its mirror image (a left punch types a right punch).
    With ``negatives`` the candidates the user passed over between two
    close labelled key poses (see ``passed_over``) vote too, for "not a key
    pose": a candidate they win is not suggested.  With ``weigh_kinds``,
    of two candidates closer than ``min_spacing`` the one whose kinds of
    extreme fell on marked key poses more often wins (``kind_reliability``)."""
    clips = list(range(len(db.clips))) if clips is None else [int(c) for c in clips]
    labelled = list(range(len(db.key_poses))) if labelled is None else [int(i) for i in labelled]
    up = db.up
    names = db.skeleton.names
    n_joints = db.skeleton.n_joints
    kps = [db.key_poses[i] for i in labelled]
    limbs = find_limbs(db.skeleton, db.positions(clips[0] if clips else 0), up)
    height = body_height(db.skeleton, limbs)
    cache = {}

    def analyse(c):
        if c not in cache:
            cache[c] = clip_candidates(db.positions(c), db.clips[c].fps, limbs, db.joint_weights, db.root, names,
                                       up=up, min_spacing=min_spacing, height=height)
        return cache[c]

    def clouds_of(c, rows):
        return context_clouds(db.positions(c), rows, db.clips[c].fps)

    w = _context_weights(db.joint_weights)
    lab_clouds = (np.concatenate([clouds_of(kp.clip, [kp.frame]) for kp in kps]) if kps
                  else np.zeros((0, n_joints * len(CONTEXT_S), 3)))
    lab_feats = (np.stack([analyse(kp.clip)[3][kp.frame] for kp in kps]) if kps
                 else np.zeros((0, 3 * len(limbs.effectors))))
    lab_types = np.array([kp.type for kp in kps], dtype=object)
    metric = Dissimilarity(w, up, lab_clouds, lab_feats)
    separation, type_radius = type_separation(metric(lab_clouds, lab_feats, lab_clouds, lab_feats), lab_types)

    # examples: the labelled key poses, their mirror images, the passed-over candidates
    ex_clouds, ex_feats, ex_types, ex_source = [lab_clouds], [lab_feats], [lab_types], [np.arange(len(kps))]
    if mirror and len(kps):
        perm = mirror_permutation(db.skeleton)
        m_clouds = mirror_clouds(lab_clouds, perm, n_joints, up)
        m_feats = mirror_features(lab_feats, limbs, perm)
        chiral = chiral_types(metric(m_clouds, m_feats, lab_clouds, lab_feats), lab_types)
        # a sidestep's mirror image steps the other way: only key poses that
        # do not travel sideways stand for their mirror image
        sideways = np.array([lateral_speed(db.positions(kp.clip), [kp.frame], db.clips[kp.clip].fps, perm,
                                           db.root, up)[0] for kp in kps])
        keep = np.flatnonzero(~np.isin(lab_types.astype(str), sorted(chiral)) & (sideways < MIRROR_MAX_SIDEWAYS))
        ex_clouds.append(m_clouds[keep])
        ex_feats.append(m_feats[keep])
        ex_types.append(lab_types[keep])
        ex_source.append(keep)
    n_negative = 0
    if negatives and len(kps):
        for c in sorted({kp.clip for kp in kps}):
            marked = np.array(sorted(kp.frame for kp in kps if kp.clip == c), dtype=np.int64)
            rows = passed_over(analyse(c)[0], marked, db.clips[c].fps)
            if len(rows):
                ex_clouds.append(clouds_of(c, rows))
                ex_feats.append(analyse(c)[3][rows])
                ex_types.append(np.full(len(rows), NOT_KEY, dtype=object))
                ex_source.append(np.full(len(rows), -1))
                n_negative += len(rows)
    examples = (np.concatenate(ex_clouds), np.concatenate(ex_feats), np.concatenate(ex_types),
                np.concatenate(ex_source))
    # how often each kind of extreme fell on a marked key pose
    perm = mirror_permutation(db.skeleton)
    canonical = {f"{kind}:{names[j]}": f"{kind}:{names[min(j, int(perm[j]))]}"
                 for kind in ("reach", "height", "turn") for j in limbs.effectors}
    per_clip = []
    for c in sorted({kp.clip for kp in kps}):
        rows, kinds = analyse(c)[:2]
        marked = np.array(sorted(kp.frame for kp in kps if kp.clip == c), dtype=np.int64)
        per_clip.append((kinds, *reviewed(rows, marked, db.clips[c].fps)))
    reliability = kind_reliability(per_clip, canonical) if weigh_kinds else {}

    # every clip's candidates, one per row with every kind that produced it
    per_clip = []
    for c in clips:
        fps = db.clips[c].fps
        rows, kinds, strength, feats = analyse(c)
        if skip_marked and len(rows):
            marked = np.array(sorted(kp.frame for kp in kps if kp.clip == c), dtype=np.int64)
            far = _gap_to(rows, marked) >= _frames(min_spacing, fps)
            rows, kinds, strength = rows[far], kinds[far], strength[far]
        if not len(rows):
            continue
        uniq, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        merged_kinds = [tuple(sorted(set(part))) for part in np.split(kinds, first[1:])]   # rows are sorted
        merged_strength = np.asarray(ndimage.maximum(strength, inverse, np.arange(len(uniq))))
        prior = np.array([max(reliability.get(canonical.get(x, x), 0.5) for x in ks) for ks in merged_kinds])
        per_clip.append((c, uniq, merged_kinds, prior * 1.0, merged_strength))
    if not per_clip:
        return SuggestionResult([], [], separation, {"labelled": len(kps), "clips": len(clips), "suggestions": 0,
                                                     "unknown": 0, "passed_over": n_negative,
                                                     "separation": separation})
    cand_clip = np.concatenate([np.full(len(p[1]), p[0]) for p in per_clip])
    cand_row = np.concatenate([p[1] for p in per_clip])

    def gather(sel):
        """Context clouds and features of the candidates ``sel``."""
        clouds = np.empty((len(sel), examples[0].shape[1], 3))
        feats = np.empty((len(sel), examples[1].shape[1]))
        for c in np.unique(cand_clip[sel]):
            m = cand_clip[sel] == c
            clouds[m] = clouds_of(int(c), cand_row[sel][m])
            feats[m] = analyse(int(c))[3][cand_row[sel][m]]
        return clouds, feats

    # typed all together, in blocks: the examples' share of the work is done once per block
    typed = _blockwise(lambda lo, hi: _type_candidates(
        metric(*gather(np.arange(lo, hi)), examples[0], examples[1]), examples[2], examples[3], k,
        separation, type_radius, unknown_at), len(cand_row), examples[0].shape[0])

    results, chosen = [], []
    start = 0
    for c, uniq, merged_kinds, prior, merged_strength in per_clip:
        part = slice(start, start + len(uniq))
        start += len(uniq)
        score = prior * typed["score"][part] + 1e-3 * merged_strength
        for i in _space_out(uniq, score, _frames(min_spacing, db.clips[c].fps)):
            g = part.start + i
            if typed["type"][g] == NOT_KEY:
                continue
            src = int(typed["nearest"][g])
            results.append(Suggestion(clip=int(c), frame=int(uniq[i]), type=str(typed["type"][g]),
                                      confidence=float(typed["confidence"][g]), kinds=merged_kinds[i],
                                      distance=float(typed["distance"][g]),
                                      nearest=int(labelled[src]) if src >= 0 else -1))
            chosen.append(g)
    unknown = np.array([n for n, s in enumerate(results) if s.type == UNKNOWN], dtype=np.int64)
    new_types = (_group_unknown(results, unknown, gather(np.asarray(chosen, dtype=np.int64)[unknown]), metric,
                                separation * unknown_at) if len(unknown) >= 2 else [])
    return SuggestionResult(results, new_types, separation,
                            {"labelled": len(kps), "clips": len(clips), "suggestions": len(results),
                             "unknown": sum(s.type == UNKNOWN for s in results), "passed_over": n_negative,
                             "separation": separation, "effectors": [names[j] for j in limbs.effectors],
                             "feet": [names[j] for j in limbs.feet]})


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


def chiral_types(d_mirror, types) -> set:
    """Labelled types that are each other's mirror image (a step left and a
    step right): the mirror images of most of A's key poses (rows of
    ``d_mirror``, against the key poses as they are) are nearest to a key
    pose of B, and those of B nearest to A.  These must not stand for their
    own mirror image."""
    types = np.asarray(types, dtype=object)
    if len(types) < 2:
        return set()
    nearest = types[np.argmin(d_mirror, axis=1)]
    major = {}
    for t in set(types):
        got, counts = np.unique(nearest[types == t].astype(str), return_counts=True)
        major[t] = got[np.argmax(counts)]
    return {a for a, b in major.items() if b != a and major.get(b) == a}


def _blockwise(fn, n, width, budget=None):
    """``fn(lo, hi)`` (a dict of arrays over rows lo..hi) over blocks of rows
    whose (rows x ``width``) matrices stay within ``budget`` elements,
    concatenated: one long take must not need one huge distance matrix."""
    step = max(1, int((BLOCK_ELEMENTS if budget is None else budget) // max(width, 1)))
    parts = [fn(lo, min(lo + step, n)) for lo in range(0, n, step)]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def _type_candidates(d, ex_types, ex_source, k, separation, type_radius, unknown_at):
    """k-nearest vote of the examples (columns of ``d``) for each candidate
    (rows), each neighbour weighted by ``exp(-d / (VOTE_WIDTH * separation))``."""
    n = d.shape[0]
    out = {"type": np.full(n, UNKNOWN, dtype=object), "confidence": np.zeros(n), "distance": np.full(n, np.inf),
           "nearest": np.full(n, -1, np.int64), "score": np.zeros(n)}
    is_key = ex_types != NOT_KEY
    if not np.any(is_key) or not n:
        return out
    kk = min(k, d.shape[1])
    near = np.argpartition(d, kk - 1, axis=1)[:, :kk] if kk < d.shape[1] else np.argsort(d, axis=1)
    dn = np.take_along_axis(d, near, axis=1)
    type_names = np.array(sorted(set(ex_types)), dtype=object)
    code = np.searchsorted(type_names, ex_types)
    nc = code[near]
    vote = np.exp(-dn / (VOTE_WIDTH * separation))
    vote = np.where(type_names[nc] == NOT_KEY, NEGATIVE_VOTE * vote, vote)
    tally = np.zeros((n, len(type_names)))
    np.add.at(tally, (np.repeat(np.arange(n), kk), nc.ravel()), vote.ravel())
    win = np.argmax(tally, axis=1)
    share = tally[np.arange(n), win] / np.maximum(tally.sum(axis=1), 1e-300)
    # closeness: the nearest example of the winning type
    masked = np.where(code[None, :] == win[:, None], d, np.inf)
    arg_win = masked.argmin(axis=1)
    d_win = masked[np.arange(n), arg_win]
    closeness = np.exp(-d_win / separation)
    d_key = np.where(is_key[None, :], d, np.inf)
    arg_key = d_key.argmin(axis=1)
    d_key = d_key[np.arange(n), arg_key]
    # unknown: farther from every labelled pose than a fraction of the way
    # from that pose's type to its nearest other type
    # A type known from few examples has not shown its variety yet: be as
    # much more lenient as the standard error of its spread is larger.
    counts = np.array([np.count_nonzero(ex_types == t) for t in type_names])
    lenient = np.sqrt(np.maximum(1.0, WELL_KNOWN / np.maximum(counts, 1)))
    radius = (np.array([type_radius.get(t, separation) for t in type_names]) * lenient)[code]
    known = np.min(np.where(is_key[None, :], d / radius[None, :], np.inf), axis=1) <= unknown_at
    not_key = type_names[win] == NOT_KEY
    out["type"] = np.where(not_key, NOT_KEY, np.where(known, type_names[win], UNKNOWN))
    out["confidence"] = np.where(known & ~not_key, share * closeness, 0.0)
    out["distance"] = d_key
    out["nearest"] = ex_source[arg_key]
    # which of two close candidates to keep: the one nearer to labelled poses
    out["score"] = np.where(not_key, 0.0, share * np.exp(-d_key / separation))
    return out


def _space_out(rows, score, spacing):
    """Indices of ``rows`` (sorted) to keep so that no two kept rows are
    closer than ``spacing``, best ``score`` first (greedy, as non-maximum
    suppression)."""
    order = np.argsort(-score, kind="stable")
    taken = np.zeros(int(rows.max()) + spacing + 1 if len(rows) else 1, dtype=bool)
    keep = []
    for i in order:       # candidates per clip are few (one every few frames at most)
        r = int(rows[i])
        lo = max(r - spacing + 1, 0)
        if not taken[lo:r + spacing].any():
            taken[r] = True
            keep.append(int(i))
    return sorted(keep, key=lambda i: rows[i])


def _group_unknown(results, idx, cand, metric, cut):
    """Group the unknown suggestions that look alike (average linkage on the
    square root of the dissimilarity, cut at ``cut``); groups of two or more
    are possible new types.  Beyond ``MAX_GROUPED`` unknown suggestions an
    even sample is clustered and every other one joins the group of its
    nearest sampled suggestion when that is within the cut.  ``idx``: the
    unknown ones among ``results``; ``cand``: their (clouds, features)."""
    clouds, feats = cand
    sample = np.unique(np.linspace(0, len(idx) - 1, min(len(idx), MAX_GROUPED)).astype(np.int64))
    d = metric(clouds[sample], feats[sample], clouds[sample], feats[sample])
    d = 0.5 * (d + d.T)
    np.fill_diagonal(d, 0.0)
    root = np.sqrt(np.maximum(d, 0.0))
    labels = np.zeros(len(idx), np.int64)
    labels[sample] = fcluster(linkage(squareform(root, checks=False), method="average"), np.sqrt(cut),
                              criterion="distance")
    rest = np.setdiff1d(np.arange(len(idx)), sample)
    if len(rest):
        near = _blockwise(lambda lo, hi: _nearest(metric(clouds[rest[lo:hi]], feats[rest[lo:hi]], clouds[sample],
                                                         feats[sample])), len(rest), len(sample))
        labels[rest] = np.where(near["distance"] <= cut, labels[sample][near["index"]], 0)
    groups = []
    for lab in np.unique(labels[labels > 0]):
        members = np.flatnonzero(labels == lab)
        if len(members) < 2:
            continue
        core = np.intersect1d(members, sample)
        pos = np.searchsorted(sample, core)
        rep = core[np.argmin(root[np.ix_(pos, pos)].sum(axis=1))]
        for m in members:
            results[idx[m]].group = len(groups)
        groups.append(NewType([int(idx[m]) for m in members], int(idx[rep])))
    return groups


def _nearest(d):
    arg = np.argmin(d, axis=1)
    return {"index": arg, "distance": d[np.arange(len(d)), arg]}


# ---------------------------------------------------------------------------
# scoring against known key poses (tests and benchmarks)
# ---------------------------------------------------------------------------
def score_suggestions(suggestions, truth, *, tolerance: int = 5, known_types=None) -> dict:
    """Recall, precision and type accuracy of ``suggestions`` against
    ``truth`` (``(clip, frame, type)`` triples).  A true key pose is found
    when a suggestion of its clip lies within ``tolerance`` frames; its type
    is right when the nearest such suggestion has its type, or, for a type
    not in ``known_types`` (nothing labelled to learn it from), when that
    suggestion is "unknown".  A suggestion is correct (precision) when a true
    key pose of its clip lies within ``tolerance``."""
    known = None if known_types is None else set(known_types)
    by_clip = {}
    for s in suggestions:
        by_clip.setdefault(s.clip, []).append(s)
    found = right = right_strict = 0
    for clip, frame, kind in truth:
        cands = by_clip.get(clip, [])
        if not cands:
            continue
        gaps = np.abs(np.array([s.frame for s in cands]) - frame)
        best = int(np.argmin(gaps))
        if gaps[best] > tolerance:
            continue
        found += 1
        got = cands[best].type
        right_strict += got == kind
        right += got == kind or (known is not None and kind not in known and got == UNKNOWN)
    truth_by_clip = {}
    for clip, frame, _ in truth:
        truth_by_clip.setdefault(clip, []).append(frame)
    correct = sum(1 for s in suggestions
                  if s.clip in truth_by_clip
                  and np.min(np.abs(np.array(truth_by_clip[s.clip]) - s.frame)) <= tolerance)
    n_truth = len(truth)
    return {"key_poses": n_truth, "suggestions": len(suggestions), "found": found, "correct": correct,
            "recall": found / n_truth if n_truth else float("nan"),
            "precision": correct / len(suggestions) if suggestions else float("nan"),
            "type_accuracy": right / found if found else float("nan"),
            "type_accuracy_strict": right_strict / found if found else float("nan")}


# ---------------------------------------------------------------------------
# output: key-pose JSON, map positions
# ---------------------------------------------------------------------------
def _file_key(name: str) -> str:
    return name if name.lower().endswith(".bvh") else f"{name}.bvh"


def keypose_json(db, result: SuggestionResult, *, min_confidence: float = 0.0, include_marked: bool = True) -> dict:
    """The suggestions as a key-pose table in the import format
    ``{clip file: [{"frame": row, "type": name, ...}]}`` (rows 0-based, the
    BVH frame for imported clips), each entry with its ``confidence`` and
    ``"suggested": true``; unknown ones of a possible new type carry
    ``"new_type": "new1"`` and so on.  With ``include_marked`` the labelled
    key poses are listed too (``"suggested": false``, confidence 1), so the
    file fed back with ``--keyposes`` marks everything.  Suggestions under
    ``min_confidence`` are left out (unknown ones have confidence 0)."""
    table = {_file_key(c.name): [] for c in db.clips}
    if include_marked:
        for kp in db.key_poses:
            table[_file_key(db.clips[kp.clip].name)].append(
                {"frame": int(kp.frame), "type": kp.type, "confidence": 1.0, "suggested": False})
    for s in result.suggestions:
        if s.confidence < min_confidence:
            continue
        entry = {"frame": int(s.frame), "type": s.type, "confidence": round(float(s.confidence), 4),
                 "suggested": True, "kinds": list(s.kinds)}
        if s.group >= 0:
            entry["new_type"] = f"new{s.group + 1}"
        table[_file_key(db.clips[s.clip].name)].append(entry)
    for entries in table.values():
        entries.sort(key=lambda e: e["frame"])
    return {k: v for k, v in table.items() if v}


def map_positions(db, latent_map, suggestions, *, k: int = 3) -> np.ndarray:
    """Where suggestions sit on a latent map, ``(n, 2)`` in its (u, v): the
    average of the map positions of the ``k`` key poses on the map nearest to
    each (posture distance of the single frame), weighted by closeness.  A
    suggestion is not part of the map's MDS, so this places it among the
    poses it resembles without moving them."""
    kps = np.asarray(latent_map.key_poses, dtype=np.int64)
    if not len(suggestions) or not len(kps):
        return np.zeros((0, 2))
    coords = np.asarray(latent_map.coords, dtype=np.float64).reshape(-1, 2)
    clouds = np.stack([db.positions(s.clip)[s.frame] for s in suggestions])
    mapped = db.key_pose_positions()[kps]
    d = pairwise_posture_distance(clouds, mapped, db.joint_weights, up=db.up)
    kk = min(k, len(kps))
    near = np.argsort(d, axis=1, kind="stable")[:, :kk]
    dn = np.take_along_axis(d, near, axis=1)
    w = 1.0 / (dn + 1e-6 * (1.0 + dn.mean()))
    return (coords[near] * w[:, :, None]).sum(axis=1) / w.sum(axis=1, keepdims=True)
