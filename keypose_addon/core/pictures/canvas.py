"""A float RGB canvas with the drawing primitives of the pictures.

Blender's bundled Python has neither matplotlib nor PIL, so everything is
drawn on float RGB arrays and returned as ``(H, W, 4)`` uint8 RGBA, rows
TOP TO BOTTOM (image convention, what ``png.write_png`` stores).
Primitives work on small patches (a point's stamp, a segment's bounding box)
or on whole-image vectorised splats; there are no per-pixel Python loops.
Text uses the 5x7 bitmap font of ``font5x7``.
"""
from __future__ import annotations

import numpy as np

from ..colours import BACKGROUND, OUTLINE, PLOT_BACKGROUND, TEXT
from . import font5x7

_RGB_CACHE: dict = {}


def _rgb(colour):
    """Any RGB(A) colour, 0..255 ints or 0..1 floats, as float 0..1 triple."""
    key = colour if isinstance(colour, tuple) else None
    if key is not None and key in _RGB_CACHE:
        return _RGB_CACHE[key]
    c = np.asarray(colour, dtype=np.float64).reshape(-1)[:3]
    if c.max() > 1.0 or np.issubdtype(np.asarray(colour).dtype, np.integer):
        c = c / 255.0
    c = c.astype(np.float32)
    if key is not None and len(_RGB_CACHE) < 4096:
        _RGB_CACHE[key] = c
    return c


_BACKGROUNDS: dict = {}


# -- canvas ----------------------------------------------------------------
class Canvas:
    """Float RGB image with 'over' compositing of coverage masks."""

    def __init__(self, width: int, height: int, background=BACKGROUND):
        self.w, self.h = int(width), int(height)
        self.rgb = np.empty((self.h, self.w, 3), dtype=np.float32)
        self.rgb[:] = _rgb(background)

    @classmethod
    def cached(cls, key, width, height, paint):
        """A canvas started from a cached copy of a static background that
        ``paint(canvas)`` draws once per key (the map's grid and frame)."""
        base = _BACKGROUNDS.get(key)
        if base is None:
            c = cls(width, height, PLOT_BACKGROUND)
            paint(c)
            if len(_BACKGROUNDS) > 16:
                _BACKGROUNDS.clear()
            base = _BACKGROUNDS[key] = c.rgb
        c = cls.__new__(cls)
        c.w, c.h = int(width), int(height)
        c.rgb = base.copy()
        return c

    # core compositing: coverage (h, w) patch at (x0, y0)
    def blend(self, x0: int, y0: int, coverage, colour, alpha: float = 1.0):
        cov = np.asarray(coverage, dtype=np.float32)
        ph, pw = cov.shape
        xa, ya = max(0, x0), max(0, y0)
        xb, yb = min(self.w, x0 + pw), min(self.h, y0 + ph)
        if xa >= xb or ya >= yb:
            return
        a = cov[ya - y0: yb - y0, xa - x0: xb - x0, None]
        if alpha != 1.0:
            a = a * np.float32(alpha)
        dst = self.rgb[ya:yb, xa:xb]
        dst += (_rgb(colour) - dst) * a

    def blend2(self, x0: int, y0: int, cov_a, colour_a, cov_b, colour_b):
        """Two layers at once: ``colour_a`` over the image with ``cov_a``,
        then ``colour_b`` with ``cov_b`` (same patch), one read and write."""
        ph, pw = cov_a.shape
        xa, ya = max(0, x0), max(0, y0)
        xb, yb = min(self.w, x0 + pw), min(self.h, y0 + ph)
        if xa >= xb or ya >= yb:
            return
        sl = (slice(ya - y0, yb - y0), slice(xa - x0, xb - x0))
        a, b = cov_a[sl][..., None], cov_b[sl][..., None]
        dst = self.rgb[ya:yb, xa:xb]
        mid = dst + (_rgb(colour_a) - dst) * a
        dst[...] = mid + (_rgb(colour_b) - mid) * b

    def fill_rect(self, x0, y0, x1, y1, colour, alpha: float = 1.0):
        x0, y0 = int(round(x0)), int(round(y0))
        x1, y1 = int(round(x1)), int(round(y1))
        if x1 <= x0 or y1 <= y0:
            return
        self.blend(x0, y0, np.ones((y1 - y0, x1 - x0), dtype=np.float32), colour, alpha)

    def rect_outline(self, x0, y0, x1, y1, colour, width: int = 1):
        self.fill_rect(x0, y0, x1, y0 + width, colour)
        self.fill_rect(x0, y1 - width, x1, y1, colour)
        self.fill_rect(x0, y0, x0 + width, y1, colour)
        self.fill_rect(x1 - width, y0, x1, y1, colour)

    def _disc_patch(self, cx, cy, r):
        pad = int(np.ceil(r)) + 2
        x0, y0 = int(np.floor(cx)) - pad, int(np.floor(cy)) - pad
        n = 2 * pad + 2
        ys = np.arange(y0, y0 + n, dtype=np.float32) + 0.5 - np.float32(cy)
        xs = np.arange(x0, x0 + n, dtype=np.float32) + 0.5 - np.float32(cx)
        d = np.sqrt(ys[:, None] ** 2 + xs[None, :] ** 2)
        return x0, y0, d

    _STAMPS: dict = {}

    def _disc_stamps(self, cx, cy, r, outline_width):
        """Coverage of a disc and of its inside-the-outline part, from a cache
        of stamps at 1/8 pixel sub-positions (maps redraw the same points on
        every hover)."""
        fx8, fy8 = int(round((cx - np.floor(cx)) * 8)), int(round((cy - np.floor(cy)) * 8))
        key = (round(float(r), 3), round(float(outline_width), 3), fx8, fy8)
        hit = Canvas._STAMPS.get(key)
        if hit is None:
            _, _, d = self._disc_patch(fx8 / 8.0, fy8 / 8.0, r)
            outer = np.clip(r + 0.5 - d, 0.0, 1.0).astype(np.float32)
            inner = np.clip(r - outline_width + 0.5 - d, 0.0, 1.0).astype(np.float32)
            if len(Canvas._STAMPS) > 20000:
                Canvas._STAMPS.clear()
            hit = Canvas._STAMPS[key] = (outer, inner)
        pad = int(np.ceil(r)) + 2
        return int(np.floor(cx)) - pad, int(np.floor(cy)) - pad, hit

    def disc(self, cx, cy, r, fill, outline=OUTLINE, outline_width: float = 1.0, alpha: float = 1.0):
        """Anti-aliased filled circle (centre in pixel units, pixel centres at
        +0.5) with an outline ring of ``outline_width`` pixels."""
        if outline is None or outline_width <= 0:
            outline, outline_width = fill, 0.0
        x0, y0, (outer, inner) = self._disc_stamps(cx, cy, r, outline_width)
        if alpha != 1.0:
            outer, inner = outer * np.float32(alpha), inner * np.float32(alpha)
        self.blend2(x0, y0, outer, outline, inner, fill)

    def ring(self, cx, cy, r, width, colour, alpha: float = 1.0):
        x0, y0, d = self._disc_patch(cx, cy, r + width)
        cov = np.clip(width / 2 + 0.5 - np.abs(d - r), 0.0, 1.0)
        self.blend(x0, y0, cov, colour, alpha)

    def polyline(self, points, width, colour, alpha: float = 1.0):
        """Anti-aliased thick polyline (points (n, 2) pixel coordinates): the
        coverage of every segment is merged with max before one blend, so
        joints are not painted twice."""
        pts = np.asarray(points, dtype=np.float32)
        if len(pts) < 2:
            return
        hw = width / 2.0
        lo = np.floor(pts.min(axis=0) - hw - 1).astype(int)
        hi = np.ceil(pts.max(axis=0) + hw + 2).astype(int)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, (self.w, self.h))
        if np.any(hi <= lo):
            return
        cov = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), dtype=np.float32)
        for a, b in zip(pts[:-1], pts[1:]):
            sa = np.floor(np.minimum(a, b) - hw - 1).astype(int)
            sb = np.ceil(np.maximum(a, b) + hw + 2).astype(int)
            sa = np.maximum(sa, lo)
            sb = np.minimum(sb, hi)
            if np.any(sb <= sa):
                continue
            ys = np.arange(sa[1], sb[1], dtype=np.float32) + 0.5
            xs = np.arange(sa[0], sb[0], dtype=np.float32) + 0.5
            px = xs[None, :] - a[0]
            py = ys[:, None] - a[1]
            ab = b - a
            den = float(ab @ ab)
            t = np.clip((px * ab[0] + py * ab[1]) / den, 0.0, 1.0) if den > 0 else np.zeros_like(px + py)
            d = np.sqrt((px - t * ab[0]) ** 2 + (py - t * ab[1]) ** 2)
            c = np.clip(hw + 0.5 - d, 0.0, 1.0)
            sub = cov[sa[1] - lo[1]: sb[1] - lo[1], sa[0] - lo[0]: sb[0] - lo[0]]
            np.maximum(sub, c, out=sub)
        self.blend(int(lo[0]), int(lo[1]), cov, colour, alpha)

    def splat_curves(self, points, colour, *, strength: float = 0.6, weights=None,
                     max_alpha: float = 1.0):
        """Draw many thin curves at once: ``points`` (m, n, 2) samples (at most
        about half a pixel apart) with ink ``weights`` (m*n,) are splatted
        bilinearly into a density image, turned into coverage
        ``max_alpha * (1 - exp(-strength * density))``: overlapping curves
        build up brightness instead of being drawn one by one."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2) - 0.5
        if not len(pts):
            return
        ink = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
        x0 = np.floor(pts[:, 0]).astype(np.int64)
        y0 = np.floor(pts[:, 1]).astype(np.int64)
        fx = pts[:, 0] - x0
        fy = pts[:, 1] - y0
        dens = np.zeros(self.w * self.h)
        for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                            (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            xx, yy = x0 + dx, y0 + dy
            ok = (xx >= 0) & (xx < self.w) & (yy >= 0) & (yy < self.h)
            dens += np.bincount(yy[ok] * self.w + xx[ok], weights=(wgt * ink)[ok], minlength=self.w * self.h)
        cov = max_alpha * (1.0 - np.exp(-strength * dens.reshape(self.h, self.w)))
        self.blend(0, 0, cov, colour)

    def text(self, x, y, text, colour=TEXT, *, scale: int = 1, anchor: str = "tl",
             halo=None, alpha: float = 1.0):
        """Bitmap text; ``anchor`` two letters: vertical t/m/b, horizontal
        l/c/r (e.g. ``"mc"`` centres on (x, y)).  ``halo`` draws a one-pixel
        dark surround first so labels stay readable over points.
        Returns the (x0, y0, x1, y1) box drawn."""
        mask = font5x7.text_mask(text, scale)
        th, tw = mask.shape
        vx, hx = anchor[0], anchor[1]
        x0 = int(round(x - {"l": 0, "c": tw / 2, "r": tw}[hx]))
        cap = font5x7.ASCENT * max(1, int(scale))      # centre / bottom on the letters, not descenders
        y0 = int(round(y - {"t": 0, "m": cap / 2, "b": cap}[vx]))
        if halo is not None:
            pad = np.zeros((th + 2, tw + 2), dtype=bool)
            for dy in range(3):
                for dx in range(3):
                    pad[dy:dy + th, dx:dx + tw] |= mask
            self.blend(x0 - 1, y0 - 1, pad.astype(np.float32), halo, alpha * 0.85)
        self.blend(x0, y0, mask.astype(np.float32), colour, alpha)
        return (x0, y0, x0 + tw, y0 + th)

    def to_rgba(self) -> np.ndarray:
        # compositing keeps values in [0, 1] (convex combinations of colours
        # in [0, 1]), so no clip is needed before the cast
        tmp = self.rgb * np.float32(255.0)
        tmp += np.float32(0.5)
        out = np.empty((self.h, self.w, 4), dtype=np.uint8)
        np.copyto(out[..., :3], tmp, casting="unsafe")
        out[..., 3] = 255
        return out


def _font_scale(size: int) -> int:
    return max(1, int(size) // 384)

