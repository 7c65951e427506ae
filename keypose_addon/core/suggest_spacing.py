"""Spacing of suggested key poses by type (see suggest.py): how far apart the
user marks key poses of one type, learned from the labelled clips, and the
non-maximum suppression that keeps one suggestion of a type where the user
would mark one, the stillest.

A hold in a long guard is often two or three shallow minima of speed: the
user marks one of them.  Of two suggestions of one type closer than a share
of that type's typical spacing the one where the body moves least is kept (a
key pose is where the motion pauses: the guard, the end of a reach, the top
of a kick).  Types marked in quick succession (a kick's chamber, top and
recoil) keep a short spacing; "unknown" suggestions, whose spacing nobody
has shown, are left as they are.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from .suggest_candidates import SMOOTH_S

TYPE_SPACING_SHARE = 0.2     # suppress within this share of the type's typical spacing


def type_spacing(key_poses, fps_of) -> dict:
    """For each labelled type marked at least twice in one clip, the typical
    time (seconds) between two consecutive marks of it in a clip: the median
    gap.  ``fps_of(clip)``: the clip's frame rate."""
    times = {}
    for kp in key_poses:
        times.setdefault((kp.type, kp.clip), []).append(kp.row / fps_of(kp.clip))
    gaps = {}
    for (kind, _), t in times.items():
        if len(t) >= 2:
            gaps.setdefault(kind, []).append(np.diff(np.sort(t)))
    return {kind: float(np.median(np.concatenate(g))) for kind, g in gaps.items()}


def body_motion(positions, fps, weights, root, rows) -> np.ndarray:
    """How much the body moves about its pelvis at each of ``rows``: the
    weighted mean joint speed relative to ``root``, per second, on positions
    smoothed like the candidates' signals.  Only a window around each row is
    smoothed (as far as the Gaussian reaches), so a long take costs what its
    suggestions cost."""
    p = np.asarray(positions)
    rows = np.asarray(rows, dtype=np.int64)
    sigma = SMOOTH_S * fps
    half = int(np.ceil(4.0 * sigma)) + 2                     # scipy truncates the Gaussian at 4 sigma
    offsets = np.arange(-half, half + 1)
    idx = np.clip(rows[:, None] + offsets[None, :], 0, len(p) - 1)      # the clip's ends repeat ("nearest")
    rel = p[idx].astype(np.float64) - p[idx][:, :, root:root + 1]
    smooth = ndimage.gaussian_filter1d(rel, sigma, axis=1, mode="nearest")
    # central difference at the row itself, one-sided at the clip's ends (as np.gradient)
    ahead = np.where(rows + 1 < len(p), half + 1, half)
    behind = np.where(rows > 0, half - 1, half)
    n = np.arange(len(rows))
    step = np.maximum(ahead - behind, 1)[:, None, None]
    speed = np.linalg.norm((smooth[n, ahead] - smooth[n, behind])[:, :, :] / step, axis=2) * fps
    w = np.asarray(weights, dtype=np.float64)
    return speed @ w / max(float(w.sum()), 1e-12)


def suppress_per_type(clips, rows, types, stillness, spacing, fps_of, share=TYPE_SPACING_SHARE):
    """Indices of the suggestions to keep (``clips``, ``rows``, ``types``:
    one entry each) so that no two kept suggestions of one type in one clip
    are closer than ``share`` of that type's ``spacing`` (seconds; types
    without one are all kept), the stiller (higher ``stillness``) first."""
    clips = np.asarray(clips, dtype=np.int64)
    rows = np.asarray(rows, dtype=np.int64)
    types = np.asarray(types, dtype=object)
    order = np.argsort(-np.asarray(stillness, dtype=np.float64), kind="stable")
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    reach = np.array([share * spacing.get(t, 0.0) * fps_of(int(c)) for t, c in zip(types, clips)])
    keep = np.ones(len(rows), bool)
    for n in order:                  # one pass per kept suggestion; suggestions, not frames
        if keep[n] and reach[n] > 0:
            keep &= ~((clips == clips[n]) & (types == types[n]) & (np.abs(rows - rows[n]) < reach[n])
                      & (rank > rank[n]))
    return np.flatnonzero(keep)
