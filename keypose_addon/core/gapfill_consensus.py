"""The consensus fill of a gap of exact length (core/gapfill.py).

Between two given poses the ends say little about the middle: several
runs of the database leave the start and arrive on the target about as
well, and they disagree on what happens in between (when the foot lifts,
where the fist goes).  Playing only the best-scored one commits to one
guess; when it is wrong it is wrong twice (the real move missed, another
one added), and on the fight set that made the single played fill no
closer to the truth than the straight blend of the two poses.

The consensus fill averages the best ``count`` candidates, each already
corrected to leave the start pose and arrive on the target, weighted by
how well their ends fit the two poses (``fit_weights``), and keeps of
their common motion (the mean's departure from the straight blend) the
share the candidates agree on:

    share = |mean - straight|^2 / (|mean - straight|^2 + spread)

where ``spread`` is the candidates' (weighted) mean squared distance from
their mean (joint positions, every frame).  Walks, whose candidates step in
phase, keep most of their motion (share ~0.9); a strike the database has
no match for keeps little (share ~0.4) and tends to the straight blend.
The average is a weighted mean of unit quaternions on one hemisphere, per
joint and frame (the candidates are close to each other after the
correction), and of the translations; it still starts and ends on the two
poses, since every candidate does.
"""
from __future__ import annotations

import numpy as np

from .synthesis import _blend, _Frames

# candidates averaged by default (the benchmark's best on the fight set: 8 -> 7%, 32 -> 11% at 30 frames)
CONSENSUS = 32
# candidate weights: exp(-(fit - best fit) / (FIT_SCALE x median fit)); 0: all alike
# (fight set, 30 / 45 f gain: 0 -> 13 / 10%, 0.3 -> 14 / 11%, 0.1 -> 12.5 / 9%, 1.0 -> 13.5 / 10.6%)
FIT_SCALE = 0.3


def mean_quaternions(quats: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean of unit quaternions ``quats`` (m, ..., 4), each on the
    hemisphere of the first, normalised: the chordal mean, close to the
    rotation average when the rotations are close."""
    q = np.asarray(quats, dtype=np.float64)
    side = np.where(np.sum(q * q[:1], axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    acc = np.tensordot(np.asarray(weights, dtype=np.float64), q * side, axes=1)
    norm = np.linalg.norm(acc, axis=-1, keepdims=True)
    # opposite rotations cancelling exactly: keep the first candidate's
    return np.where(norm > 1e-9, acc / np.maximum(norm, 1e-12), q[0])


def mean_run(runs, weights=None) -> _Frames:
    """The weighted mean of runs of equal length (local rotations and
    translations, the root's world transform)."""
    m = len(runs)
    w = np.full(m, 1.0 / m) if weights is None else np.asarray(weights, dtype=np.float64) / np.sum(weights)

    def stack(name):
        return np.stack([getattr(r, name) for r in runs])

    return _Frames(mean_quaternions(stack("rot"), w), np.tensordot(w, stack("trans"), axes=1),
                   mean_quaternions(stack("root_rot"), w), np.tensordot(w, stack("root_pos"), axes=1))


def fit_weights(fits) -> np.ndarray:
    """Candidate weights (summing to 1) from how well their ends fit
    (``gapfill_shape.shape_fit``, lower is better): exp(-(fit - best) /
    (FIT_SCALE x the median fit)), relative, so the same in any units;
    uniform when FIT_SCALE is 0.  Unknown fits (inf) count as the worst."""
    f = np.asarray(fits, dtype=np.float64)
    finite = np.isfinite(f)
    if FIT_SCALE <= 0 or len(f) < 2 or not finite.any():
        return np.full(len(f), 1.0 / len(f))
    f = np.where(finite, f, f[finite].max())
    scale = FIT_SCALE * max(float(np.median(f)), 1e-12)
    w = np.exp(-(f - f.min()) / scale)
    return w / w.sum()


def agreement(clouds: np.ndarray, straight: np.ndarray, weights=None) -> tuple[float, float, float]:
    """How much the candidates agree on the motion they add to the straight
    blend.  ``clouds`` (m, n, J, 3): the candidates' joint positions;
    ``straight`` (n, J, 3): the straight blend's.  Returns (share, signal,
    spread): the mean's squared departure from the straight blend and the
    candidates' squared distance from their mean, both in m^2 per joint and
    frame."""
    c = np.asarray(clouds, dtype=np.float64)
    w = np.full(len(c), 1.0 / len(c)) if weights is None else np.asarray(weights, dtype=np.float64) / np.sum(weights)
    mean = np.tensordot(w, c, axes=1)
    signal = float(np.mean(np.sum((mean - straight) ** 2, axis=-1)))
    spread = float(np.tensordot(w, np.mean(np.sum((c - mean[None]) ** 2, axis=-1), axis=(1, 2)), axes=1))
    total = signal + spread
    # one candidate, or all alike: nothing to disagree on
    return (signal / total if total > 0.0 else 1.0), signal, spread


def consensus(runs, clouds, straight_run: _Frames, straight_cloud, fits=None) -> tuple[_Frames, dict]:
    """The consensus of candidate runs (module docstring): their mean, mixed
    with the straight blend by their agreement.  ``clouds``: the runs' joint
    positions; ``straight_run``/``straight_cloud``: the straight blend of the
    two poses.  Returns (run, facts for the report)."""
    w = None if fits is None else fit_weights(fits)
    share, signal, spread = agreement(clouds, straight_cloud, w)
    mean = mean_run(runs, w)
    run = _blend(straight_run, mean, np.full(len(mean), 1.0 - share))    # alpha weighs the straight blend
    return run, {"candidates": len(runs), "share": share, "signal_m2": signal, "spread_m2": spread}
