"""The typing of suggested key poses: how unlike two candidate poses are
(the paper's posture distance over a short window plus pose features), how
far apart the labelled types lie, and the k-nearest vote that gives a
candidate its type, its confidence or "unknown".  Used by suggest.py."""
from __future__ import annotations

import numpy as np

from .alignment import pairwise_posture_distance
from .suggest_candidates import UNKNOWN

NOT_KEY = ""             # the vote of candidates the user passed over
FEATURE_WEIGHT = 4.0     # pose features against the posture distance, each over its median
VOTE_WIDTH = 0.25        # width of the vote's kernel, in type separations
WELL_KNOWN = 20          # examples (with mirror images) after which a type's spread is taken as it is
TRAVEL_MARGIN = 0.25     # body heights per second: travel unlike every example of a type by more is not that type
NEGATIVE_VOTE = 0.1      # a passed-over candidate's vote against a labelled key pose's


# The features of a frame: the pose features of clip_signals, then the
# travel (forward, sideways) that types a step by its direction.
TRAVEL_COLUMNS = 2


def _pose_part(features):
    return features[:, :-TRAVEL_COLUMNS]


def _travel_part(features):
    return features[:, -TRAVEL_COLUMNS:]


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
    a crouch is still a punch).  The travel columns of the features are not
    part of it: travel is a check of the vote (``_type_candidates``), not a
    distance, so a fast and a slow walk forward stay alike."""

    def __init__(self, weights, up, clouds=None, features=None):
        self.w = np.asarray(weights, dtype=np.float64)
        if features is not None:
            features = _pose_part(features)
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
                + FEATURE_WEIGHT * _sq_distances(_pose_part(feats_a), _pose_part(feats_b)) / self.feature_scale)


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


def _travel_unlike(a, b):
    """(len(a), len(b)) True where travel ``a`` and ``b`` (forward, sideways)
    differ by more than ``TRAVEL_MARGIN``."""
    return _sq_distances(a, b) > TRAVEL_MARGIN ** 2


def _type_candidates(d, ex_types, ex_source, k, separation, type_radius, unknown_at, unlike=None):
    """k-nearest vote of the examples (columns of ``d``) for each candidate
    (rows), each neighbour weighted by ``exp(-d / (VOTE_WIDTH * separation))``.
    ``unlike`` (as ``d``): the example travels unlike the candidate; a type
    none of whose examples travels like the candidate cannot win its vote
    (a step forward is not a step to the side, however alike the poses)."""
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
    moving_apart = np.zeros(n, dtype=bool)
    if unlike is not None:
        # per type: does any of its examples travel like the candidate (the
        # "not a key pose" vote is never moved: a dropped candidate stays dropped)
        like = np.zeros((n, len(type_names)), dtype=bool)
        for t in range(len(type_names)):
            like[:, t] = ~np.all(unlike[:, code == t], axis=1)
        was_key = type_names[win] != NOT_KEY
        masked_tally = np.where(like & (type_names != NOT_KEY)[None, :], tally, 0.0)
        alt = np.argmax(masked_tally, axis=1)
        has_alt = masked_tally[np.arange(n), alt] > 0
        swap = was_key & ~like[np.arange(n), win]
        moving_apart = swap & ~has_alt
        win = np.where(swap & has_alt, alt, win)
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
    known = (np.min(np.where(is_key[None, :], d / radius[None, :], np.inf), axis=1) <= unknown_at) & ~moving_apart
    not_key = type_names[win] == NOT_KEY
    out["type"] = np.where(not_key, NOT_KEY, np.where(known, type_names[win], UNKNOWN))
    out["confidence"] = np.where(known & ~not_key, share * closeness, 0.0)
    out["distance"] = d_key
    out["nearest"] = ex_source[arg_key]
    # which of two close candidates to keep: the one nearer to labelled poses
    out["score"] = np.where(not_key, 0.0, share * np.exp(-d_key / separation))
    return out
