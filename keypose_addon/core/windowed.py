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
cancels in ``uA - uB``.)  So per block: three GEMMs of per-frame factors
(real arithmetic: Re H, Im H, U), a window sum along diagonals (log2(k)
shifted adds), two small GEMMs of the window centroid paths (inner 2k) and
a few elementwise operations.  With ``stride`` q > 1 only every q-th window
of each clip is compared and each window's k frames are stacked into one
GEMM row (``WindowedDistance``): the same sums, on 1/q^2 of the grid.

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


# Windowed distances at or above this mark invalid windows in tiles computed
# with ``clamp=False`` (the scan); with ``clamp=True`` they are ``inf``.
INVALID = 1e30


class Workspace:
    """Reusable scratch arrays.  Fresh multi-megabyte numpy arrays are new
    memory mappings, and first-touch page faults cost more than the
    arithmetic on them (several times more inside a VM); the blockwise scan
    reuses one workspace per thread instead."""

    def __init__(self):
        self._flat = {}

    def get(self, name, shape, dtype):
        dtype = np.dtype(dtype)
        need = int(np.prod(shape))
        flat = self._flat.get(name)
        if flat is None or flat.dtype != dtype or flat.size < need:
            flat = np.empty(max(need, 1), dtype=dtype)
            self._flat[name] = flat
        return flat[:need].reshape(shape)


def diagonal_window_sum(X, window: int, frame_weights=None, *, out=None, work=None):
    """``out[r, c] = sum_t v_t X[r+t, c+t]`` for ``t < k``; X is
    (n+k-1, m+k-1), out (n, m).  Uniform weights: binary doubling,
    about log2(k) + popcount(k) shifted adds; otherwise k adds.  ``out`` and
    ``work`` (a ``Workspace``) avoid allocations."""
    k = int(window)
    n, m = X.shape[0] - k + 1, X.shape[1] - k + 1
    if out is None:
        out = np.empty((n, m), dtype=X.dtype)
    if frame_weights is not None:
        v = np.asarray(frame_weights, dtype=X.dtype)
        np.multiply(X[:n, :m], v[0], out=out)
        tmp = (work or Workspace()).get("dws_t", (n, m), X.dtype)
        for t in range(1, k):
            np.multiply(X[t:t + n, t:t + m], v[t], out=tmp)
            out += tmp
        return out
    work = work or Workspace()
    if k == 1:
        np.copyto(out, X)
        return out
    # doubling: part[r, c] = sum over ``span`` consecutive diagonal entries;
    # the set bits of k pick the pieces.  The first piece is not copied: it
    # is added to the second straight into ``out`` (for a power of two, the
    # last doubling step writes into ``out``).
    pending = None
    part, span, pos, rest = X, 1, 0, k
    while True:
        if rest & 1:
            piece = part[pos:pos + n, pos:pos + m]
            if pending is None:
                pending = piece
            elif pending is not out:
                np.add(pending, piece, out=out)
                pending = out
            else:
                out += piece
            pos += span
        rest >>= 1
        if not rest:
            break
        if rest == 1 and pending is None:        # k is a power of two: last step into out
            np.add(part[:n, :m], part[span:span + n, span:span + m], out=out)
            return out
        rows, cols = part.shape[0] - span, part.shape[1] - span
        nxt = work.get(f"dws_{span}", (rows, cols), X.dtype)    # one buffer per level: pending may view one
        np.add(part[:-span, :-span], part[span:, span:], out=nxt)
        part, span = nxt, span * 2
    if pending is not out:
        np.copyto(out, pending)
    return out


class WindowedDistance:
    """Windowed distances between all windows of a list of clips, computed
    blockwise.  Clips are concatenated into one frame sequence, each clip
    starting at a multiple of ``stride`` and followed by at least
    ``separation`` groups of ``stride`` padding frames.  Only windows that
    start every ``stride`` frames of a clip are compared (the *lattice*);
    ``tile`` indices, ``n_windows``, ``valid``, ``clip_of_window`` and
    ``frame_of_window`` (first row of the window in its clip) are per lattice
    window.  Windows that leave their clip are invalid (distance ``inf``).

    Two ways to the window sums.  ``stride=1`` (every window): per-frame
    GEMMs (inner J or 2J) and the sums along diagonals by shifted adds
    (``diagonal_window_sum``).  ``stride`` q > 1: consecutive lattice
    windows overlap, so each window's k frames are stacked side by side into
    one factor row (inner k*2J plus the centroid-path and energy terms), and
    three GEMMs give the finished sums on 1/q^2 of the frame-pair grid; the
    elementwise work left is |A + iB| and one subtraction.

    ``tile(r0, r1, c0, c1)`` returns the (r1-r0, c1-c0) block of distances
    (weighted sums, see the module docstring) as ``dtype``."""

    def __init__(self, clips, weights, window: int, *, up: int = 2, frame_weights=None,
                 dtype=np.float32, stride: int = 1, separation: int = 1):
        # Over 80 lines: every per-window table the tiles read (lattice, centroids,
        # folded weights, clip bookkeeping) is built once here, in dependency order.
        self.window = k = int(window)
        self.v = window_weights(k, frame_weights)
        self.uniform = frame_weights is None or bool(np.all(self.v == self.v[0]))
        q = max(1, min(int(stride), k))
        self.stride = q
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
        self.total_weight = float(self.v.sum() * weights.sum())
        lengths = np.array([c.shape[0] for c in clips], dtype=np.int64)
        self.lengths = lengths
        padded = (-(-lengths // q) + max(0, int(separation))) * q
        self.offsets = np.concatenate([[0], np.cumsum(padded)]).astype(np.int64)   # frame offsets
        span = int(self.offsets[-1])
        # spare zero frames at the end: a tile reads k frames past its last window
        n = span + k + q
        self.n_frames = int(lengths.sum())
        clip_of_frame = np.full(n, -1, dtype=np.int64)
        frame_in_clip = np.zeros(n, dtype=np.int64)
        real = np.zeros(n, dtype=bool)
        for c, (off, length) in enumerate(zip(self.offsets[:-1], lengths)):
            clip_of_frame[off:off + length] = c
            frame_in_clip[off:off + length] = np.arange(length)
            real[off:off + length] = True

        # Joints with zero weight contribute nothing: drop them from the GEMMs.
        keep = weights > 0
        w = weights[keep]
        wj = w.sum()
        P = np.zeros((n, int(keep.sum()), 3))
        P[real] = np.concatenate(clips, axis=0)[:, keep, :]
        a, b = floor_axes(up)
        z = P[..., a] + 1j * P[..., b]
        c = (z @ w) / wj                       # per-frame weighted centroid
        zb = z - c[:, None]                    # body relative to it
        u = P[..., self.up]
        u = u - u[real].mean(axis=0)[None, :] if real.any() else u   # per-joint mean height removed
        u[~real] = 0.0
        frame_energy = (np.abs(zb) ** 2 + u * u) @ w      # (n,)

        # the lattice: windows starting at frames 0, q, 2q, ... of the layout;
        # start g is valid if rows g .. g+k-1 are in one clip
        n_lat = span // q
        lat = np.arange(n_lat) * q
        last = lat + k - 1
        valid = real[lat] & real[last] & (clip_of_frame[lat] == clip_of_frame[last])
        v = self.v
        frames = lat[:, None] + np.arange(k)[None, :]                # (n_lat, k)
        cw = c[frames]
        cbar = cw @ v / v.sum()
        dev = cw - cbar[:, None]                                      # centroid path in window
        rho = frame_energy[frames] @ v + wj * ((np.abs(dev) ** 2) @ v)
        self.n_windows = n_lat
        self.valid = valid
        self.clip_of_window = np.where(valid, clip_of_frame[lat], -1)
        self.frame_of_window = frame_in_clip[lat]
        rho = np.where(valid, rho, np.inf)
        self.rho = rho.astype(self.dtype)

        # GEMM factors, real arithmetic (complex GEMMs and complex elementwise
        # operations are several times slower in numpy): with z' = x + iy,
        # Re H = L1 . [x; y], Im H = L1 . [-y; x].  The factor 2 of
        # "-2 sqrt(A^2 + B^2)" and "-2 sum uA uB" is folded into the left
        # factors.
        rd = self.dtype
        x, y = zb.real, zb.imag
        l1 = np.concatenate([2 * x * w, 2 * y * w], axis=1)
        r1 = np.concatenate([x, y], axis=1)
        r1i = np.concatenate([-y, x], axis=1)
        ul, ur = -2.0 * u * w, u
        dx, dy = dev.real, dev.imag                                                              # (n_lat, k)
        dl = np.concatenate([2 * wj * dx * v, 2 * wj * dy * v], axis=1)
        dr = np.concatenate([dx, dy], axis=1).T                                                 # (2k, n_lat)
        dri = np.concatenate([-dy, dx], axis=1).T
        self._stacked = q > 1
        if self._stacked:
            # Windows every q frames overlap (k > q): stack all k frames of
            # each window side by side (frame weights folded in), and append
            # the centroid-path terms (2k) and, for U, the window energies
            # [rho_i, 1] . [1, rho_s]: one GEMM per part gives the whole
            # window sum, no shifted adds, no corrections afterwards.
            def stack(f, weighted):            # (n, d) -> (n_lat, k d): frame t of the window at t d .. t d + d
                rows = f[frames]
                if weighted:
                    rows = rows * v[None, :, None]
                return rows.reshape(n_lat, -1)

            # invalid windows get a huge (finite: no inf * 0) energy, so their
            # rows and columns come out >= INVALID without a masking pass
            rho0 = np.where(valid, rho, 2.0 * INVALID)
            ones = np.ones((n_lat, 1))
            self._lh = np.ascontiguousarray(np.concatenate([stack(l1, True), dl], axis=1), dtype=rd)
            self._rh = np.ascontiguousarray(np.concatenate([stack(r1, False), dr.T], axis=1).T, dtype=rd)
            self._rhi = np.ascontiguousarray(np.concatenate([stack(r1i, False), dri.T], axis=1).T, dtype=rd)
            self._lu = np.ascontiguousarray(np.concatenate([stack(ul, True), rho0[:, None], ones], axis=1),
                                            dtype=rd)
            self._ru = np.ascontiguousarray(np.concatenate([stack(ur, False), ones, rho0[:, None]], axis=1).T,
                                            dtype=rd)
            self._invalid = np.flatnonzero(~self.valid)
        else:
            self._l1 = np.ascontiguousarray(l1, dtype=rd)              # (n, 2J')
            self._r1 = np.ascontiguousarray(r1.T, dtype=rd)            # (2J', n)
            self._r1i = np.ascontiguousarray(r1i.T, dtype=rd)
            self._ul = np.ascontiguousarray(ul, dtype=rd)              # (n, J')
            self._ur = np.ascontiguousarray(ur.T, dtype=rd)
            self._dl = np.ascontiguousarray(dl, dtype=rd)
            self._dr = np.ascontiguousarray(dr, dtype=rd)
            self._dri = np.ascontiguousarray(dri, dtype=rd)

    _FACTORS = ("_lh", "_rh", "_rhi", "_lu", "_ru", "_l1", "_r1", "_r1i", "_ul", "_ur", "_dl", "_dr", "_dri")

    def release(self):
        """Drop the GEMM factors (on an hour of capture a few hundred MB) once
        the scan is done; the lattice (``n_windows``, ``clip_of_window``,
        ``frame_of_window``, ``valid``) stays, distances can no longer be asked."""
        for name in self._FACTORS:
            if hasattr(self, name):
                setattr(self, name, None)
        self._flat = {}

    # The matrix products of a tile live in these helpers alone, so the
    # benchmark's "bare GEMMs" (tools/bench_graph.py) issue exactly them.
    def _stacked_products(self, r0, r1, c0, c1, work, out):
        """A stacked tile's three GEMMs: ``[Re H | Im H]`` into a scratch
        buffer (returned), U into ``out``."""
        nr, nc = r1 - r0, c1 - c0
        h = work.get("h2", (nr, 2 * nc), self.dtype)
        np.matmul(self._lh[r0:r1], self._rh[:, c0:c1], out=h[:, :nc])
        np.matmul(self._lh[r0:r1], self._rhi[:, c0:c1], out=h[:, nc:])
        np.matmul(self._lu[r0:r1], self._ru[:, c0:c1], out=out)
        return h

    def _frame_products(self, r0, r1, c0, c1, work):
        """The per-frame GEMMs of a stride-1 tile: one buffer ``[Re H | Im H
        | U]`` with ``k - 1`` spare rows and columns per part; returns it
        and the width of a part."""
        k = self.window
        ext = c1 - c0 + k - 1
        rows, cols = slice(r0, r1 + k - 1), slice(c0, c1 + k - 1)
        buf = work.get("buf", (r1 - r0 + k - 1, 3 * ext), self.dtype)
        np.matmul(self._l1[rows], self._r1[:, cols], out=buf[:, :ext])
        np.matmul(self._l1[rows], self._r1i[:, cols], out=buf[:, ext:2 * ext])
        np.matmul(self._ul[rows], self._ur[:, cols], out=buf[:, 2 * ext:])
        return buf, ext

    def _centroid_product(self, r0, r1, c0, c1, right, out):
        """One centroid-path GEMM of a stride-1 tile (``right``: ``_dr`` or ``_dri``)."""
        return np.matmul(self._dl[r0:r1], right[:, c0:c1], out=out)

    def _tile_stacked(self, r0, r1, c0, c1, out, work, clamp):
        nr, nc = r1 - r0, c1 - c0
        if out is None:
            out = np.empty((nr, nc), dtype=self.dtype)
        h = self._stacked_products(r0, r1, c0, c1, work, out)
        np.square(h, out=h)
        hr = h[:, :nc]
        hr += h[:, nc:]
        np.sqrt(hr, out=hr)
        out -= hr
        if clamp:                   # the public contract: invalid = inf, no rounding below zero
            if len(self._invalid):
                bad = self._invalid
                rows = bad[(bad >= r0) & (bad < r1)] - r0
                cols = bad[(bad >= c0) & (bad < c1)] - c0
                if len(rows):
                    out[rows] = np.inf
                if len(cols):
                    out[:, cols] = np.inf
            np.maximum(out, 0.0, out=out)
        return out

    def tile(self, r0: int, r1: int, c0: int, c1: int, *, out=None, work=None, clamp=True) -> np.ndarray:
        """Distances of lattice windows ``r0 .. r1-1`` (rows) against
        ``c0 .. c1-1``, into ``out`` ((r1-r0, c1-c0), may be a view) if given;
        ``work``: a ``Workspace`` to reuse scratch memory between calls;
        ``clamp``: clip float rounding below zero and set invalid windows to
        ``inf`` (the scan skips both: there invalid windows are ``>= INVALID``)."""
        work = work or Workspace()
        if self._stacked:
            return self._tile_stacked(r0, r1, c0, c1, out, work, clamp)
        k = self.window
        fv = None if self.uniform else self.v
        nr, nc = r1 - r0, c1 - c0
        # one buffer [Re H | Im H | U] per row: a single pass of shifted adds
        # makes all three window sums (the k-1 spare columns of each part
        # absorb the shift across the part boundaries)
        buf, ext = self._frame_products(r0, r1, c0, c1, work)
        win = diagonal_window_sum(buf, k, fv, out=work.get("win", (nr, 3 * ext - k + 1), self.dtype), work=work)
        if self.uniform and self.v[0] != 1.0:
            win *= self.v[0]
        hr, hi, d = win[:, :nc], win[:, ext:ext + nc], win[:, 2 * ext:2 * ext + nc]
        corr = work.get("corr", (nr, nc), self.dtype)
        hr += self._centroid_product(r0, r1, c0, c1, self._dr, corr)
        hi += self._centroid_product(r0, r1, c0, c1, self._dri, corr)
        np.multiply(hr, hr, out=hr)
        np.multiply(hi, hi, out=hi)
        hr += hi
        np.sqrt(hr, out=hr)
        if out is None:
            out = np.empty((nr, nc), dtype=self.dtype)
        np.subtract(d, hr, out=out)
        out += self.rho[r0:r1, None]
        out += self.rho[None, c0:c1]
        if clamp:
            np.maximum(out, 0.0, out=out)       # rounding can dip just below zero
        return out

    def clip_window_range(self, clip: int):
        """(first, stop) lattice indices of one clip's windows (all valid)."""
        lo = int(self.offsets[clip]) // self.stride
        count = max(0, -(-(int(self.lengths[clip]) - self.window + 1) // self.stride))
        return lo, lo + count

def windowed_distance(PA, PB, weights, window: int, *, up: int = 2, frame_weights=None,
                      dtype=np.float32, block: int = 1024, stride: int = 1):
    """Dense windowed distance grid between two clips, (FA-k+1, FB-k+1),
    computed with GEMMs in blocks of ``block`` rows; with ``stride`` q only
    the windows starting at rows 0, q, 2q, ... (the ``[::q, ::q]`` part)."""
    eng = WindowedDistance([PA, PB], weights, window, up=up, frame_weights=frame_weights, dtype=dtype,
                           stride=stride)
    ra, rb = eng.clip_window_range(0), eng.clip_window_range(1)
    out = np.empty((ra[1] - ra[0], rb[1] - rb[0]), dtype=eng.dtype)
    for r in range(ra[0], ra[1], block):
        stop = min(r + block, ra[1])
        out[r - ra[0]:stop - ra[0]] = eng.tile(r, stop, rb[0], rb[1])
    return out
