"""How a gap fill will look once its ends are corrected (core/gapfill.py).

A fill plays rows of the database and offsets them so they leave the start
pose and arrive on the target; the offsets are spread linearly over the gap.
So the fill is the straight blend of the two poses plus the played rows'
own detail around their straight line, and a candidate is good when:

* its entry window looks like the frames before the start (the windowed
  distance: posture and velocity, aligned on the floor);
* its exit row looks like the target (``exit_own``: the posture alone, in
  its own floor alignment);
* its exit row stands where the target stands, in the entry's alignment
  (``exit_same``: root travel and facing over the gap included);
* it moves no more than it needs to (``detail``: the mean deviation of the
  played rows from their own straight line; what the ends do not say about
  the middle is a guess, and a quiet guess costs least when it is wrong).

All terms are in m^2 per weighted point (the unit of the graph threshold).
``contiguous_candidates`` scores every run of exactly N + 1 rows of every
clip this way (no transition), blockwise with matrix-free array arithmetic;
``shape_terms`` scores any played candidate (a graph walk) the same way.
"""
from __future__ import annotations

import numpy as np

from .alignment import apply_floor_transform, posture_distance
from .synthesis import _Placement, blend_weights

# weights of the exit terms and of the detail against the entry's windowed distance
EXIT_OWN = 3.0
EXIT_SAME = 0.3
DETAIL = 1.0
# entries scored per array operation (memory: entries x window x joints x 3 floats)
ROWS_PER_BLOCK = 4096


def shape_terms(placed, target, weights, up: int, *, same: bool = True):
    """Per candidate, the exit and detail terms of its score.  ``placed``
    (m, n + 1, J, 3): the entry row then the played rows, already placed by
    the entry's alignment; ``target`` (J, 3) the pose to reach; ``same``:
    False when the target is reached wherever the motion arrives (no
    placement term).  Returns (exit_own, exit_same, detail), each (m,)."""
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum()
    last = placed[:, -1]
    own = posture_distance(target[None], last, w, up=up)[0] / total
    diff = target[None] - last
    same_v = np.sum(np.sum(diff * diff, axis=-1) * w, axis=-1) / total if same else np.zeros(len(placed))
    t = np.linspace(0.0, 1.0, placed.shape[1])[None, :, None, None]
    line = placed[:, :1] + (placed[:, -1:] - placed[:, :1]) * t
    dev = placed - line
    detail = np.mean(np.sum(np.sum(dev * dev, axis=-1) * w, axis=-1), axis=-1) / total
    return own, same_v, detail


def shape_fit(entry_cost, own, same_v):
    """How well a candidate's ends fit the two poses: its score without the
    detail (0 for a run of a take that holds the gap itself)."""
    return np.asarray(entry_cost) + EXIT_OWN * own + EXIT_SAME * same_v


def shape_score(fit, detail):
    """The score the candidates are ranked by (lower is better), from their
    ``shape_fit`` and detail."""
    return fit + DETAIL * detail


def walk_scores(db, context, target, placed, *, same: bool = True):
    """``shape_score`` and ``shape_fit`` of played candidates: ``placed``
    (m, k + n, J, 3) is the entry window (its last row the entry row) then
    the n played rows, placed on the floor as they will play; ``context``
    (k, J, 3) the frames before the start, ``target`` (J, 3)."""
    k = len(context)
    w = np.asarray(db.joint_weights, dtype=np.float64)
    placed = np.asarray(placed, dtype=np.float64)
    diff = placed[:, :k] - np.asarray(context, dtype=np.float64)[None]
    ent = np.sum(np.sum(diff * diff, axis=-1) * w, axis=(-1, -2)) / (k * w.sum())
    own, same_v, detail = shape_terms(placed[:, k - 1:], target, w, db.up, same=same)
    fit = shape_fit(ent, own, same_v)
    return shape_score(fit, detail), fit


def _run_detail(p, w, rows: int) -> np.ndarray:
    """``detail`` of every run of rows e..e+rows of one clip's positions ``p``
    (F, J, 3), for every e (F - rows values): running sums, no window copies.
    The deviation from the straight line is the same wherever the run is
    placed on the floor, so the clip's own positions are used."""
    p = p - p.mean(axis=(0, 1))            # smaller sums: the detail does not depend on a translation
    n = int(rows)
    m = len(p) - n
    f = np.arange(len(p), dtype=np.float64)
    sq = np.concatenate([[0.0], np.cumsum(np.sum(p * p, axis=-1) @ w)])
    s1 = np.concatenate([np.zeros((1,) + p.shape[1:]), np.cumsum(p, axis=0)])
    s2 = np.concatenate([np.zeros((1,) + p.shape[1:]), np.cumsum(f[:, None, None] * p, axis=0)])
    e = np.arange(m)
    q0, d = p[e], p[e + n] - p[e]
    S0 = sq[e + n + 1] - sq[e]
    S1 = s1[e + n + 1] - s1[e]
    S2 = s2[e + n + 1] - s2[e] - e[:, None, None] * S1                   # sum of i q_i, i = 0..n

    def dot(a, b):
        return np.sum(a * b, axis=-1) @ w

    from0 = S0 - 2.0 * dot(S1, q0) + (n + 1) * dot(q0, q0)               # sum |q_i - q_0|^2
    along = (dot(S2, d) - dot(q0, d) * n * (n + 1) / 2.0) / n            # sum t_i <q_i - q_0, d>
    ends = dot(d, d) * (n + 1) * (2 * n + 1) / (6.0 * n)                 # sum t_i^2 |d|^2
    return np.maximum(from0 - 2.0 * along + ends, 0.0) / ((n + 1) * w.sum())


def contiguous_candidates(db, context, target, rows: int, keep: int, *, same: bool = True):
    """The ``keep`` best runs of ``rows`` rows (the played rows after an entry
    row) of any clip, scored by ``shape_score``.  ``context`` (k, J, 3): the
    frames before the start, compared with the window ending at each entry
    row; ``target`` (J, 3).  Returns a list of (score, fit, clip, entry row,
    entry cost, theta, x0, z0), best first (``shape_fit``: the score without
    the detail); (theta, x0, z0) places the clip's rows onto the context
    (``alignment.apply_floor_transform``)."""
    k = len(context)
    w = np.asarray(db.joint_weights, dtype=np.float64)
    wk = np.tile(w, k)
    query = np.asarray(context, dtype=np.float64).reshape(1, -1, 3)
    back = np.arange(-k + 1, 1)
    total = w.sum()
    found = []
    for c in range(len(db.clips)):
        p = db.positions(c)
        if len(p) - rows < k:
            continue
        detail = _run_detail(p, w, rows)
        entries = np.arange(k - 1, len(p) - rows)
        for b0 in range(0, len(entries), ROWS_PER_BLOCK):
            e = entries[b0:b0 + ROWS_PER_BLOCK]
            d, th, x0, z0 = posture_distance(query, p[e[:, None] + back[None]].reshape(len(e), -1, 3), wk, up=db.up)
            ent = d / wk.sum()
            last = p[e + rows]
            own = posture_distance(target[None], last, w, up=db.up)[0] / total
            if same:
                diff = target[None] - apply_floor_transform(last, th[:, None], x0[:, None], z0[:, None], up=db.up)
                same_v = np.sum(np.sum(diff * diff, axis=-1) * w, axis=-1) / total
            else:
                same_v = np.zeros(len(e))
            fit = shape_fit(ent, own, same_v)
            score = shape_score(fit, detail[e])
            best = np.argsort(score, kind="stable")[:keep]
            found += [(float(score[i]), float(fit[i]), c, int(e[i]), float(ent[i]), float(th[i]), float(x0[i]),
                       float(z0[i])) for i in best]
    found.sort(key=lambda f: f[0])
    return found[:keep]


def played_positions(db, window: int, segments, place) -> np.ndarray:
    """World joint positions of the rows a list of graph segments plays from
    ``place`` (transitions: the two placed clips' positions blended with the
    transition weights), without solving the blended rotations: what
    ``shape_terms`` needs to score a walk."""
    alpha = blend_weights(int(window), int(window))[:, None, None]
    parts = []
    for sg in segments:
        out = db.positions(sg.clip)[sg.start:sg.end] @ place.m.T + place.t
        if sg.kind != "clip":
            place = place.compose(_Placement.from_align(db.up, *sg.align))
            inc = db.positions(sg.to_clip)[sg.to_start:sg.to_end] @ place.m.T + place.t
            out = alpha * out + (1.0 - alpha) * inc
        parts.append(out)
    return np.concatenate(parts)
