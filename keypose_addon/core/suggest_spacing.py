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


def body_motion(positions, fps, weights, root) -> np.ndarray:
    """Per frame how much the body moves about its pelvis: the weighted mean
    joint speed relative to ``root`` (positions smoothed like the
    candidates' signals), per second."""
    p = ndimage.gaussian_filter1d(np.asarray(positions, dtype=np.float64), SMOOTH_S * fps, axis=0, mode="nearest")
    rel = p - p[:, root:root + 1]
    speed = np.linalg.norm(np.gradient(rel, axis=0), axis=2) * fps if len(p) > 1 else np.zeros(p.shape[:2])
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
