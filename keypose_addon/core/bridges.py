"""Bridges: the transitions that join families of motion the caps keep apart.

The caps (``transitions.cap``) keep, per run of source frames, the best few
transitions.  On a library of many short takes of different motions (an hour
of walks, runs, waves and raises) the best few of a wave's frames always go
to other waves: every family becomes a strongly connected island, and
pruning to the largest one keeps a single family (the hour set: 279 of 1,851
key poses).  A bridge is a candidate under the threshold that the caps
dropped and that leaves one island for another; ``with_bridges`` adds the
best ``per_pair`` of them per ordered pair of islands (one per run of source
frames, so they spread along the takes), recomputes the islands, and repeats
until no bridge joins two of them.  A data set whose families already meet
gets no bridge at all (the fight set: the caps' graph is one island).
"""
from __future__ import annotations

import numpy as np

from .pruning import assemble, key_poses_on_clip_edges, prune, strong_labels
from .transitions import rank_below, source_segments


def places(db, window, cands):
    """Each candidate's leaving point ``(A, i)`` and arriving point ``(B, s + k)``
    as indices into a table over every (clip, row) with one spare row per clip
    (row ``n_frames``, where a window that ends with its take arrives).
    Returns ``(leave, arrive, offset)``; ``offset[-1]`` is the table's size."""
    ca, ti, cb, ts = cands
    offset = np.r_[0, np.cumsum(np.diff(db.clip_offsets) + 1)]
    # 32-bit when the table allows: millions of candidates are looked up per round
    kind = np.int32 if offset[-1] < 2 ** 31 - int(window) else np.int64
    return (offset[ca] + ti).astype(kind), (offset[cb] + ts + int(window)).astype(kind), offset


def island_tables(db, window, cands, use, offset):
    """Per place of the table of ``places`` (``offset``: its clip starts):
    the island (strongly connected component holding a transition, of the
    graph of the candidates ``use``) that reaches it and the one it reaches,
    -1 where none.  Along a take the motion only plays forward, so a place
    is reached from the island of the last node at or before it on its clip
    (any node, the clip edges run on from there), and reaches the island of
    the first node at or after it.  Returns ``(from_here, to_here, node
    labels, the largest component's label)``; the tables are 32-bit where
    the labels fit (they are read once per candidate: half the memory traffic)."""
    ca, ti, cb, ts = cands
    rows = np.flatnonzero(use)
    node_clip, node_frame, clip_src, clip_dst, t_src, t_dst = assemble(
        db, window, ca[rows], ti[rows], cb[rows], ts[rows])
    n = len(node_clip)
    labels = strong_labels(n, np.r_[clip_src, t_src], np.r_[clip_dst, t_dst])
    sizes = np.bincount(labels)
    island = np.where(sizes[labels] > 1, labels, -1)
    size = int(offset[-1])
    spot = offset[node_clip] + node_frame
    on = island >= 0
    label_at = np.full(size + 1, -1, dtype=np.int64)
    label_at[spot[on]] = island[on]
    clip_of = np.repeat(np.arange(len(offset) - 1), np.diff(offset))
    last = np.full(size, -1, dtype=np.int64)
    last[spot[on]] = spot[on]
    last = np.maximum.accumulate(last)
    from_here = np.where((last >= 0) & (clip_of[np.maximum(last, 0)] == clip_of), label_at[last], -1)
    first = np.full(size, size, dtype=np.int64)
    first[spot[on]] = spot[on]
    first = np.minimum.accumulate(first[::-1])[::-1]
    to_here = np.where(clip_of[np.minimum(first, size - 1)] == clip_of, label_at[first], -1)
    main = labels[np.argmax(sizes[labels])] if n else -1        # the largest component (by nodes)
    small = np.int32 if n < 2 ** 31 else np.int64
    return from_here.astype(small), to_here.astype(small), labels, main


def _last_below(below):
    """One past the last candidate of ``below`` (0: none): the candidates
    after it are never chosen, so the bridge and anchor passes stop there
    (the threshold's bisection asks for 40-75% of the hour set's 8 M)."""
    return len(below) - int(np.argmax(below[::-1])) if below.any() else 0


def bridge_tables(db, window, cands, segment):
    """What ``with_bridges`` reads of the candidates whatever the threshold
    (their places and source segments): for callers that try many."""
    ca, ti = cands[0], cands[1]
    return places(db, window, cands), source_segments(ca, ti, segment)


def graph_use(db, window, cands, below, uncapped, segment, tables=None):
    """The candidates a graph at one threshold uses: the capped ones under
    it, plus the bridges and anchors among all under it
    (``bridges.with_bridges``); ``segment=None``: the capped ones only.
    ``tables``: ``bridge_tables(db, window, cands, segment)``, if at hand."""
    if segment is None:
        return below & uncapped
    return with_bridges(db, window, cands, below, below & uncapped, segment=segment, tables=tables)


def checked_graph_use(db, window, cands, below, uncapped, segment, found=None, attempts: int = 4, tables=None):
    """``graph_use`` with the bridges and anchors blend-checked like the
    capped ones (``found``: the graph's candidates, with their
    ``BlendChecker``; None: no check): rough ones are dropped and the choice
    made again without them (a few times; rough ones of the last choice are
    dropped without replacement)."""
    use = graph_use(db, window, cands, below, uncapped, segment, tables)
    if found is None:
        return use
    for attempt in range(attempts):
        extra = np.flatnonzero(use & ~uncapped & found.checked_align.unchecked())
        if len(extra) == 0:
            break
        ca, ti, cb, ts = (c[extra] for c in cands)
        clean, found.checked_align[extra] = found.blends(ca, ti, cb, ts)
        found.blend_ok[extra] = clean
        found.n_checked += len(extra)
        if clean.all() or attempt == attempts - 1:
            break
        below = below & found.blend_ok
        use = graph_use(db, window, cands, below, uncapped, segment, tables)
    return use & found.blend_ok


def with_bridges(db, window, cands, below, base, *, segment, per_pair: int = 8, rounds: int = 6, tables=None):
    """``base`` plus the bridges and anchors among ``below`` (candidates
    sorted best first; ``base`` the capped ones under the threshold).
    Returns the mask of candidates to use.  ``tables``: see ``graph_use``."""
    use = base.copy()
    if not below.any() or not use.any():
        return use
    ca, ti, cb, ts = cands
    at, seg = bridge_tables(db, window, cands, segment) if tables is None else tables
    hi = _last_below(below)
    leave, arrive = at[0][:hi], at[1][:hi]
    for _ in range(rounds):
        # masks over the candidates up to the last one below, the subset
        # taken once (most of them are below and unused: no index array first)
        from_here, to_here, labels, _ = island_tables(db, window, cands, use, at[2])
        la, lb = from_here[leave], to_here[arrive]
        idx = np.flatnonzero(below[:hi] & ~use[:hi] & (la >= 0) & (lb >= 0) & (la != lb))
        if len(idx) == 0:
            break
        la, lb = la[idx], lb[idx]
        n_lab = int(labels.max()) + 1
        first = rank_below(seg[idx] * n_lab + lb, 1)           # one per run of frames and island
        idx, la, lb = idx[first], la[first], lb[first]
        use[idx[rank_below(la.astype(np.int64) * n_lab + lb, per_pair)]] = True
    _anchor_key_poses(db, window, cands, below, use, at)
    return use


def _anchor_key_poses(db, window, cands, below, use, at=None):
    """For each key pose off the main island: the best candidate arriving
    on its clip at or before it from the island and the best leaving after
    it back to the island (both, or neither).  On short takes (a raise of
    the hand peaking 11 frames into a 37-frame clip) the caps' transitions
    arrive after the key pose; these two put it on the graph."""
    if not db.key_poses:
        return
    ca, ti, cb, ts = cands
    window = int(window)
    pruned = prune(db, window, cands, use)
    held = key_poses_on_clip_edges(db, pruned) if pruned is not None else np.full(len(db.key_poses), -1)
    lost_clip = np.zeros(len(db.clips), dtype=bool)
    lost_clip[[db.key_poses[q].clip for q in np.flatnonzero(held < 0)]] = True
    if not lost_clip.any():
        return
    at = places(db, window, cands) if at is None else at
    hi = _last_below(below)
    from_here, to_here, _, main = island_tables(db, window, cands, use, at[2])
    free = below[:hi] & ~use[:hi]
    arrive = np.flatnonzero(free & lost_clip[cb[:hi]] & (from_here[at[0][:hi]] == main))
    leave = np.flatnonzero(free & lost_clip[ca[:hi]] & (to_here[at[1][:hi]] == main))
    # per place of the table (``places``): the best (smallest index) candidate
    # arriving at or before it on its clip, and leaving after it; a lost key
    # pose at row r takes the arrival at or before r and the departure after r
    leave_at, arrive_at, offset = at
    n, n_clips = len(ca), len(offset) - 1
    clip_of = np.repeat(np.arange(n_clips), np.diff(offset))
    best_in = np.full(int(offset[-1]), n, dtype=np.int64)
    np.minimum.at(best_in, arrive_at[arrive], arrive)
    best_out = np.full(int(offset[-1]), n, dtype=np.int64)
    np.minimum.at(best_out, leave_at[leave], leave)
    by_then = _clip_running_min(best_in, clip_of, n)
    from_next = _clip_running_min(best_out[::-1], n_clips - 1 - clip_of[::-1], n)[::-1]
    lost = np.flatnonzero(held < 0)
    spot = offset[[db.key_poses[q].clip for q in lost]] + np.array([db.key_poses[q].row for q in lost], dtype=np.int64)
    a, d = by_then[spot], from_next[spot + 1]      # row + 1 <= n_frames: still the clip's own places
    both = (a < n) & (d < n)
    use[a[both]] = True
    use[d[both]] = True


def _clip_running_min(values, clip_of, none):
    """Running minimum of ``values`` (each in 0 .. ``none``) that starts
    afresh at every clip (``clip_of``, non-decreasing): one accumulate over
    ``clip * (none + 1) + none - value``, whose clip part outweighs any value."""
    base = clip_of.astype(np.int64) * (int(none) + 1)
    running = np.maximum.accumulate(base + (int(none) - values))
    return int(none) - (running - base)
