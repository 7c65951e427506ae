"""Transition candidates: their order (best first, layout independent) and
the caps that keep the motion graph linear in the data.

``cap`` keeps, per run of source frames, at most one transition per
destination clip and a few in all, and a bounded number per ordered clip
pair; ``cap_clean_blends`` does the same over the candidates whose blend is
smooth (checked lazily, only for candidates the caps would keep).
"""
from __future__ import annotations

import time

import numpy as np

from .blend_check import BlendTables, transition_blend_steps
from .quality import source_jump_p99
from .windowed import window_alignment


def cap(ca, ti, cb, ts, *, segment, max_per_segment, max_per_pair, part=600):
    """Caps, for candidates sorted best first (returns a keep mask).

    The frames of each source clip are cut into segments of ``segment``
    windows.  Per segment, at most one transition goes to any one
    destination part (its best), and at most ``max_per_segment`` leave in
    total (the best ones, so several destinations are kept).  Per ordered
    pair of parts at most ``max_per_pair``.  A part is a run of ``part``
    frames of a clip (a whole clip when shorter): a single long take is
    several destinations, not one, so it gets transitions within itself as
    a library of short takes gets them between takes.  Transitions are thus
    at most ``max_per_segment * frames / segment``: linear in the data,
    whatever the threshold, and spread along every clip instead of piling
    up where the matches happen to be best.  Each rank only depends on
    better candidates, so capping the whole list then thresholding equals
    thresholding then capping (the automatic threshold relies on it)."""
    keep = np.zeros(len(ca), dtype=bool)
    keep[_Caps(ca, ti, cb, ts, segment=segment, max_per_segment=max_per_segment, max_per_pair=max_per_pair,
               part=part).first(np.arange(len(ca)))] = True
    return keep


def source_segments(ca, ti, segment):
    """The source segment of each candidate (clip ``ca``, row ``ti``): runs
    of ``segment`` rows, numbered across clips; the unit the caps and the
    bridges count candidates in."""
    segment = max(1, int(segment))
    return ca * (int(ti.max()) // segment + 1) + ti // segment if len(ca) else ca


class _Caps:
    """``cap``'s three passes on index subsets of one candidate list, and
    again after candidates are removed (``without``), touching only the
    source segments they were in.  The first two passes (one per
    destination part, ``max_per_segment`` in all) rank within a source
    segment only, so removing candidates changes their outcome in those
    segments alone; the third (``max_per_pair``) runs over the few
    survivors of the second (at most ``max_per_segment`` a segment).  The
    result is the same as capping the remaining list afresh; the keys are
    ``cap``'s groups (source segment, destination part, ordered pair of parts)."""

    def __init__(self, ca, ti, cb, ts, *, segment, max_per_segment, max_per_pair, part=600):
        self.limits = (1, int(max_per_segment), int(max_per_pair))
        self.survivors = np.zeros(0, dtype=np.int64)
        if len(ca) == 0:
            self.keys = (np.zeros(0, np.int64),) * 3
            return
        part = max(1, int(part))
        per_clip = int(max(ti.max(), ts.max())) // part + 1
        pa, pb = ca * per_clip + ti // part, cb * per_clip + ts // part
        n_parts = int(max(pa.max(), pb.max())) + 1
        seg = source_segments(ca, ti, segment)
        keys = (seg * n_parts + pb, seg, pa * n_parts + pb)
        self.n_segments = int(seg.max()) + 1
        del pa, pb, seg
        # held for the whole blend check: 32-bit where every key fits (the
        # hour set: 8 M candidates, 96 MB less); only compared and indexed with
        self.keys = tuple(key.astype(np.int32) if int(key.max()) < 2 ** 31 and int(key.min()) >= -2 ** 31 else key
                          for key in keys)
        del keys

    def first(self, idx):
        """The indices ``idx`` (priority order) that the caps keep."""
        idx = np.asarray(idx, dtype=np.int64)
        for key, limit in zip(self.keys[:2], self.limits[:2]):
            idx = idx[rank_below(key[idx], limit)]
        self.survivors = idx
        return self._pair_cap()

    def without(self, removed, remaining):
        """The caps over ``remaining`` (a mask) after the candidates
        ``removed`` left it (they are no longer in ``remaining``)."""
        seg = self.keys[1]
        touched = np.zeros(self.n_segments, dtype=bool)
        touched[seg[removed]] = True
        again = np.flatnonzero(remaining & touched[seg])
        for key, limit in zip(self.keys[:2], self.limits[:2]):
            again = again[rank_below(key[again], limit)]
        kept = self.survivors[~touched[seg[self.survivors]]]
        self.survivors = np.sort(np.concatenate([kept, again]))
        return self._pair_cap()

    def _pair_cap(self):
        idx = self.survivors
        return idx[rank_below(self.keys[2][idx], self.limits[2])]


def best_first(d, key):
    """Order by ``d`` (non-negative), ties by ``key`` (non-negative ints):
    the same order whatever the scan's block and thread layout.  The
    distances come from float32 tiles, so they are exact float32 values:
    their bit patterns order like the values, and with the key below them
    one integer sort does it."""
    d = np.asarray(d)
    d32 = d.astype(np.float32)
    if len(d) and key.max() < 2 ** 32 and np.array_equal(d32.astype(d.dtype), d) and d32.min() >= 0:
        combined = (d32.view(np.int32).astype(np.int64) << 32) | key.astype(np.int64)
        return np.argsort(combined)
    order = np.argsort(d)
    ds = d[order]
    tie = np.flatnonzero(ds[1:] == ds[:-1])
    if len(tie):
        run = np.zeros(len(d), dtype=bool)
        run[tie] = True
        run[tie + 1] = True
        idx = np.flatnonzero(run)
        sub = order[idx]
        order[idx] = sub[np.lexsort((key[sub], d[sub]))]
    return order


def cap_clean_blends(db, window, ca, ti, cb, ts, *, segment, max_per_segment,
                      max_per_pair, part=600, frame_weights=None, tolerance: float = 1e-6):
    """``cap`` over the candidates whose blend is clean (see
    ``build_motion_graph(check_blends=...)``), checking lazily.

    Only candidates the caps keep are blended: check those, drop the bad
    ones, cap again (a dropped one frees its place for the next best of its
    segment / clip pair), check the newly kept ones, until every kept
    candidate is checked.  The result equals capping the list of all clean
    candidates: removing a candidate the caps already rejected changes no
    one's fate (only worse ones of its key rank behind it, and they stay at
    or above the limit), so the unchecked rejected ones need no test.  The
    work stays about the size of the capped list, linear in the data.
    Returns ``(uncapped mask, clean mask (False = checked and dropped),
    number checked, alignment, checker)``: ``alignment`` (a ``CheckedAlignment``, read as (n, 4)) holds the exact
    float64 (distance, theta, x0, z0) of every checked candidate (NaN for
    the others), which the graph reuses for the kept ones; ``checker``: the
    ``BlendChecker`` (its ``seconds``: time spent aligning and blending), for
    candidates chosen later.  ``tolerance`` (m): a blend must stay that much under
    the bound, so rounding cannot put a kept transition a hair above it."""

    n = len(ca)
    clean = np.ones(n, dtype=bool)
    checked = np.zeros(n, dtype=bool)
    alignment = CheckedAlignment(n)
    caps = _Caps(ca, ti, cb, ts, segment=segment, max_per_segment=max_per_segment, max_per_pair=max_per_pair,
                 part=part)
    seg_key = caps.keys[1]
    blends = BlendChecker(db, window, frame_weights=frame_weights, tolerance=tolerance)

    def check(todo):
        clean[todo], alignment[todo] = blends(ca[todo], ti[todo], cb[todo], ts[todo])
        checked[todo] = True
        return todo[~clean[todo]]

    # re-capping after a check only redoes the segments that lost candidates (``_Caps.without``)
    kept = caps.first(np.arange(n))
    while True:
        todo = kept[~checked[kept]]
        if len(todo) == 0:
            break
        bad = check(todo)
        if len(bad):
            # a rejected one's place goes to the next best of its source
            # segment, which sits in the same fast motion: check the rest of
            # those segments now instead of one re-cap per replacement
            more = np.flatnonzero(~checked & np.isin(seg_key, seg_key[bad]))
            if len(more):
                bad = np.concatenate([bad, check(more)])
            kept = caps.without(bad, clean)
    uncapped = np.zeros(n, dtype=bool)
    uncapped[kept] = True
    return uncapped, clean, int(checked.sum()), alignment, blends


class CheckedAlignment:
    """The (n, 4) alignment of n candidates of which only the checked ones
    have one: reads give NaN rows for the others, as a full NaN array
    would, but only the checked rows are stored (the hour set: 130,000 of
    8 M candidates; the full array was 256 MB through the graph stage).
    ``a[idx]`` -> (len(idx), 4); ``a[idx] = rows``; ``unchecked()``: the
    mask of candidates without one."""

    def __init__(self, n):
        self.slot = np.full(n, -1, dtype=np.int32 if n < 2 ** 31 else np.int64)
        self._parts, self._rows = [], np.zeros((0, 4))

    def rows(self):
        if self._parts:
            self._rows = np.concatenate([self._rows] + self._parts)
            self._parts = []
        return self._rows

    def unchecked(self):
        """Where the row reads NaN (``np.isnan(a[:, 0])`` of the full array)."""
        mask = self.slot < 0
        have = np.flatnonzero(~mask)
        mask[have] = np.isnan(self.rows()[self.slot[have], 0])
        return mask

    def __getitem__(self, idx):
        slot = self.slot[idx]
        out = np.full(slot.shape + (4,), np.nan)
        have = slot >= 0
        out[have] = self.rows()[slot[have]]
        return out

    def __setitem__(self, idx, values):
        idx = np.asarray(idx)
        values = np.asarray(values, dtype=np.float64).reshape(-1, 4)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        slot = self.slot[idx]
        old = slot >= 0
        if old.any():
            self.rows()[slot[old]] = values[old]
        new = np.flatnonzero(~old)
        if len(new):
            base = len(self._rows) + sum(len(p) for p in self._parts)
            self.slot[idx[new]] = base + np.arange(len(new))
            self._parts.append(values[new].copy())


class BlendChecker:
    """Blends candidates exactly as ``synthesis.synthesize`` will and says
    which are clean: at no step of the blend does a joint move more than
    the source set's 99th percentile of per-frame displacement (less
    ``tolerance`` metres).  Calling it returns ``(clean, alignment)`` for
    the given candidates, ``alignment`` (n, 4) the exact float64 (distance,
    theta, x0, z0); ``seconds`` adds up the time spent."""

    def __init__(self, db, window, *, frame_weights=None, tolerance: float = 1e-6):
        self.db, self.window = db, int(window)
        self.frame_weights, self.tolerance = frame_weights, tolerance
        self.p99 = source_jump_p99(db)
        self.frames = np.concatenate([db.positions(c) for c in range(len(db.clips))], axis=0)
        self.starts = np.concatenate([[0], np.cumsum([c.n_frames for c in db.clips])])
        self.tables = None
        self.seconds = 0.0
        # candidates per block of __call__: a power of two, so every candidate
        # keeps its place in the BLAS kernels' row groups (the matrix-vector
        # products of window_alignment take rows by 4 here, the rows past the
        # last full group another path) and its bits are those of one call
        self.chunk = 4096

    def __call__(self, ca, ti, cb, ts):
        t0 = time.perf_counter()
        if self.tables is None:
            self.tables = BlendTables(self.db)
        n = len(ca)
        clean = np.zeros(n, dtype=bool)
        align = np.zeros((n, 4))
        # blockwise: the first call gets every candidate the caps keep (the
        # hour set: some 100,000), and the window clouds of all of them at
        # once (n x k*J x 3 float64, twice, and their products) were the
        # graph stage's peak memory; each candidate's arithmetic is its own
        for lo in range(0, n, self.chunk):
            sl = slice(lo, lo + self.chunk)
            a, i, b, s = ca[sl], ti[sl], cb[sl], ts[sl]
            dd, th, x0, z0 = window_alignment(self.frames, self.frames, self.starts[a] + i, self.starts[b] + s,
                                              self.db.joint_weights, self.window, up=self.db.up,
                                              frame_weights=self.frame_weights)
            steps, _ = transition_blend_steps(self.db, a, i, b, s, np.stack([th, x0, z0], axis=1), self.window,
                                              tables=self.tables)
            clean[sl] = (steps <= self.p99 - self.tolerance).all(axis=1)
            align[sl] = np.stack([dd, th, x0, z0], axis=1)
        self.seconds += time.perf_counter() - t0
        return clean, align


def rank_below(keys, limit):
    """For a sequence already in priority order, the mask of the items
    that are among the first ``limit`` of their key (rank among the items
    with the same key below ``limit``).  In the stably sorted keys an item
    ranks below ``limit`` exactly when the item ``limit`` places before it
    has another key (or there is none): one comparison of the sorted keys
    with themselves shifted, no ranks."""
    keys = np.asarray(keys)
    n, limit = len(keys), max(0, int(limit))
    if n == 0 or limit == 0:
        return np.zeros(n, dtype=bool)
    order = stable_order(keys)
    sk = keys[order]
    ok_sorted = np.ones(n, dtype=bool)
    np.not_equal(sk[limit:], sk[:-limit], out=ok_sorted[limit:])
    del sk
    ok = np.empty(n, dtype=bool)
    ok[order] = ok_sorted
    return ok


def stable_order(keys):
    """``np.argsort(keys, kind="stable")`` of integer keys, faster: keys
    spanning less than 2^16 values take numpy's linear-time radix sort of
    16-bit integers; wider keys that leave room for the index beside them in
    63 bits (any span below 2^32 for up to 2^31 keys) are packed with it
    into one plain sort (``_packed_order``; on 8 M keys spanning 2^28 about 7x
    faster than the comparison sort); the rest take numpy's stable sort."""
    keys = np.asarray(keys)
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = int(keys.min())
    span = int(keys.max()) - lo
    if span < 2 ** 16:
        return np.argsort((keys - keys.dtype.type(lo)).astype(np.uint16), kind="stable")
    bits = max(1, (len(keys) - 1).bit_length())
    if span.bit_length() + bits <= 63:
        return _packed_order(keys, lo, bits)
    return np.argsort(keys, kind="stable")


def _packed_order(keys, lo, bits, block: int = 1 << 20):
    """``stable_order`` as one plain sort: ``(key - lo) << bits | index`` are
    distinct, so any sort orders them as the stable sort orders the keys,
    and numpy's int64 sort (vectorised, in place) beats its argsorts; the
    low ``bits`` are the permutation.  Built blockwise in the output itself:
    no full-length temporary besides it."""
    n = len(keys)
    packed = np.arange(n, dtype=np.int64)
    for start in range(0, n, block):
        part = keys[start:start + block].astype(np.int64)
        part -= lo
        part <<= bits
        packed[start:start + block] |= part
    packed.sort()
    packed &= (1 << bits) - 1
    return packed
