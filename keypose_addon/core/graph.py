"""The motion graph (Kovar, Gleicher, Pighin 2002) on plain arrays.

Nodes sit between frames: node ``(c, f)`` is "just before row f of clip c".
A clip edge plays rows ``start .. end-1`` of one clip; a transition edge
``A_i -> B_j`` blends rows ``A[i .. i+k-1]`` with ``B[j-k+1 .. j]`` over ``k``
frames, leaves node ``(A, i)`` and arrives at node ``(B, j+1)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

CLIP_EDGE = 0
TRANSITION_EDGE = 1


@dataclass
class MotionGraph:
    window: int
    threshold: float
    node_clip: np.ndarray
    node_frame: np.ndarray
    edge_src: np.ndarray
    edge_dst: np.ndarray
    edge_kind: np.ndarray
    edge_length: np.ndarray
    edge_clip: np.ndarray
    edge_start: np.ndarray
    edge_end: np.ndarray
    edge_to_clip: np.ndarray
    edge_to_frame: np.ndarray
    edge_align: np.ndarray
    key_pose_edge: np.ndarray
    key_pose_offset: np.ndarray
    lost_key_poses: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)

    @property
    def n_nodes(self) -> int:
        return int(len(self.node_clip))

    @property
    def n_edges(self) -> int:
        return int(len(self.edge_src))

    def adjacency(self, weights=None) -> sparse.csr_matrix:
        """N x N sparse matrix of edge weights (default: lengths in frames).
        Parallel edges keep the smallest weight."""
        w = self.edge_length if weights is None else np.asarray(weights, dtype=np.float64)
        n = self.n_nodes
        if self.n_edges == 0:
            return sparse.csr_matrix((n, n))
        order = np.lexsort((w, self.edge_dst, self.edge_src))
        src, dst, ww = self.edge_src[order], self.edge_dst[order], w[order]
        first = np.ones(len(src), dtype=bool)
        first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
        return sparse.csr_matrix((ww[first].astype(np.float64), (src[first], dst[first])), shape=(n, n))

    def edge_between(self, weights=None) -> dict:
        """(src, dst) -> index of the lightest edge between them."""
        w = self.edge_length if weights is None else np.asarray(weights, dtype=np.float64)
        best: dict = {}
        for e in np.argsort(w, kind="stable"):
            best.setdefault((int(self.edge_src[e]), int(self.edge_dst[e])), int(e))
        return best
