"""The motion graph picture: one bar per clip, transitions as arcs, key
poses as ticks coloured by type, the path of the last generated motion
highlighted."""
from __future__ import annotations

import numpy as np

from ..colours import (END, OUTLINE, PATH, SEQUENCE, START, TEXT, TEXT_DIM, TRANSITION, UNREACHABLE,
                       type_colour)
from . import font5x7
from .canvas import Canvas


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
    # Over 80 lines: the layers are drawn in painter's order (bars, arcs, ticks, path, labels) over one layout.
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
            x = fx(kp.row + 0.5)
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


