"""Why a key pose is not on the graph, and what would put it there.

A key pose is on the graph when a kept clip edge plays its frame.  When it
is not, one of three things happened:

* ``clip end``: it lies in the first or last ``window`` frames of its take,
  which a transition can never arrive before or leave after; a smaller
  window keeps it (the largest such window is named);
* ``no transition``: no candidate transition under the threshold arrives
  on its take before it, or none leaves after it;
* ``pruned``: there are such transitions, but they do not join the largest
  strongly connected part of the graph.

For the last two, ``explain_lost`` tries a short ladder of larger
thresholds (the graph built exactly as at the chosen one) and names the
smallest that holds the key pose, so that the advice is a value that
works, not a guess.
"""
from __future__ import annotations

import numpy as np

from .pruning import key_poses_on_clip_edges, prune
from .bridges import graph_use
from .threshold import round_up

CLIP_END, NO_TRANSITION, PRUNED = "clip end", "no transition", "pruned"


def at_clip_end(n_frames, row, window, stride) -> bool:
    """No transition can arrive before ``row`` or leave after it: arrivals
    land at ``s + window`` (s = 0 the earliest), departures leave at lattice
    rows (multiples of ``stride``) up to ``n_frames - window``."""
    last_departure = (n_frames - window) // stride * stride
    return not (window <= row < last_departure)


def _window_keeping(db, kp, window, stride_of):
    """The largest window below ``window`` for which the key pose is not at
    a clip end (``stride_of(w)``: the lattice stride that window gets), or None."""
    n = db.clips[kp.clip].n_frames
    for w in range(int(window) - 1, 1, -1):
        if not at_clip_end(n, kp.row, w, stride_of(w)):
            return w
    return None


def ladder_of(threshold, largest, steps: int = 6):
    """Geometric steps from just above ``threshold`` to ``largest``."""
    if not (np.isfinite(largest) and largest > threshold > 0):
        return np.zeros(0)
    return np.geomspace(threshold * 1.25, largest, steps) if largest > threshold * 1.25 else np.array([largest])


def explain_lost(db, window, cands, distance, uncapped, blend_ok, threshold, *, segment, lost, stride_of,
                 ladder=True) -> list:
    """One dict per lost key pose (``lost``: their indices): ``key_pose``,
    ``label``, ``clip``, ``row``, ``reason`` (see the module text),
    ``window`` (a window that keeps it, for ``clip end``) and
    ``threshold`` (the smallest threshold of the ladder whose graph holds
    it; None when none up to the largest candidate does, or when the ladder
    was not tried: ``searched``).  ``cands`` are
    the graph's candidate rows (best first), ``distance`` theirs in m^2 per
    weighted point, ``uncapped`` / ``blend_ok`` the caps' and blend check's
    masks; ``stride_of(w)`` the lattice stride of a window of ``w`` frames."""
    lost = [int(q) for q in lost]
    if not lost:
        return []
    window = int(window)
    ca, ti, cb, ts = cands
    under = np.flatnonzero((distance <= threshold) & blend_ok)
    # per clip: the earliest row a transition under the threshold arrives at,
    # and the latest it leaves from (one pass over the candidates)
    n_clips = len(db.clips)
    arrive_first = np.full(n_clips, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(arrive_first, cb[under], ts[under].astype(np.int64) + window)
    leave_last = np.full(n_clips, -1, dtype=np.int64)
    np.maximum.at(leave_last, ca[under], ti[under].astype(np.int64))
    out = []
    for q in lost:                         # lost key poses are few
        kp = db.key_poses[q]
        entry = dict(key_pose=q, label=kp.label or kp.type, clip=kp.clip, row=kp.row, window=None, threshold=None,
                     searched=False)
        if at_clip_end(db.clips[kp.clip].n_frames, kp.row, window, stride_of(window)):
            entry.update(reason=CLIP_END, window=_window_keeping(db, kp, window, stride_of))
        else:
            arrives = arrive_first[kp.clip] <= kp.row
            leaves = leave_last[kp.clip] > kp.row
            entry["reason"] = PRUNED if arrives and leaves else NO_TRANSITION
        out.append(entry)
    todo = [e for e in out if e["reason"] != CLIP_END]
    if ladder and todo and len(distance):
        for e in todo:
            e["searched"] = True
        largest = float(distance[blend_ok].max()) if blend_ok.any() else float(distance.max())
        for t in ladder_of(threshold, largest):
            value = float(round_up(t))
            below = (distance <= value) & blend_ok
            pruned = prune(db, window, cands, graph_use(db, window, cands, below, uncapped, segment))
            if pruned is None:
                continue
            held = key_poses_on_clip_edges(db, pruned)
            for e in todo:
                if e["threshold"] is None and held[e["key_pose"]] >= 0:
                    e["threshold"] = value
            if all(e["threshold"] is not None for e in todo):
                break
    return out


def describe(entry, clip_names=None) -> str:
    """One line for the report and the panel."""
    clip = clip_names[entry["clip"]] if clip_names is not None else f"clip {entry['clip']}"
    where = f"{entry['label']} ({clip}, row {entry['row']})"
    if entry["reason"] == CLIP_END:
        fix = (f"a transition window of {entry['window']} frames or less keeps it" if entry["window"]
               else "no window keeps it: mark a frame further from the end of the take")
        return f"{where}: too close to the start or end of its take; {fix}"
    what = ("no transition under the threshold arrives before it or leaves after it"
            if entry["reason"] == NO_TRANSITION else
            "its transitions do not join the rest of the graph (cut off by pruning)")
    if not entry.get("searched"):
        return f"{where}: {what}"
    fix = (f"a threshold of {round_up(entry['threshold'])} keeps it" if entry["threshold"] is not None
           else "no larger threshold among the candidates keeps it")
    return f"{where}: {what}; {fix}"


def coverage_warnings(db, graph) -> list:
    """The report's lines about key poses off the graph: a headline when the
    coverage goal is missed, then one line per lost key pose (a silent loss
    would look like a graph that holds everything)."""
    st = graph.stats
    lost = st.get("lost", [])
    if not lost:
        return []
    names = [c.name for c in db.clips]
    lines = []
    if not st.get("coverage_goal_met", True):
        held = len(db.key_poses) - len(lost)
        lines.append(f"The graph holds {held} of {len(db.key_poses)} key poses, short of the goal of "
                     f"{st.get('coverage_goal', '?')}: the lost ones follow, each with what would keep it")
    lines += [f"Key pose {describe(e, names)}" for e in lost]
    return lines


def best_fix(graph):
    """The one change that keeps the most lost key poses: ``("threshold",
    value)`` or ``("window", frames)``, or None (for the panel's button)."""
    lost = graph.stats.get("lost", [])
    votes = {}
    for e in lost:
        if e["reason"] == CLIP_END and e["window"]:
            votes.setdefault(("window", e["window"]), 0)
        elif e.get("threshold") is not None:
            votes.setdefault(("threshold", e["threshold"]), 0)
    if not votes:
        return None
    for fix in votes:          # a fix keeps every lost key pose a milder fix of its kind keeps
        kind, value = fix
        votes[fix] = sum(1 for e in lost if (kind == "window" and e["reason"] == CLIP_END and e["window"]
                                             and e["window"] >= value)
                         or (kind == "threshold" and e.get("threshold") is not None and e["threshold"] <= value))
    return max(votes, key=lambda f: (votes[f], f[0] == "threshold", -f[1] if f[0] == "threshold" else f[1]))
