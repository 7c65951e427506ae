"""Pure-numpy pictures for the sidebar: the latent map and the motion graph.

Blender's bundled Python has neither matplotlib nor PIL, so everything is
drawn here on float RGB arrays and returned as ``(H, W, 4)`` uint8 RGBA,
rows TOP TO BOTTOM (image convention, what ``write_png`` stores).  Blender
images are stored bottom to top: ``to_blender_pixels`` flips and converts.

Drawing primitives work on small patches (a point's stamp, a segment's
bounding box) or on whole-image vectorised splats; there are no per-pixel
Python loops.  Text uses the 5x7 bitmap font of ``font5x7``.
"""
from __future__ import annotations

import colorsys
import struct
import zlib
from collections import Counter

import numpy as np

from . import font5x7

# -- colours ----------------------------------------------------------------
# Qualitative palette for key-pose types, tuned for a dark background: the
# first eight differ in hue and stay clearly apart in lightness from the
# background and the grey used for unreachable poses.
TYPE_PALETTE = (
    (79, 155, 255),    # blue
    (255, 150, 40),    # orange
    (60, 200, 90),     # green
    (240, 70, 80),     # red
    (175, 125, 255),   # violet
    (245, 220, 60),    # yellow
    (60, 220, 230),    # cyan
    (255, 120, 200),   # pink
    (180, 125, 75),    # brown
    (185, 235, 120),   # lime
    (150, 150, 40),    # olive
    (255, 185, 150),   # salmon
)
BACKGROUND = (40, 40, 40)         # Blender's default editor grey
PLOT_BACKGROUND = (29, 29, 29)
GRID = (46, 46, 46)
TEXT = (225, 225, 225)
TEXT_DIM = (150, 150, 150)
UNREACHABLE = (85, 85, 85)
OUTLINE = (15, 15, 15)
START = (110, 240, 130)
END = (255, 95, 95)
SEQUENCE = (255, 255, 255)
PATH = (255, 215, 70)
TRANSITION = (120, 170, 255)


def type_colour(db_types, type_name):
    """RGB (0..255) of a type: its position in the database's sorted type
    list picks the palette entry, so every map of one database agrees."""
    types = list(db_types)
    i = types.index(type_name) if type_name in types else len(types)
    if i < len(TYPE_PALETTE):
        return TYPE_PALETTE[i]
    # beyond the palette: golden-ratio hues, mid lightness
    h = (0.13 + 0.61803398875 * i) % 1.0
    r, g, b = colorsys.hls_to_rgb(h, 0.62, 0.75)
    return (int(r * 255), int(g * 255), int(b * 255))


def result_colours(n: int):
    """``n`` distinct RGBA colours (floats 0..1) for ranked query results
    (nearby postures, target matches): evenly spaced saturated hues, rank 0
    first.  render_map draws them as rings around the matched key poses."""
    out = []
    for i in range(int(n)):
        h = (0.0 + i / max(n, 1)) % 1.0
        r, g, b = colorsys.hsv_to_rgb(h, 0.8, 1.0)
        out.append((round(r, 4), round(g, 4), round(b, 4), 1.0))
    return out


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


# -- the latent map ----------------------------------------------------------
def _as_set(x):
    if x is None:
        return set()
    if np.ndim(x) == 0:
        return {int(x)}
    return {int(i) for i in x}


def _highlight_items(highlights):
    """{key pose: (colour, label)} from a mapping key pose -> colour, or from
    query results (objects with .key_pose, .colour, .rank)."""
    out = {}
    if highlights is None:
        return out
    if isinstance(highlights, dict):
        for k, colour in highlights.items():
            out[int(k)] = (colour, "")
        return out
    for item in highlights:
        k = int(getattr(item, "key_pose", -1))
        if k >= 0 and k not in out:
            out[k] = (item.colour, str(int(getattr(item, "rank", 0)) + 1))
    return out


def _reachable_mask(reachable, n_key_poses):
    if reachable is None:
        return np.ones(n_key_poses, dtype=bool)
    if hasattr(reachable, "key_pose_edge"):          # a MotionGraph
        reachable = np.asarray(reachable.key_pose_edge) >= 0
    r = np.asarray(reachable)
    if r.dtype == bool and r.shape == (n_key_poses,):
        return r
    mask = np.zeros(n_key_poses, dtype=bool)
    idx = np.asarray(list(_as_set(reachable)), dtype=np.int64)
    mask[idx[(idx >= 0) & (idx < n_key_poses)]] = True
    return mask


def render_map(latent_map, db, *, size: int = 512, start=None, end=None, sequence=(), hover=None,
               reachable=None, highlights=None, title=None, legend: bool = True, view=None,
               suggestions=None) -> np.ndarray:
    """The latent map as an ``(size, size, 4)`` uint8 RGBA image (rows top to
    bottom; ``latent_map.coords`` * size are the pixel positions).

    Points are coloured by key-pose type (legend with type names and
    counts); ``start`` / ``end`` (key-pose indices) get a green / red ring
    labelled S / E, ``sequence`` (key-pose indices, in order) white rings
    numbered 1.., ``hover`` a bigger point with its label; key poses not in
    ``reachable`` (bool mask over db.key_poses, indices, or a MotionGraph:
    its key poses lost to pruning; None = all) are drawn grey.  ``highlights``: {key pose: colour} or the results of
    latent.nearby_postures / postures_for_target (rings in their colours,
    numbered by rank).  ``size`` is clamped to 256..1024.  ``view``: a
    ``latent.MapView``, the part of the map to show (zoomed in, points keep
    their size and spread apart); None = the whole map.  ``suggestions``:
    ``[(u, v, type), ...]`` in map coordinates, drawn as hollow rings in the
    type's colour (grey for a type not on the map), under the key poses."""
    size = int(np.clip(int(size), 256, 1024))
    fs = _font_scale(size)
    def paint_grid(c):
        # frame and a faint grid (the axes of an MDS map have no units; the
        # grid only helps the eye judge distances)
        for t in np.linspace(0.0, 1.0, 9)[1:-1]:
            p = int(round(t * size))
            c.fill_rect(p, 0, p + 1, size, GRID)
            c.fill_rect(0, p, size, p + 1, GRID)
        c.rect_outline(0, 0, size, size, BACKGROUND, width=max(1, size // 256))

    cv = Canvas.cached(("map", size), size, size, paint_grid)

    n_kp = len(db.key_poses)
    types_all = db.types
    coords = np.asarray(latent_map.coords, dtype=np.float64).reshape(-1, 2)
    kps = np.asarray(latent_map.key_poses, dtype=np.int64)
    zoom = 1.0
    if view is not None and view.size < 1.0:
        zoom = view.zoom
        coords = np.column_stack(view.to_image(coords[:, 0], coords[:, 1]))
    coords = coords * size
    reach = _reachable_mask(reachable, n_kp)
    r = max(3.5, size / 80.0)
    ow = max(1.0, r / 4.0)
    if zoom > 1.0:
        # only what the view shows (a point just outside may still show its rim)
        inside = np.all((coords > -2 * r) & (coords < size + 2 * r), axis=1)
        coords, kps = coords[inside], kps[inside]
        types_of = [t for t, ok in zip(latent_map.types, inside) if ok]
    else:
        types_of = list(latent_map.types)

    legend_box = _legend_layout(cv, latent_map, types_all, coords, fs) if legend else None
    if legend_box is not None:
        _legend_panel(cv, legend_box)

    if suggestions:
        sug = np.array([(u, v) for u, v, _t in suggestions], dtype=np.float64).reshape(-1, 2)
        if view is not None and view.size < 1.0:
            sug = np.column_stack(view.to_image(sug[:, 0], sug[:, 1]))
        for (x, y), (_u, _v, kind) in zip(sug * size, suggestions):
            colour = type_colour(types_all, kind) if kind in types_all else UNREACHABLE
            cv.ring(x, y, r, max(1.0, r / 3.0), colour)

    # reachable first, then the lost ones on top: MDS puts near-identical
    # postures a few pixels apart, so a lost pose drawn underneath vanished
    # under its reachable twins and the user could not see it was lost; its
    # smaller (0.8 r) grey disc on top leaves a rim of the twin's colour.
    order = sorted(range(len(kps)), key=lambda i: (not bool(reach[kps[i]]), i))
    for i in order:
        k = kps[i]
        x, y = coords[i]
        if reach[k]:
            cv.disc(x, y, r, type_colour(types_all, types_of[i]), OUTLINE, ow)
        else:
            cv.disc(x, y, r * 0.8, UNREACHABLE, OUTLINE, ow)

    pos = {int(k): coords[i] for i, k in enumerate(kps)}
    ring_w = max(1.5, r / 2.5)
    labels = {}

    def add_label(k, text, colour):
        labels.setdefault(k, []).append((text, colour))

    for rank_k, (colour, lab) in _highlight_items(highlights).items():
        if rank_k in pos:
            x, y = pos[rank_k]
            cv.ring(x, y, r + ring_w * 1.2, ring_w, colour)
            if lab:
                add_label(rank_k, lab, _rgb(colour))
    for n, k in enumerate(list(sequence)):
        k = int(k)
        if k in pos:
            x, y = pos[k]
            cv.ring(x, y, r + ring_w * 1.4, ring_w, SEQUENCE)
            add_label(k, str(n + 1), _rgb(SEQUENCE))
    for k, colour, lab in ((start, START, "S"), (end, END, "E")):
        if k is not None and int(k) in pos:
            x, y = pos[int(k)]
            cv.ring(x, y, r + ring_w * 1.4, ring_w * 1.2, colour)
            add_label(int(k), lab, _rgb(colour))
    for k, items in labels.items():
        x, y = pos[k]
        lx = x + r + ring_w * 2.5
        ly = y - r - ring_w * 2
        for text, colour in items:
            box = cv.text(lx, ly, text, colour, scale=fs + 1 if size >= 512 else fs,
                          anchor="ml", halo=OUTLINE)
            lx = box[2] + 3 * fs

    if title is None:
        kind = ", ".join(latent_map.map_types) if getattr(latent_map, "map_types", None) else "all types"
        title = f"{kind}: {len(latent_map.key_poses)} key poses, stress {latent_map.stress:.2f}"
        if zoom > 1.0:
            title += f", zoom {zoom:.1f}x ({len(kps)} in view)"
    if title:
        cv.text(4 * fs + 2, 4 * fs + 2, title, TEXT_DIM, scale=fs, halo=OUTLINE)
    if legend_box is not None:
        _legend_entries(cv, legend_box, types_all, fs)

    if hover is not None and int(hover) in pos:
        k = int(hover)
        x, y = pos[k]
        colour = type_colour(types_all, db.key_poses[k].type) if reach[k] else UNREACHABLE
        cv.disc(x, y, r * 1.6, colour, (255, 255, 255), max(1.5, ow * 1.5))
        _tooltip(cv, x, y, r, _hover_lines(db, k, reach[k]), fs)
    return cv.to_rgba()


def _hover_lines(db, k, reachable):
    kp = db.key_poses[k]
    clip = db.clips[kp.clip]
    first = kp.label or kp.type or "(no type)"
    if not reachable:
        first += " (unreachable)"
    return [first, f"{clip.name} @{kp.frame + clip.first_frame}"]


def _tooltip(cv, x, y, r, lines, fs):
    """A dark box with one or two lines next to a point, kept inside the
    image (long lines are cut with '~')."""
    size = cv.w
    pad = 3 * fs
    max_chars = max(4, (size - 2 * pad - 4) // (font5x7.ADVANCE * fs))
    lines = [t if len(t) <= max_chars else t[:max_chars - 1] + "~" for t in lines]
    tw = max(font5x7.text_size(t, fs)[0] for t in lines)
    lh = (font5x7.HEIGHT + 1) * fs
    bw, bh = tw + 2 * pad, lh * len(lines) + 2 * pad - fs
    tx = x + r * 2
    if tx + bw > size - 2:
        tx = x - r * 2 - bw
    tx = float(np.clip(tx, 2, size - 2 - bw))
    ty = y + r * 2
    if ty + bh > size - 2:
        ty = y - r * 2 - bh
    ty = float(np.clip(ty, 2, size - 2 - bh))
    cv.fill_rect(tx, ty, tx + bw, ty + bh, (8, 8, 8), 0.9)
    cv.rect_outline(int(tx), int(ty), int(tx + bw), int(ty + bh), (90, 90, 90))
    for i, t in enumerate(lines):
        cv.text(tx + pad, ty + pad + i * lh, t, TEXT if i == 0 else TEXT_DIM, scale=fs)


def _legend_layout(cv, latent_map, types_all, coords, fs):
    """Where the legend goes: the corner whose box covers the fewest points
    (the title sits top left).  Returns the box and its entries."""
    counts = Counter(latent_map.types)
    present = [t for t in types_all if t in counts]
    if not present:
        return None
    entries = [(t, f"{t or '(no type)'} {counts[t]}") for t in present]
    line_h = (font5x7.HEIGHT + 3) * fs
    dot = 3.0 * fs + 0.5
    tw = max(font5x7.text_size(e, fs)[0] for _, e in entries)
    pad = 4 * fs
    bw = pad * 2 + dot * 2 + 4 * fs + tw
    bh = pad * 2 + line_h * len(entries) - 3 * fs
    size = cv.w
    top = 16 * fs
    corners = {"br": (size - bw - 4, size - bh - 4), "tr": (size - bw - 4, top),
               "bl": (4, size - bh - 4), "tl": (4, top + 8 * fs)}

    def covered(x0, y0):
        inside = ((coords[:, 0] > x0 - 6) & (coords[:, 0] < x0 + bw + 6)
                  & (coords[:, 1] > y0 - 6) & (coords[:, 1] < y0 + bh + 6))
        return int(inside.sum())

    name = min(corners, key=lambda c: (covered(*corners[c]), ["br", "tr", "bl", "tl"].index(c)))
    x0, y0 = corners[name]
    return dict(x0=x0, y0=y0, bw=bw, bh=bh, pad=pad, dot=dot, line_h=line_h, entries=entries)


def _legend_panel(cv, box):
    # drawn UNDER the points: a point in the corner stays visible and pickable
    x0, y0, bw, bh = box["x0"], box["y0"], box["bw"], box["bh"]
    cv.fill_rect(x0, y0, x0 + bw, y0 + bh, (14, 14, 14), 0.8)
    cv.rect_outline(int(x0), int(y0), int(x0 + bw), int(y0 + bh), (70, 70, 70))


def _legend_entries(cv, box, types_all, fs):
    # drawn OVER the points, with a dark halo so the names stay readable
    x0, y0, pad, dot = box["x0"], box["y0"], box["pad"], box["dot"]
    for i, (t, e) in enumerate(box["entries"]):
        cy = y0 + pad + i * box["line_h"] + font5x7.ASCENT * fs / 2
        cv.disc(x0 + pad + dot, cy, dot, type_colour(types_all, t), OUTLINE, 1.0)
        cv.text(x0 + pad + dot * 2 + 4 * fs, cy, e, TEXT, scale=fs, anchor="ml", halo=OUTLINE)


# -- the motion graph picture ---------------------------------------------------
def _path_pieces(path, graph):
    """What a path plays, as ``("clip", c, f0, f1)`` and
    ``("transition", clip_a, frame_a, clip_b, frame_b)`` pieces in play
    order, and its stops ``[(clip, frame)]`` (start, intermediate key poses,
    end).  ``path``: a search.PathResult (its ``segments`` give the frames
    really played), a list of them (plan_sequence), or edge indices."""
    if path is None:
        return [], []
    items = [path] if hasattr(path, "edges") or hasattr(path, "segments") else list(path)
    if not items:
        return [], []
    if not (hasattr(items[0], "edges") or hasattr(items[0], "segments")):
        return _edge_pieces([int(e) for e in items], graph)
    pieces, stops = [], []
    for res in items:
        segs = getattr(res, "segments", None)
        if segs:
            part = []
            for sg in segs:
                if getattr(sg, "kind", "clip") == "transition":
                    part.append(("transition", int(sg.clip), int(sg.start), int(sg.to_clip), int(sg.to_end)))
                else:
                    part.append(("clip", int(sg.clip), int(sg.start), int(sg.end)))
            part_stops = [_piece_start(part[0]), _piece_end(part[-1])]
        else:
            part, part_stops = _edge_pieces([int(e) for e in np.asarray(res.edges).reshape(-1)], graph)
        if not part:
            continue
        pieces += part
        stops += part_stops if not stops else part_stops[1:]
    return pieces, stops


def _piece_start(p):
    return (p[1], p[2])


def _piece_end(p):
    return (p[1], p[3]) if p[0] == "clip" else (p[3], p[4])


def _edge_pieces(edges, graph):
    pieces = []
    for e in edges:
        if int(graph.edge_kind[e]) == 0:
            pieces.append(("clip", int(graph.edge_clip[e]), int(graph.edge_start[e]), int(graph.edge_end[e])))
        else:
            pieces.append(("transition", int(graph.edge_clip[e]), int(graph.edge_start[e]),
                           int(graph.edge_to_clip[e]), int(graph.edge_to_frame[e]) + 1))
    if not pieces:
        return [], []
    return pieces, [_piece_start(pieces[0]), _piece_end(pieces[-1])]


def _short_names(names):
    """Clip labels without the prefix they all share (``dataset-1_...``)."""
    names = list(names)
    if len(names) > 1:
        prefix = names[0]
        for n in names[1:]:
            while not n.startswith(prefix):
                prefix = prefix[:-1]
        cut = max(prefix.rfind("_"), prefix.rfind("-"), prefix.rfind(" "))
        if cut > 0:
            names = [n[cut + 1:] or n for n in names]
    return names


def _bezier(p0, p1, ctrl, n):
    """(m, n, 2) samples of m quadratic Bezier curves (p0, ctrl, p1: (m, 2))."""
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    p0, p1, ctrl = (np.asarray(a, dtype=np.float64)[:, None, :] for a in (p0, p1, ctrl))
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * ctrl + t ** 2 * p1


def render_graph(graph, db, *, size=(1024, 512), path=None, title=None) -> np.ndarray:
    """The motion graph beside the map: one horizontal bar per clip (length
    proportional to its frames, labelled; parts pruned from the graph dark),
    transitions as arcs from the frame they leave to the frame they enter,
    key poses as ticks coloured by type (grey when lost to pruning), the
    chosen ``path`` (PathResult(s) or edge indices) drawn on top in yellow
    with S / E marks.  Returns ``(H, W, 4)`` uint8 RGBA, rows top to bottom."""
    if np.ndim(size) == 0:
        size = (int(size), int(size) // 2)
    width = int(np.clip(int(size[0]), 256, 2048))
    height = int(np.clip(int(size[1]), 128, 2048))
    fs = max(1, min(width, 2 * height) // 768)
    n_clips = len(db.clips)
    frames = np.array([c.n_frames for c in db.clips], dtype=np.float64)
    names = _short_names([c.name for c in db.clips])
    types_all = db.types

    line_h = (font5x7.HEIGHT + 4) * fs
    top = line_h + 6 * fs
    legend_rows = 1 if types_all else 0
    bottom = legend_rows * line_h + 6 * fs
    max_chars = max(4, min(max(len(n) for n in names), (width // 5) // (font5x7.ADVANCE * fs)))
    names = [n if len(n) <= max_chars else n[:max_chars - 1] + "~" for n in names]
    label_w = max(font5x7.text_size(n, fs)[0] for n in names) + 18 * fs
    x_left, x_right = label_w, width - 8 * fs
    sx = (x_right - x_left) / max(frames.max(), 1.0)
    row_h = (height - top - bottom) / max(n_clips, 1)
    bar_h = max(2.0, min(row_h * 0.38, 14.0 * fs))
    yc = top + row_h * (np.arange(n_clips) + 0.5)

    def fx(frame):
        return x_left + np.asarray(frame, dtype=np.float64) * sx

    kind = np.asarray(graph.edge_kind)
    clip_edges = np.flatnonzero(kind == 0)
    trans = np.flatnonzero(kind == 1)
    tick_w = max(1.0, 1.0 * fs)

    # Bars, arcs and ticks depend on the graph alone: they are drawn once
    # per graph and size and reused, so redrawing for a new path (every
    # Generate in the panel) costs only the path itself.
    def paint_static(canvas):
        # transitions first (under the bars): arcs, splatted all at once
        if len(trans):
            a = np.asarray(graph.edge_clip)[trans].astype(int)
            i = np.asarray(graph.edge_start)[trans].astype(float)
            b = np.asarray(graph.edge_to_clip)[trans].astype(int)
            j = np.asarray(graph.edge_to_frame)[trans].astype(float) + 1.0
            p0 = np.column_stack([fx(i), yc[a]])
            p1 = np.column_stack([fx(j), yc[b]])
            ctrl = _arc_controls(p0, p1, a == b, bar_h, row_h)
            # polygon length of the control hull bounds the curve length
            length = np.linalg.norm(ctrl - p0, axis=1) + np.linalg.norm(p1 - ctrl, axis=1)
            n_samp = int(np.clip(length.max() * 2.0, 8, 1500))
            pts = _bezier(p0, p1, ctrl, n_samp)
            # each curve deposits one unit of ink per pixel of length, whatever
            # its sample count; dense bundles saturate instead of blotting out
            ink = np.repeat(length / n_samp, n_samp)
            canvas.splat_curves(pts, TRANSITION, strength=3.0, weights=ink, max_alpha=0.7)

        # clips: full length dark (pruned), kept clip edges lighter on top
        for c in range(n_clips):
            canvas.fill_rect(x_left, yc[c] - bar_h / 2, fx(frames[c]), yc[c] + bar_h / 2, (62, 62, 62))
            show_label = row_h >= font5x7.ASCENT * fs + 1
            if show_label:
                canvas.text(x_left - 12 * fs, yc[c], names[c], TEXT, scale=fs, anchor="mr")
        for e in clip_edges:
            c = int(graph.edge_clip[e])
            canvas.fill_rect(fx(graph.edge_start[e]), yc[c] - bar_h / 2, fx(graph.edge_end[e]),
                             yc[c] + bar_h / 2, (118, 126, 138))

        # key poses: ticks across the bar
        kp_edge = np.asarray(getattr(graph, "key_pose_edge", np.full(len(db.key_poses), 0)))
        for k, kp in enumerate(db.key_poses):
            x = fx(kp.frame + 0.5)
            lost = k < len(kp_edge) and kp_edge[k] < 0
            colour = UNREACHABLE if lost else type_colour(types_all, kp.type)
            canvas.fill_rect(x - tick_w, yc[kp.clip] - bar_h * 0.85, x + tick_w,
                             yc[kp.clip] + bar_h * 0.85, colour)

    key = ("graph", id(graph), graph.n_nodes, graph.n_edges, float(graph.threshold), id(db), width, height)
    cv = Canvas.cached(key, width, height, paint_static)

    # the path
    pieces, stops = _path_pieces(path, graph)
    if pieces:
        pw = max(2.0, bar_h * 0.35)
        for piece in pieces:
            if piece[0] == "clip":
                _, c, f0, f1 = piece
                cv.polyline([(fx(f0), yc[c]), (fx(f1), yc[c])], pw, PATH)
            else:
                _, ca, fa, cb, fb = piece
                p0 = np.array([[fx(fa), yc[ca]]])
                p1 = np.array([[fx(fb), yc[cb]]])
                ctrl = _arc_controls(p0, p1, np.array([ca == cb]), bar_h, row_h)
                cv.polyline(_bezier(p0, p1, ctrl, 48)[0], pw, PATH)
        for n, (c, f) in enumerate(stops):
            colour, lab = ((START, "S") if n == 0 else (END, "E") if n == len(stops) - 1
                           else (SEQUENCE, str(n + 1)))
            x, y = fx(f), yc[c]
            cv.disc(x, y, bar_h * 0.55 + 2, colour, OUTLINE, 1.0)
            cv.text(x, y - bar_h * 0.55 - 3 * fs, lab, colour, scale=fs, anchor="bc", halo=OUTLINE)

    # title and type legend
    if title is None:
        st = getattr(graph, "stats", {}) or {}
        kept = st.get("frames_kept")
        total = st.get("frames", db.n_frames)
        title = f"motion graph: {n_clips} clips, {len(trans)} transitions"
        if kept is not None:
            title += f", {kept}/{total} frames kept"
        title += f", window {graph.window}"
        if pieces:
            n_tr = sum(p[0] == "transition" for p in pieces)
            title += f"   path: {len(stops)} stops, {n_tr} transitions"
    cv.text(6 * fs, 4 * fs, title, TEXT_DIM, scale=fs)
    if types_all:
        x = 6 * fs
        y = height - line_h / 2 - 3 * fs
        for t in types_all + ["lost"]:
            colour = UNREACHABLE if t == "lost" else type_colour(types_all, t)
            cv.fill_rect(x, y - 4 * fs, x + 2 * tick_w, y + 4 * fs, colour)
            box = cv.text(x + 2 * tick_w + 4 * fs, y, t or "(no type)", TEXT, scale=fs, anchor="ml")
            x = box[2] + 12 * fs
        x += 8 * fs
        cv.polyline([(x, y), (x + 20 * fs, y)], 2.0, TRANSITION)
        box = cv.text(x + 24 * fs, y, "transition", TEXT, scale=fs, anchor="ml")
        if pieces:
            x = box[2] + 12 * fs
            cv.polyline([(x, y), (x + 20 * fs, y)], 3.0, PATH)
            cv.text(x + 24 * fs, y, "path", TEXT, scale=fs, anchor="ml")
    return cv.to_rgba()


def _arc_controls(p0, p1, same_clip, bar_h, row_h):
    """Quadratic Bezier control points: arcs between clips bow sideways in
    proportion to their span; arcs within a clip rise above the bar."""
    mid = 0.5 * (p0 + p1)
    d = p1 - p0
    length = np.linalg.norm(d, axis=1)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(length, 1e-9)[:, None]
    ctrl = mid + normal * (0.18 * length)[:, None]
    rise = np.minimum(0.3 * np.abs(d[:, 0]) + bar_h, row_h * 0.48)
    same = np.asarray(same_clip, dtype=bool)
    ctrl[same, 1] = p0[same, 1] - rise[same]
    return ctrl


# -- output ------------------------------------------------------------------
def write_png(path, rgba) -> None:
    """Write an (H, W, 4) or (H, W, 3) uint8 array (rows top to bottom) as a
    PNG with zlib and struct only."""
    img = np.ascontiguousarray(rgba, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected (H, W, 3|4) uint8 image, got {img.shape}")
    h, w, ch = img.shape
    raw = np.zeros((h, w * ch + 1), dtype=np.uint8)   # filter byte 0 per row
    raw[:, 1:] = img.reshape(h, w * ch)

    def chunk(tag, data):
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, 8, 6 if ch == 4 else 2, 0, 0, 0)
    data = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + chunk(b"IEND", b""))
    with open(path, "wb") as fh:
        fh.write(data)


def read_png(path) -> np.ndarray:
    """Read back a PNG written by ``write_png`` (8-bit RGB/RGBA, filter 0
    rows only); for tests and tools."""
    with open(path, "rb") as fh:
        data = fh.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        tag = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        if tag == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat += body
        pos += 12 + length
    w, h, depth, colour_type = header[:4]
    ch = {6: 4, 2: 3}[colour_type]
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, w * ch + 1)
    if np.any(raw[:, 0] != 0):
        raise ValueError(f"{path}: only unfiltered rows are supported")
    return raw[:, 1:].reshape(h, w, ch).copy()


def to_blender_pixels(rgba) -> np.ndarray:
    """Flat float32 array for ``bpy.types.Image.pixels.foreach_set``: Blender
    stores rows bottom to top, so the image is flipped vertically."""
    img = np.asarray(rgba)
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / np.float32(255.0)
    return np.ascontiguousarray(img[::-1], dtype=np.float32).reshape(-1)
