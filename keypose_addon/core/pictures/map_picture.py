"""The latent map picture: key poses as dots coloured by type, the request
(start, end, sequence), the key pose under the pointer, detail results,
unreachable key poses greyed, a legend; optionally a zoomed ``MapView``."""
from __future__ import annotations

from collections import Counter

import numpy as np

from ..colours import (BACKGROUND, END, GRID, OUTLINE, SEQUENCE, START, TEXT, TEXT_DIM, UNREACHABLE,
                       type_colour)
from . import font5x7
from .canvas import Canvas, _font_scale, _rgb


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
               # Over 80 lines: the layers are drawn in painter's order (grid, points, rings, labels, legend) over one layout.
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
    return [first, f"{clip.name} @{kp.row + clip.first_frame}"]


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


