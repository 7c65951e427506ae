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
marked key pose); of the suggestions of one type closer than a share of how
far apart the user marks that type, the stillest (suggest_spacing.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from .alignment import pairwise_posture_distance
from .suggest_spacing import TYPE_SPACING_SHARE, body_motion, suppress_per_type, type_spacing
from .suggest_candidates import (  # noqa: F401 - re-exported: the candidates are part of this module's API
    find_limbs,
    mirror_permutation,
    lateral_speed,
    mirror_clouds,
    _frames,
    body_height,
    mirror_features,
    Candidate,
    clip_candidates,
    MIN_SPACING_S,
    CONTEXT_S,
    MIRROR_MAX_SIDEWAYS,
    SPEED_FEATURE_S,
    UNKNOWN,
    reviewed,
    kind_reliability,
    passed_over,
    _gap_to,
)

NOT_KEY = ""             # the vote of candidates the user passed over

# typing (times in seconds)
FEATURE_WEIGHT = 4.0     # pose features against the posture distance, each over its median
VOTE_WIDTH = 0.25        # width of the vote's kernel, in type separations
UNKNOWN_AT = 0.55        # unknown beyond this share of the way from every labelled pose to its nearest other type
WELL_KNOWN = 20          # examples (with mirror images) after which a type's spread is taken as it is
NEGATIVE_VOTE = 0.1      # a passed-over candidate's vote against a labelled key pose's
# memory
BLOCK_ELEMENTS = 1_000_000   # distance-matrix entries per block (candidates x examples)
MAX_GROUPED = 2000       # unknown suggestions clustered directly; the rest join their nearest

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
                      negatives: bool = True, weigh_kinds: bool = True,
                      type_spacing_share: float = TYPE_SPACING_SHARE) -> SuggestionResult:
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
    extreme fell on marked key poses more often wins (``kind_reliability``).
    Of two suggestions of one type closer than ``type_spacing_share`` of the
    time between two marks of that type the stiller is kept (see
    suggest_spacing.py; 0: off)."""
    # Over 80 lines: the stages share the per-clip arrays (signals, clouds, features) built once here;
    # each stage is one vectorised pass, split further it would pass a dozen arrays around.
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
    lab_clouds = (np.concatenate([clouds_of(kp.clip, [kp.row]) for kp in kps]) if kps
                  else np.zeros((0, n_joints * len(CONTEXT_S), 3)))
    lab_feats = (np.stack([analyse(kp.clip)[3][kp.row] for kp in kps]) if kps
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
        sideways = np.array([lateral_speed(db.positions(kp.clip), [kp.row], db.clips[kp.clip].fps, perm,
                                           db.root, up)[0] for kp in kps])
        keep = np.flatnonzero(~np.isin(lab_types.astype(str), sorted(chiral)) & (sideways < MIRROR_MAX_SIDEWAYS))
        ex_clouds.append(m_clouds[keep])
        ex_feats.append(m_feats[keep])
        ex_types.append(lab_types[keep])
        ex_source.append(keep)
    n_negative = 0
    if negatives and len(kps):
        for c in sorted({kp.clip for kp in kps}):
            marked = np.array(sorted(kp.row for kp in kps if kp.clip == c), dtype=np.int64)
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
        marked = np.array(sorted(kp.row for kp in kps if kp.clip == c), dtype=np.int64)
        per_clip.append((kinds, *reviewed(rows, marked, db.clips[c].fps)))
    reliability = kind_reliability(per_clip, canonical) if weigh_kinds else {}

    # every clip's candidates, one per row with every kind that produced it
    per_clip = []
    for c in clips:
        fps = db.clips[c].fps
        rows, kinds, strength, feats = analyse(c)
        if skip_marked and len(rows):
            marked = np.array(sorted(kp.row for kp in kps if kp.clip == c), dtype=np.int64)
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
    if type_spacing_share > 0 and results:
        fps_of = lambda c: db.clips[c].fps  # noqa: E731
        clip_of, row_of = np.array([s.clip for s in results]), np.array([s.frame for s in results])
        motion = np.zeros(len(results))
        for c in np.unique(clip_of):
            motion[clip_of == c] = body_motion(db.positions(c), fps_of(c), db.joint_weights, db.root,
                                               row_of[clip_of == c])
        kept = suppress_per_type(clip_of, row_of, [s.type for s in results], -motion, type_spacing(kps, fps_of),
                                 fps_of, type_spacing_share)
        results, chosen = [results[n] for n in kept], [chosen[n] for n in kept]
    unknown = np.array([n for n, s in enumerate(results) if s.type == UNKNOWN], dtype=np.int64)
    new_types = (_group_unknown(results, unknown, gather(np.asarray(chosen, dtype=np.int64)[unknown]), metric,
                                separation * unknown_at) if len(unknown) >= 2 else [])
    return SuggestionResult(results, new_types, separation,
                            {"labelled": len(kps), "clips": len(clips), "suggestions": len(results),
                             "unknown": sum(s.type == UNKNOWN for s in results), "passed_over": n_negative,
                             "separation": separation, "effectors": [names[j] for j in limbs.effectors],
                             "feet": [names[j] for j in limbs.feet]})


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


# scoring and output live in suggest_output.py; part of this module's API
from .suggest_output import keypose_json, map_positions, score_suggestions  # noqa: E402,F401
