"""Local minima of the windowed distance grid, blockwise and in parallel.

Transitions start at local minima of the windowed distance (Kovar et al.
2002).  The grid of a long take set does not fit in memory (12 minutes of
mocap: 7,457 lattice windows, 28 M upper-triangle entries), so it is never
stored: ``scan_minima`` computes it tile by tile (``windowed.WindowedDistance``
GEMMs), takes the minimum over each entry's (2r+1)^2 neighbourhood with a
halo around the tile, and keeps only the entries that equal it.  Row blocks
run one per core with single-threaded BLAS, so the elementwise numpy work is
parallel too; results come back in block order (deterministic).
"""
from __future__ import annotations

import contextlib
import itertools
import os
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .windowed import INVALID, Workspace

try:                                  # optional: BLAS stays as it is without it
    from threadpoolctl import threadpool_limits
except ImportError:
    threadpool_limits = None


def minima_in_block(engine, r0, r1, *, radius, gap, ceiling, col_tile, work=None, bound=None):
    """Local minima of rows ``r0 .. r1-1`` of the grid, upper triangle only
    (columns ``s >= i``).  The grid is symmetric (the windowed distance of
    (A_i, B_s) equals that of (B_s, A_i): the optimal T of one is the inverse
    of the other's), so a minimum at (i, s) is also one at (s, i); the caller
    mirrors.  Work goes tile by tile (``col_tile`` columns plus a halo of
    ``radius`` on every side, so each point's neighbourhood is computed):
    the scratch memory is a few tiles, whatever the number of frames.
    Returns ``(rows, cols, values, smallest, over)``: the minima ``<=
    ceiling``, less those above ``bound()`` (the scan's memory bound so
    far, if given), which ``over`` counts."""
    n = engine.n_windows
    cw, fw = engine.clip_of_window, engine.frame_of_window
    lo, hi = max(0, r0 - radius), min(n, r1 + radius)
    work = work or Workspace()
    valid = engine.valid[r0:r1]
    found_r, found_c, found_v = [], [], []
    first_col = max(0, r0 - radius)        # columns left of it hold no upper-triangle neighbourhood
    invalid = np.flatnonzero(~engine.valid)
    valid_rows = cw[r0:r1][valid]
    row_clips = (int(valid_rows.min()), int(valid_rows.max())) if len(valid_rows) else (-1, -1)
    for c0 in range(r0, n, col_tile):
        c1 = min(n, c0 + col_tile)
        a0, a1 = max(first_col, c0 - radius), min(n, c1 + radius)
        # pad covers rows r0-r .. r1+r and columns c0-r .. c1+r, inf outside the grid
        pad = work.get("wm_pad", (r1 - r0 + 2 * radius, c1 - c0 + 2 * radius), engine.dtype)
        ro, co = lo - (r0 - radius), a0 - (c0 - radius)
        if ro:
            pad[:ro] = np.inf
        pad[ro + hi - lo:] = np.inf
        if co:
            pad[:, :co] = np.inf
        pad[:, co + a1 - a0:] = np.inf
        engine.tile(lo, hi, a0, a1, out=pad[ro:ro + hi - lo, co:co + a1 - a0], work=work, clamp=False)
        low = _window_min_padded(pad, radius, work)
        inner = pad[radius:radius + r1 - r0, radius:radius + c1 - c0]
        is_min = work.get("is_min", inner.shape, bool)
        np.less_equal(inner, low, out=is_min)
        # invalid windows are >= INVALID everywhere, plateaus that pass as
        # "minima": clear their rows and columns before collecting
        if not valid.all():
            is_min[~valid] = False
        bad = invalid[(invalid >= c0) & (invalid < c1)] - c0
        if len(bad):
            is_min[:, bad] = False
        # flat indices: several times cheaper than np.nonzero's row/column pairs
        rows, cols = np.divmod(np.flatnonzero(is_min), c1 - c0)
        vals = inner[rows, cols]
        rows += r0
        cols += c0
        keep = vals < INVALID
        if c0 < r1:                         # the tile crosses the diagonal
            keep &= cols >= rows
        col_clips = cw[c0:c1][engine.valid[c0:c1]]
        if len(col_clips) and row_clips[1] >= col_clips.min() and col_clips.max() >= row_clips[0]:
            # rows and columns share a clip: drop its near-diagonal self matches
            keep &= ~((cw[rows] == cw[cols]) & (np.abs(fw[rows] - fw[cols]) < gap))
        found_r.append(rows[keep])
        found_c.append(cols[keep])
        found_v.append(vals[keep])
    rows, cols = np.concatenate(found_r), np.concatenate(found_c)
    vals = np.concatenate(found_v).astype(np.float64)
    np.maximum(vals, 0.0, out=vals)
    smallest = float(vals.min()) if len(vals) else np.inf
    sel = vals <= ceiling
    over = 0
    cut = np.inf if bound is None else bound()
    if cut < ceiling:
        within = vals <= cut
        over = int(np.count_nonzero(sel & ~within))
        sel &= within
    return rows[sel], cols[sel], vals[sel], smallest, over


def _padded(work, shape, radius, dtype):
    """Scratch array of ``shape`` plus an inf border of ``radius``."""
    rows, cols = shape
    pad = work.get("wm_pad", (rows + 2 * radius, cols + 2 * radius), dtype)
    pad[:radius] = np.inf
    pad[rows + radius:] = np.inf
    pad[:, :radius] = np.inf
    pad[:, cols + radius:] = np.inf
    return pad


def _window_min_padded(pad, radius, work):
    """min over the (2r+1)^2 neighbourhood of every entry of the interior of
    ``pad`` (a border of ``radius`` inf around it): separable, each axis by
    doubling (shifted np.minimum into reused buffers; scipy's
    minimum_filter1d is 3-4x slower here)."""
    size = 2 * radius + 1
    a = _slide_min(pad, size, 1, work, "wm_a")          # (rows + 2r, cols)
    return _slide_min(a, size, 0, work, "wm_b")         # (rows, cols)


def window_min(x, radius, work=None):
    """Same as ``scipy.ndimage.minimum_filter(x, 2r+1, mode='constant',
    cval=inf)``."""
    work = work or Workspace()
    pad = _padded(work, x.shape, radius, x.dtype)
    pad[radius:radius + x.shape[0], radius:radius + x.shape[1]] = x
    return _window_min_padded(pad, radius, work)


def _slide_min(x, size, axis, work, name):
    """Running min of ``size`` consecutive entries along ``axis`` (output
    shorter by size - 1), by doubling."""
    def cut(a, start, length):
        return a[:, start:start + length] if axis == 1 else a[start:start + length]

    n_out = x.shape[axis] - size + 1
    span, cur, flip = 1, x, 0
    while 2 * span <= size:
        length = cur.shape[axis] - span
        shape = (cur.shape[0], length) if axis == 1 else (length, cur.shape[1])
        nxt = work.get(f"{name}{flip}", shape, x.dtype)
        np.minimum(cut(cur, 0, length), cut(cur, span, length), out=nxt)
        cur, flip, span = nxt, 1 - flip, span * 2
    if span < size:        # cover the rest with a second, overlapping span
        length = n_out
        shape = (cur.shape[0], length) if axis == 1 else (length, cur.shape[1])
        nxt = work.get(f"{name}{flip}", shape, x.dtype)
        np.minimum(cut(cur, 0, length), cut(cur, size - span, length), out=nxt)
        cur = nxt
    return cut(cur, 0, n_out)


def blas_single_thread():
    """Context manager limiting BLAS to one thread (the scan runs one block
    per core instead, so the elementwise numpy work is parallel too)."""
    if threadpool_limits is None:  # plain numpy without threadpoolctl: leave BLAS alone
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def scan_minima(engine, *, radius, gap, ceiling, block, col_tile, progress, workers=None,
                 max_minima: int = 4_000_000):
    """Local minima of the whole windowed distance grid, blockwise over rows.

    Returns ``(ga, gb, d, smallest)``: window indices (rows = A side, columns =
    B side), raw distances of the minima with ``d <= ceiling`` that are not
    near-diagonal self matches, and the smallest such minimum ignoring the
    ceiling (for the error message).  Invalid windows are ``inf``, and the
    ``k - 1`` invalid windows between two clips keep the neighbourhood
    (radius <= k - 1) of one clip pair from reaching into another.  Blocks
    run on ``workers`` threads (default: all cores, at most 4); results are
    gathered in block order, so the output does not depend on the
    scheduling.  Memory bound: when more than ``max_minima`` minima (upper
    triangle) pile up, only the ``max_minima`` smallest are kept (ties
    included); ``stats['minima_dropped']`` says how many went.  Once a cut
    has been made, blocks drop the minima above its limit themselves (they
    would go at the next cut: the limit only falls, and the final one is the
    ``max_minima``-th smallest of all), so fewer pile up; the kept minima and
    the count are the same whenever the cuts come."""
    n = engine.n_windows
    starts = list(range(0, n, block))
    workers = max(1, min(os.cpu_count() or 1, 4) if workers is None else int(workers))
    found = []

    local = threading.local()
    limit = [np.inf]              # the last cut's limit, read by the blocks

    def job(r0):
        if not hasattr(local, "work"):
            local.work = Workspace()
        return minima_in_block(engine, r0, min(n, r0 + block), radius=radius, gap=gap, ceiling=ceiling,
                                col_tile=col_tile, work=local.work,
                                bound=lambda: limit[0])

    with blas_single_thread() if workers > 1 else nullcontext():
        with ThreadPoolExecutor(max_workers=workers) as pool:
            held, dropped = 0, 0
            for done, result in enumerate(_bounded_map(pool, job, starts, AHEAD * workers), 1):
                found.append(result[:4])
                held += len(result[2])
                dropped += result[4]
                if held > 2 * max_minima:
                    found, cut, limit[0] = _keep_smallest(found, max_minima)
                    held -= cut
                    dropped += cut
                if progress is not None:
                    progress(0.9 * done / len(starts))
    if not found:
        z = np.zeros(0, np.int64)
        return z, z.copy(), np.zeros(0), np.inf, 0
    if held > max_minima:
        found, cut, _ = _keep_smallest(found, max_minima)
        dropped += cut
    ga = np.concatenate([f[0] for f in found])
    gb = np.concatenate([f[1] for f in found])
    d = np.concatenate([f[2] for f in found])
    smallest = min(f[3] for f in found)
    mirror = gb != ga
    return (np.concatenate([ga, gb[mirror]]), np.concatenate([gb, ga[mirror]]),
            np.concatenate([d, d[mirror]]), smallest, 2 * dropped)


# blocks submitted per worker ahead of the loop: enough that a slow block
# does not leave the other workers idle (results are taken in order), few
# enough that Esc stops the scan within a few blocks
AHEAD = 4


def _bounded_map(pool, fn, items, window):
    """``pool.map(fn, items)`` with at most ``window`` items submitted and
    not yet yielded.  ``Executor.map`` submits every item at once, so after
    Esc (the loop stops at a progress call) the threads would go on with
    whatever the main thread had not yet reached; here at most ``window``
    blocks run on after the cancel, however slow the main thread is."""
    pending = deque()
    it = iter(items)
    try:
        for item in itertools.islice(it, window):
            pending.append(pool.submit(fn, item))
        while pending:
            result = pending.popleft().result()
            for item in itertools.islice(it, 1):
                pending.append(pool.submit(fn, item))
            yield result
    finally:
        for future in pending:
            future.cancel()


def _keep_smallest(found, count):
    """The block results with only the ``count`` smallest distances (and
    their ties) left; returns (results, number dropped, the limit kept)."""
    d = np.concatenate([f[2] for f in found])
    if len(d) <= count:
        return found, 0, np.inf
    limit = np.partition(d, count - 1)[count - 1]
    out = []
    for ga, gb, dd, smallest in found:
        keep = dd <= limit
        out.append((ga[keep], gb[keep], dd[keep], smallest))
    return out, int(len(d) - sum(len(f[2]) for f in out)), float(limit)


def nullcontext():
    return contextlib.nullcontext()
