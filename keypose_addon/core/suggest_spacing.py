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
BLOCK_ELEMENTS = 1_000_000   # window entries smoothed at once (rows x frames x joints x 3)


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
    smoothed (as far as the Gaussian reaches), in blocks of rows, so a long
    take costs what its suggestions cost."""
    p = np.asarray(positions)
    rows = np.asarray(rows, dtype=np.int64)
    sigma = SMOOTH_S * fps
    half = int(np.ceil(4.0 * sigma)) + 2                     # scipy truncates the Gaussian at 4 sigma
    offsets = np.arange(-half, half + 1)
    w = np.asarray(weights, dtype=np.float64)
    step = max(1, BLOCK_ELEMENTS // (len(offsets) * max(p.shape[1], 1) * 3))
    out = np.zeros(len(rows))
    for lo in range(0, len(rows), step):
        r = rows[lo:lo + step]
        idx = np.clip(r[:, None] + offsets[None, :], 0, len(p) - 1)    # the clip's ends repeat ("nearest")
        window = p[idx].astype(np.float64)
        smooth = ndimage.gaussian_filter1d(window - window[:, :, root:root + 1], sigma, axis=1, mode="nearest")
        # central difference at the row itself, one-sided at the clip's ends (as np.gradient)
        ahead = np.where(r + 1 < len(p), half + 1, half)
        behind = np.where(r > 0, half - 1, half)
        n = np.arange(len(r))
        gap = np.maximum(ahead - behind, 1)[:, None, None]
        speed = np.linalg.norm((smooth[n, ahead] - smooth[n, behind]) / gap, axis=2) * fps
        out[lo:lo + step] = speed @ w / max(float(w.sum()), 1e-12)
    return out


def suppress_per_type(clips, rows, types, stillness, spacing, fps_of, share=TYPE_SPACING_SHARE):
    """Indices of the suggestions to keep (``clips``, ``rows``, ``types``:
    one entry each) so that no two kept suggestions of one type in one clip
    are closer than ``share`` of that type's ``spacing`` (seconds; types
    without one are all kept), the stiller (higher ``stillness``) first."""
    clips = np.asarray(clips, dtype=np.int64)
    rows = np.asarray(rows, dtype=np.int64)
    types = np.asarray(types, dtype=object)
    stillness = np.asarray(stillness, dtype=np.float64)
    keep = np.ones(len(rows), bool)
    groups = {}
    for n, key in enumerate(zip(clips.tolist(), types.tolist())):
        groups.setdefault(key, []).append(n)
    for (c, t), members in groups.items():
        reach = share * spacing.get(t, 0.0) * fps_of(int(c))
        if reach <= 0 or len(members) < 2:
            continue
        members = np.asarray(members)[np.argsort(-stillness[members], kind="stable")]
        alive = np.ones(len(members), bool)
        for i in range(len(members)):        # one pass per kept suggestion of this type in this clip
            if alive[i]:
                alive[i + 1:] &= np.abs(rows[members[i + 1:]] - rows[members[i]]) >= reach
        keep[members[~alive]] = False
    return np.flatnonzero(keep)
