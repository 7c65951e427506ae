"""Candidates -> nodes and edges, pruned to the largest strongly connected component.

Shared by the graph build (once, for the chosen threshold) and the automatic
threshold (once per value it tries).  ``prune`` returns the kept nodes,
clip edges and transitions as plain arrays, in the ids of the unpruned
node list; ``graph.build_motion_graph`` turns them into a ``MotionGraph``.
"""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph


def assemble(db, window, trans_a, trans_i, trans_b, trans_s):
    """Nodes, clip edges and transition edges (before pruning).

    Transition ``n`` blends ``A[i .. i+k-1]`` with ``B[s .. s+k-1]``
    (``j = s + k - 1``): it leaves node ``(A, i)`` and arrives at ``(B, s + k)``."""
    window = int(window)
    lengths = np.array([c.n_frames for c in db.clips], dtype=np.int64)
    n_clips = len(lengths)
    # every (clip, frame) as a place in one table (one spare row per clip for
    # frame n_frames), ordered by (clip, frame): node ids are read from a
    # running count over it, no sort of the nodes and no binary searches
    offset = np.r_[0, np.cumsum(lengths + 1)]
    starts = np.concatenate([offset[:-1], offset[:-1] + lengths])
    t_from = offset[trans_a] + trans_i
    t_to = offset[trans_b] + trans_s + window
    present = np.zeros(int(offset[-1]), dtype=bool)
    for places in (starts, t_from, t_to):
        present[places] = True
    key = np.flatnonzero(present)                                      # sorted by (clip, frame)
    node_clip = np.repeat(np.arange(n_clips, dtype=np.int64), lengths + 1)[key]
    node_frame = key - offset[node_clip]
    node_of = np.cumsum(present, dtype=np.int64) - 1
    same = node_clip[1:] == node_clip[:-1]
    clip_src = np.flatnonzero(same)
    clip_dst = clip_src + 1
    t_src = node_of[t_from]
    t_dst = node_of[t_to]
    return node_clip, node_frame, clip_src, clip_dst, t_src, t_dst


def strong_labels(n_nodes, src, dst):
    """The strongly connected component of each node (``csgraph`` labels)."""
    adj = sparse.csr_matrix((np.ones(len(src)), (src, dst)), shape=(n_nodes, n_nodes))
    return csgraph.connected_components(adj, directed=True, connection="strong")[1]


def largest_scc(n_nodes, src, dst):
    """Boolean mask of the nodes in the largest strongly connected component
    (ties: the component holding the lowest node index)."""
    labels = strong_labels(n_nodes, src, dst)
    n_comp = int(labels.max()) + 1 if n_nodes else 0
    sizes = np.bincount(labels, minlength=n_comp)
    first = np.full(n_comp, n_nodes, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n_nodes))
    best = np.lexsort((first, -sizes))[0]
    return labels == best


def prune(db, window, cands, use):
    """Assemble the graph of the candidates ``use`` and find its largest SCC.
    Returns None when that component holds no transition, else a dict with
    the nodes (``node_clip``, ``node_frame``, ``in_scc``), the kept clip edges
    (``clip_src``, ``clip_dst``), the kept transitions (``t_src``, ``t_dst``,
    ``rows``: their indices into the candidate arrays) in old node ids."""
    rows = np.flatnonzero(use)
    ca, ti, cb, ts = (c[rows] for c in cands)
    node_clip, node_frame, clip_src, clip_dst, t_src, t_dst = assemble(db, window, ca, ti, cb, ts)
    in_scc = largest_scc(len(node_clip), np.r_[clip_src, t_src], np.r_[clip_dst, t_dst])
    tk = in_scc[t_src] & in_scc[t_dst]
    if not tk.any():
        return None
    ck = in_scc[clip_src] & in_scc[clip_dst]
    return dict(node_clip=node_clip, node_frame=node_frame, in_scc=in_scc, clip_src=clip_src[ck],
                clip_dst=clip_dst[ck], t_src=t_src[tk], t_dst=t_dst[tk], rows=rows[tk])


def key_poses_on_clip_edges(db, pruned):
    """Index of the kept clip edge holding each key pose (-1: none)."""
    nc, nf = pruned["node_clip"], pruned["node_frame"]
    cs, cd = pruned["clip_src"], pruned["clip_dst"]
    if not db.key_poses or len(cs) == 0:
        return np.full(len(db.key_poses), -1, dtype=np.int64)
    scale = int(nf.max()) + 1
    key = nc[cs] * scale + nf[cs]
    order = np.argsort(key)
    kp_c = np.array([kp.clip for kp in db.key_poses])
    kp_f = np.array([kp.row for kp in db.key_poses])
    pos = np.searchsorted(key[order], kp_c * scale + kp_f, side="right") - 1
    e = order[np.clip(pos, 0, None)]
    ok = (pos >= 0) & (nc[cs[e]] == kp_c) & (nf[cs[e]] <= kp_f) & (kp_f < nf[cd[e]])
    return np.where(ok, e, -1)


def coverage(db, window, pruned):
    """(key poses on kept clip edges, frames on kept clip edges)."""
    if pruned is None:
        return 0, 0
    nf = pruned["node_frame"]
    frames = int((nf[pruned["clip_dst"]] - nf[pruned["clip_src"]]).sum())
    return int(np.sum(key_poses_on_clip_edges(db, pruned) >= 0)), frames


