"""Which key-pose types lie inside spans of frames.

A search that avoids unrequested types, and the automatic threshold that
scores how well a graph serves it, ask the same question millions of times:
"which types have a key pose in rows ``start .. end-1`` of clip ``c``?"
(a clip edge, a transition's blend window, the frames between two key
poses).  ``TypeSpans`` answers it for arrays of spans at once: the key poses
sorted by their place in the concatenated frames, a running count per type
over them, and two binary searches per span.  Memory is types x key poses,
whatever the length of the capture.
"""
from __future__ import annotations

import numpy as np


class TypeSpans:
    """``within(clip, start, end)``: bit mask (bit ``n`` = ``types[n]``) of
    the types with a key pose in rows ``start .. end-1`` of ``clip`` (arrays,
    one entry per span; rows are clipped to the clip).  ``kp_clip``,
    ``kp_row``, ``kp_type`` (index into ``types``): the key poses' own, in
    the database's order."""

    def __init__(self, db, types=None):
        self.types = sorted({kp.type for kp in db.key_poses}) if types is None else list(types)
        index = {t: n for n, t in enumerate(self.types)}
        self.bits = np.left_shift(np.int64(1), np.arange(len(self.types), dtype=np.int64))
        self.kp_clip = np.array([kp.clip for kp in db.key_poses], dtype=np.int64)
        self.kp_row = np.array([kp.row for kp in db.key_poses], dtype=np.int64)
        self.kp_type = np.array([index[kp.type] for kp in db.key_poses], dtype=np.int64)
        self._offsets = db.clip_offsets
        self._lengths = np.diff(self._offsets)
        place = self._offsets[self.kp_clip] + self.kp_row
        order = np.argsort(place, kind="stable")
        self._place = place[order]
        count = np.zeros((len(self.types), len(order) + 1), dtype=np.int32)
        if len(order):
            np.cumsum(self.kp_type[order][None, :] == np.arange(len(self.types))[:, None], axis=1,
                      out=count[:, 1:])
        self._count = count

    def within(self, clip, start, end, block: int = 1 << 20) -> np.ndarray:
        clip = np.asarray(clip, dtype=np.int64)
        out = np.zeros(clip.shape, dtype=np.int64)
        if not len(self.types) or clip.size == 0:
            return out
        start, end = np.broadcast_to(start, clip.shape), np.broadcast_to(end, clip.shape)
        for lo in range(0, clip.size, block):          # types x block flags at a time
            c = clip.ravel()[lo:lo + block]
            n = self._lengths[c]
            base = self._offsets[c]
            a = np.searchsorted(self._place, base + np.clip(np.ravel(start)[lo:lo + block], 0, n))
            b = np.searchsorted(self._place, base + np.clip(np.ravel(end)[lo:lo + block], 0, n))
            present = self._count[:, b] > self._count[:, a]
            out.ravel()[lo:lo + block] = self.bits @ present      # distinct bits: their sum is their OR
        return out
