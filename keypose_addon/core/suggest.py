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

A type wins only for a candidate that travels like one of its examples:
the pelvis's forward and sideways speed in the body's own frame, over two
seconds (a gait keeps it, a strike's step cancels out), within a quarter
of a body height per second.  A step forward and a diagonal step to the
left look alike frozen and over a short window; the way they go does not.
A vote won by a type that travels otherwise goes to the best-voted type
that travels alike, or else the candidate is unknown.

The confidence is the winning share of the vote times the closeness of the
nearest example of that type.  A candidate farther from every labelled
pose than about half the way from that pose's type to its nearest other
type is ``"unknown"``; unknown candidates that resemble each other and
travel alike are grouped (average linkage on the square root of the
dissimilarity) and offered as possible new types.

Of the candidates closer together than the minimum spacing one is kept: the
best scored (vote, closeness, and how often its kind of extreme fell on a
marked key pose); of the suggestions of one type closer than a share of how
far apart the user marks that type, the stillest; and of those in one hold
(the body never leaving the pose between them), the stillest, or none
beside a marked key pose of that type (suggest_spacing.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from .suggest_vote import (  # noqa: F401 - re-exported: the typing is part of this module's API
    NOT_KEY,
    FEATURE_WEIGHT,
    VOTE_WIDTH,
    WELL_KNOWN,
    NEGATIVE_VOTE,
    TRAVEL_MARGIN,
    TRAVEL_COLUMNS,
    Dissimilarity,
    chiral_types,
    type_separation,
    _pose_part,
    _sq_distances,
    _travel_part,
    _travel_unlike,
    _type_candidates,
)
from .suggest_spacing import (HOLD_SHARE, TYPE_SPACING_SHARE, body_motion, hold_excursion, suppress_holds,
                              suppress_per_type, type_spacing)
from .suggest_candidates import (  # noqa: F401 - re-exported: the candidates are part of this module's API
    find_limbs,
    mirror_permutation,
    lateral_speed,
    body_travel,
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


# typing (times in seconds; the vote's own settings are in suggest_vote.py)
UNKNOWN_AT = 0.55        # unknown beyond this share of the way from every labelled pose to its nearest other type
TRAVEL_SPAN_S = 2.0      # travel averaged over this long: a gait keeps it, a strike's step cancels out
# memory
BLOCK_ELEMENTS = 1_000_000   # distance-matrix entries per block (candidates x examples)
LONE_UNKNOWN = 2.0       # see suggest_key_poses: a lone, standing unknown this near a labelled type is an in-between
NOVEL_SHARE = 0.5        # unknown poses this share of their distance from the labelled ones apart: one new type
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


def suggest_key_poses(db, *, clips=None, labelled=None, k: int = 5, min_spacing: float = MIN_SPACING_S,
                      unknown_at: float = UNKNOWN_AT, skip_marked: bool = True, mirror: bool = True,
                      negatives: bool = True, weigh_kinds: bool = True,
                      type_spacing_share: float = TYPE_SPACING_SHARE,
                      hold_share: float = HOLD_SHARE, lone_unknown: float = LONE_UNKNOWN) -> SuggestionResult:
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
    suggest_spacing.py; 0: off).  Of two suggestions of one type in one hold
    (no frame between them farther from both than ``hold_share`` of the
    typical posture distance between key poses) the stiller is kept, and none
    in the hold of a marked key pose of that type (0: off).  An unknown
    suggestion in no possible new type, of a body standing in place, within
    ``lone_unknown`` times its nearest labelled type's separation from the
    other types, is an in-between of moves already labelled (a wind-up, a
    recovery) and is not offered (0: off)."""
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
    perm = mirror_permutation(db.skeleton)

    def analyse(c):
        if c not in cache:
            rows, kinds, strength, feats = clip_candidates(db.positions(c), db.clips[c].fps, limbs,
                                                           db.joint_weights, db.root, names, up=up,
                                                           min_spacing=min_spacing, height=height)
            travel = body_travel(db.positions(c), db.clips[c].fps, perm, db.root, up, TRAVEL_SPAN_S)
            cache[c] = rows, kinds, strength, np.concatenate([feats, travel], axis=1)
        return cache[c]

    def clouds_of(c, rows):
        return context_clouds(db.positions(c), rows, db.clips[c].fps)

    w = _context_weights(db.joint_weights)
    lab_clouds = (np.concatenate([clouds_of(kp.clip, [kp.row]) for kp in kps]) if kps
                  else np.zeros((0, n_joints * len(CONTEXT_S), 3)))
    lab_feats = (np.stack([analyse(kp.clip)[3][kp.row] for kp in kps]) if kps
                 else np.zeros((0, 3 * len(limbs.effectors) + TRAVEL_COLUMNS)))
    lab_types = np.array([kp.type for kp in kps], dtype=object)
    metric = Dissimilarity(w, up, lab_clouds, lab_feats)
    separation, type_radius = type_separation(metric(lab_clouds, lab_feats, lab_clouds, lab_feats), lab_types)

    # examples: the labelled key poses, their mirror images, the passed-over candidates
    ex_clouds, ex_feats, ex_types, ex_source = [lab_clouds], [lab_feats], [lab_types], [np.arange(len(kps))]
    if mirror and len(kps):
        m_clouds = mirror_clouds(lab_clouds, perm, n_joints, up)
        # the mirror image travels the same way ahead, the other way sideways
        m_feats = np.concatenate([mirror_features(_pose_part(lab_feats), limbs, perm),
                                  _travel_part(lab_feats) * [1.0, -1.0]], axis=1)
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
    def type_block(lo, hi):
        clouds, feats = gather(np.arange(lo, hi))
        return _type_candidates(metric(clouds, feats, examples[0], examples[1]), examples[2], examples[3], k,
                                separation, type_radius, unknown_at,
                                _travel_unlike(_travel_part(feats), _travel_part(examples[1])))

    typed = _blockwise(type_block, len(cand_row), examples[0].shape[0])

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
    if (type_spacing_share > 0 or hold_share > 0) and results:
        # one suggestion of a type where the user would mark one: the stillest
        fps_of = lambda c: db.clips[c].fps  # noqa: E731
        clip_of, row_of = np.array([s.clip for s in results]), np.array([s.frame for s in results])
        types_of, spacing = [s.type for s in results], type_spacing(kps, fps_of)
        motion = np.zeros(len(results))
        for c in np.unique(clip_of):
            motion[clip_of == c] = body_motion(db.positions(c), fps_of(c), db.joint_weights, db.root,
                                               row_of[clip_of == c])
        kept = np.arange(len(results))
        if type_spacing_share > 0:
            kept = suppress_per_type(clip_of, row_of, types_of, -motion, spacing, fps_of, type_spacing_share)
        if hold_share > 0:
            def excursion(c, a, b):
                return hold_excursion(db.positions(c), a, b, db.joint_weights, up)

            kept = kept[suppress_holds(clip_of[kept], row_of[kept], [types_of[n] for n in kept], -motion[kept],
                                       spacing, fps_of, excursion, hold_share * metric.posture_scale,
                                       marked=[(kp.clip, kp.row, kp.type) for kp in kps])]
        results, chosen = [results[n] for n in kept], [chosen[n] for n in kept]
    unknown = np.array([n for n, s in enumerate(results) if s.type == UNKNOWN], dtype=np.int64)
    new_types = (_group_unknown(results, unknown, gather(np.asarray(chosen, dtype=np.int64)[unknown]), metric,
                                separation * unknown_at) if len(unknown) >= 2 else [])
    if lone_unknown > 0:
        def in_between(r):
            """Unknown, in no possible new type, near its nearest labelled type, standing in place."""
            if r.type != UNKNOWN or r.group >= 0 or r.nearest < 0:
                return False
            if r.distance >= lone_unknown * type_radius.get(db.key_poses[r.nearest].type, separation):
                return False
            travel = _travel_part(analyse(r.clip)[3][[r.frame]])
            return not bool(_travel_unlike(travel, np.zeros_like(travel))[0, 0])

        keep = [n for n, r in enumerate(results) if not in_between(r)]
        at = {n: i for i, n in enumerate(keep)}
        results = [results[n] for n in keep]
        new_types = [NewType([at[m] for m in g.members], at[g.representative]) for g in new_types]
    return SuggestionResult(results, new_types, separation,
                            {"labelled": len(kps), "clips": len(clips), "suggestions": len(results),
                             "unknown": sum(s.type == UNKNOWN for s in results), "passed_over": n_negative,
                             "separation": separation, "effectors": [names[j] for j in limbs.effectors],
                             "feet": [names[j] for j in limbs.feet]})


def _blockwise(fn, n, width, budget=None):
    """``fn(lo, hi)`` (a dict of arrays over rows lo..hi) over blocks of rows
    whose (rows x ``width``) matrices stay within ``budget`` elements,
    concatenated: one long take must not need one huge distance matrix."""
    step = max(1, int((BLOCK_ELEMENTS if budget is None else budget) // max(width, 1)))
    parts = [fn(lo, min(lo + step, n)) for lo in range(0, n, step)]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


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
    novelty = np.array([results[i].distance for i in idx], dtype=np.float64)

    def apart(a, b):
        d = metric(clouds[a], feats[a], clouds[b], feats[b])
        # a move far from everything labelled varies in proportion (three kicks
        # differ more than three guards): two such poses are measured against
        # NOVEL_SHARE of the nearer one's distance from the labelled poses
        near = np.minimum(novelty[a][:, None], novelty[b][None, :])
        d = d / np.maximum(1.0, NOVEL_SHARE * near / cut)
        # poses that travel unlike each other are not one new type (a step
        # forward and a diagonal step); far beyond the cut so no average merges them
        return np.where(_travel_unlike(_travel_part(feats[a]), _travel_part(feats[b])), d + 1e3 * cut, d)

    d = apart(sample, sample)
    d = 0.5 * (d + d.T)
    np.fill_diagonal(d, 0.0)
    root = np.sqrt(np.maximum(d, 0.0))
    labels = np.zeros(len(idx), np.int64)
    labels[sample] = fcluster(linkage(squareform(root, checks=False), method="average"), np.sqrt(cut),
                              criterion="distance")
    rest = np.setdiff1d(np.arange(len(idx)), sample)
    if len(rest):
        near = _blockwise(lambda lo, hi: _nearest(apart(rest[lo:hi], sample)), len(rest), len(sample))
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
