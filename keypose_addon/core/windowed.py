"""Windowed point-cloud distance for transition detection (Kovar et al. 2002).

For clips A and B and a window of ``k`` frames, ``D[i, s]`` compares the
rows ``A[i .. i+k-1]`` with ``B[s .. s+k-1]`` as ONE point cloud of
``k x J`` points (point weight ``v_t * w_j``: per-frame window weights ``v``,
uniform by default, times the joint weights ``w``), with the closed form of
:mod:`.alignment`.  In Kovar's notation the transition ``A_i -> B_j`` uses
``j = s + k - 1`` (B's window ends at row ``j``).  Values are weighted sums
(m^2 summed over the ``k x J`` weighted points) like ``posture_distance``;
divide by :func:`total_weight` for "m^2 per weighted point".

How the grid is computed without a loop over frame pairs.  Every term of the
closed form is a weighted sum over (frame t, joint j) of products of one
coordinate of A by one of B, so the window sum is the sum along a diagonal
of a per-frame-pair matrix.  Write the floor coordinates as complex numbers
``z = x + i y`` and split each frame into its weighted centroid ``c`` and the
body ``z' = z - c`` (``sum_j w_j z'_j = 0``).  With the window centroid
``C = sum_t v_t c_t / V`` and ``d_t = c_t - C``:

    A + iB = sum_t v_t H[a_t, b_t] + Wj sum_t v_t dA_t conj(dB_t)
    H[a, b] = sum_j w_j z'_{a,j} conj(z'_{b,j})            complex GEMM, inner J
    vertical = rhoV_A + rhoV_B - 2 sum_t v_t U[a_t, b_t]
    U[a, b] = sum_j w_j u_{a,j} u_{b,j}                   real GEMM, inner J
    Spp = sum_t v_t (sum_j w_j |z'_{a_t,j}|^2 + Wj |dA_t|^2)

(``Wj = sum_j w_j``; ``u`` is the height minus a per-joint constant, which
cancels in ``uA - uB``.)  So per block: two GEMMs of per-frame factors, a
window sum along diagonals (log2(k) shifted adds), one small GEMM of the
window centroid paths (inner k) and a few elementwise operations.

Accuracy in float32: every factor is body-sized (joint offsets from the
frame centroid, heights minus the mean height, centroid motion within a
window), never an absolute floor position, so nothing large cancels: the
absolute error is about ``eps32 * (Spp + Sqq + vertical energies)``, i.e.
relative to the window's own energy, independent of where the clips are on
the floor (tests bound it at 2e-5 of that energy).
"""
from __future__ import annotations

import numpy as np

from .alignment import floor_axes, posture_distance


def window_weights(window: int, frame_weights=None) -> np.ndarray:
    """Per-frame weights ``v`` (k,) of a window; ``None`` means uniform (ones)."""
    k = int(window)
    if k < 1:
        raise ValueError(f"window must be at least 1 frame, got {window}")
    if frame_weights is None:
        return np.ones(k)
    v = np.asarray(frame_weights, dtype=np.float64).reshape(-1)
    if v.shape != (k,) or np.any(v < 0) or not np.all(np.isfinite(v)) or v.sum() <= 0:
        raise ValueError(f"frame_weights must be {k} finite non-negative numbers with a positive sum")
    return v


def total_weight(weights, window: int, frame_weights=None) -> float:
    """Sum of the point weights of one window cloud (``V * sum w``): divide a
    windowed distance by it to get m^2 per weighted point."""
    return float(window_weights(window, frame_weights).sum() * np.asarray(weights, dtype=np.float64).sum())


def _window_cloud(positions, start, window):
    """(n, k*J, 3) clouds of the windows starting at rows ``start`` (n,)."""
    positions = np.asarray(positions, dtype=np.float64)
    idx = np.asarray(start, dtype=np.int64)[:, None] + np.arange(window)[None, :]
    return positions[idx].reshape(len(idx), -1, 3)


def window_alignment(PA, PB, i, s, weights, window: int, *, up: int = 2, frame_weights=None):
    """Exact float64 distance and alignment for selected window pairs.

    ``PA``/``PB``: (F, J, 3) positions; ``i``/``s``: arrays of window starts in
    A and B.  Returns ``(D, theta, x0, z0)``, each (n,): ``T(theta, x0, z0)``
    maps B's window cloud onto A's (see ``alignment.apply_floor_transform``)."""
    i = np.atleast_1d(np.asarray(i, dtype=np.int64))
    s = np.atleast_1d(np.asarray(s, dtype=np.int64))
    v = window_weights(window, frame_weights)
    w = np.outer(v, np.asarray(weights, dtype=np.float64)).ravel()
    if len(i) == 0:
        empty = np.zeros(0)
        return empty, empty.copy(), empty.copy(), empty.copy()
    return posture_distance(_window_cloud(PA, i, window), _window_cloud(PB, s, window), w, up=up)


def windowed_distance_reference(PA, PB, weights, window: int, *, up: int = 2, frame_weights=None):
    """Straightforward reference: one ``posture_distance`` call per window
    pair (a Python loop).  For tests and benchmarks on small inputs only.
    Returns (FA-k+1, FB-k+1) float64."""
    PA = np.asarray(PA, dtype=np.float64)
    PB = np.asarray(PB, dtype=np.float64)
    k = int(window)
    v = window_weights(k, frame_weights)
    w = np.outer(v, np.asarray(weights, dtype=np.float64)).ravel()
    na, nb = PA.shape[0] - k + 1, PB.shape[0] - k + 1
    out = np.empty((max(na, 0), max(nb, 0)))
    for i in range(na):
        p = PA[i:i + k].reshape(-1, 3)
        for s in range(nb):
            out[i, s] = posture_distance(p, PB[s:s + k].reshape(-1, 3), w, up=up)[0]
    return out


def diagonal_window_sum(X, window: int, frame_weights=None):
    """``out[r, c] = sum_t v_t X[r+t, c+t]`` for ``t < k``; X is
    (n+k-1, m+k-1), out (n, m).  Uniform weights: binary doubling,
    about log2(k) + popcount(k) shifted adds; otherwise k adds."""
    k = int(window)
    n, m = X.shape[0] - k + 1, X.shape[1] - k + 1
    if frame_weights is not None:
        v = np.asarray(frame_weights, dtype=X.real.dtype)
        out = X[:n, :m] * v[0]
        for t in range(1, k):
            out += X[t:t + n, t:t + m] * v[t]
        return out
    out, owned = None, False
    part, span, pos, rest = X, 1, 0, k
    while True:
        if rest & 1:
            piece = part[pos:pos + n, pos:pos + m]
            if out is None:
                out = piece
            elif owned:
                out += piece
            else:
                out, owned = out + piece, True
            pos += span
        rest >>= 1
        if not rest:
            break
        part = part[:-span, :-span] + part[span:, span:]
        span *= 2
    return out if owned else out.copy()


class WindowedDistance:
    """Windowed distances between all windows of a list of clips, computed
    blockwise.  Clips are concatenated into one frame sequence; a *window
    index* is the global row of its first frame.  Windows that would cross a
    clip boundary are invalid (``valid`` False, distance ``inf``).

    ``tile(r0, r1, c0, c1)`` returns the (r1-r0, c1-c0) block of distances
    (weighted sums, see the module docstring) as ``dtype``.  Memory per tile
    is a few arrays of ``(rows + k) x (cols + k)`` complex/real ``dtype``."""

    def __init__(self, clips, weights, window: int, *, up: int = 2, frame_weights=None,
                 dtype=np.float32):
        self.window = k = int(window)
        self.v = window_weights(k, frame_weights)
        self.uniform = frame_weights is None or bool(np.all(self.v == self.v[0]))
        weights = np.asarray(weights, dtype=np.float64)
        clips = [np.asarray(c, dtype=np.float64) for c in clips]
        if not clips:
            raise ValueError("no clips")
        n_joints = clips[0].shape[1]
        if weights.shape != (n_joints,):
            raise ValueError(f"weights must be ({n_joints},), got {weights.shape}")
        self.joint_weights = weights
        self.up = int(up)
        self.dtype = np.dtype(dtype)
        lengths = np.array([c.shape[0] for c in clips], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(lengths)])
        n = int(self.offsets[-1])
        self.n_frames = n
        self.clip_of_frame = np.repeat(np.arange(len(clips)), lengths)
        self.total_weight = float(self.v.sum() * weights.sum())

        # Joints with zero weight contribute nothing: drop them from the GEMMs.
        keep = weights > 0
        w = weights[keep]
        wj = w.sum()
        P = np.concatenate(clips, axis=0)[:, keep, :]
        a, b = floor_axes(up)
        z = P[..., a] + 1j * P[..., b]
        c = (z @ w) / wj                       # per-frame weighted centroid
        zb = z - c[:, None]                    # body relative to it
        u = P[..., self.up]
        u = u - (u.T @ np.ones(n) / max(n, 1))[None, :]   # per-joint mean height removed
        frame_energy = (np.abs(zb) ** 2 + u * u) @ w      # (n,)

        # Windows: start g is valid if rows g .. g+k-1 are in one clip.
        n_win = max(n - k + 1, 0)
        self.n_windows = n_win
        starts = np.arange(n_win)
        self.valid = np.zeros(n_win, dtype=bool)
        if n_win:
            self.valid = self.clip_of_frame[starts] == self.clip_of_frame[starts + k - 1]
        self.clip_of_window = self.clip_of_frame[:n_win].copy()
        v = self.v
        if n_win:
            cw = np.lib.stride_tricks.sliding_window_view(c, k)          # (n_win, k)
            cbar = cw @ v / v.sum()
            dev = cw - cbar[:, None]                                      # centroid path in window
            ew = np.lib.stride_tricks.sliding_window_view(frame_energy, k) @ v
            rho = ew + wj * ((np.abs(dev) ** 2) @ v)
        else:
            dev = np.zeros((0, k), dtype=complex)
            rho = np.zeros(0)
        rho = np.where(self.valid, rho, np.inf)
        self.rho = rho.astype(self.dtype)

        # GEMM factors, real arithmetic (complex GEMMs and complex elementwise
        # operations are several times slower in numpy): with z' = x + iy,
        # Re H = L1 . [x; y], Im H = L1 . [-y; x].  The factor 2 of
        # "-2 sqrt(A^2 + B^2)" and "-2 sum uA uB" is folded into the left factors.
        rd = self.dtype
        x, y = zb.real, zb.imag
        self._l1 = np.ascontiguousarray(np.concatenate([2 * x * w, 2 * y * w], axis=1), dtype=rd)  # (n, 2J')
        self._r1 = np.ascontiguousarray(np.concatenate([x, y], axis=1).T, dtype=rd)               # (2J', n)
        self._r1i = np.ascontiguousarray(np.concatenate([-y, x], axis=1).T, dtype=rd)
        self._ul = np.ascontiguousarray(-2.0 * u * w, dtype=rd)                                   # (n, J')
        self._ur = np.ascontiguousarray(u.T, dtype=rd)
        dx, dy = dev.real, dev.imag                                                               # (n_win, k)
        self._dl = np.ascontiguousarray(np.concatenate([2 * wj * dx * v, 2 * wj * dy * v], axis=1), dtype=rd)
        self._dr = np.ascontiguousarray(np.concatenate([dx, dy], axis=1).T, dtype=rd)             # (2k, n_win)
        self._dri = np.ascontiguousarray(np.concatenate([-dy, dx], axis=1).T, dtype=rd)

    def tile(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Distances of windows ``r0 .. r1-1`` (rows) against ``c0 .. c1-1``."""
        k = self.window
        fv = None if self.uniform else self.v
        nr, nc = r1 - r0, c1 - c0
        ext = nc + k - 1
        rows, cols = slice(r0, r1 + k - 1), slice(c0, c1 + k - 1)
        # one buffer [Re H | Im H | U] per row: a single pass of shifted adds
        # makes all three window sums (the k-1 spare columns of each part
        # absorb the shift across the part boundaries)
        buf = np.empty((nr + k - 1, 3 * ext), dtype=self.dtype)
        np.matmul(self._l1[rows], self._r1[:, cols], out=buf[:, :ext])
        np.matmul(self._l1[rows], self._r1i[:, cols], out=buf[:, ext:2 * ext])
        np.matmul(self._ul[rows], self._ur[:, cols], out=buf[:, 2 * ext:])
        win = diagonal_window_sum(buf, k, fv)              # (nr, 3*ext - k + 1)
        if self.uniform and self.v[0] != 1.0:
            win *= self.v[0]
        hr, hi, d = win[:, :nc], win[:, ext:ext + nc], win[:, 2 * ext:2 * ext + nc]
        hr += self._dl[r0:r1] @ self._dr[:, c0:c1]
        hi += self._dl[r0:r1] @ self._dri[:, c0:c1]
        np.multiply(hr, hr, out=hr)
        np.multiply(hi, hi, out=hi)
        hr += hi
        np.sqrt(hr, out=hr)
        d -= hr
        d += self.rho[r0:r1, None]
        d += self.rho[None, c0:c1]
        out = np.maximum(d, 0.0)       # rounding can dip just below zero
        return out

    def clip_window_range(self, clip: int):
        """(first, stop) window indices of one clip's valid windows."""
        lo = int(self.offsets[clip])
        return lo, max(lo, int(self.offsets[clip + 1]) - self.window + 1)


def windowed_distance(PA, PB, weights, window: int, *, up: int = 2, frame_weights=None,
                      dtype=np.float32, block: int = 1024):
    """Dense windowed distance grid between two clips, (FA-k+1, FB-k+1),
    computed with GEMMs in blocks of ``block`` rows."""
    eng = WindowedDistance([PA, PB], weights, window, up=up, frame_weights=frame_weights, dtype=dtype)
    ra, rb = eng.clip_window_range(0), eng.clip_window_range(1)
    out = np.empty((ra[1] - ra[0], rb[1] - rb[0]), dtype=eng.dtype)
    for r in range(ra[0], ra[1], block):
        stop = min(r + block, ra[1])
        out[r - ra[0]:stop - ra[0]] = eng.tile(r, stop, rb[0], rb[1])
    return out
