"""A contact sheet of a generated motion: a strip of stick figures seen from
the front of its first frame, the first and last cell marked."""
from __future__ import annotations

import numpy as np

from ..database import forward_kinematics
from .canvas import Canvas


def contact_sheet(db, motion, *, cells=8, cell=(160, 240), start_label="START", end_label="END"):
    """(H, W, 4) uint8 strip of stick figures of ``motion`` (core Motion), seen
    from the front of its first frame, first and last cell marked."""

    pos = forward_kinematics(db.skeleton, motion.rotations, motion.translations)
    n = len(pos)
    frames = np.unique(np.linspace(0, n - 1, min(cells, n)).round().astype(int))
    # view axis: horizontal = floor axis across the body, vertical = up
    up = db.up
    a, b = db.floor
    pts = pos[frames]
    horiz = pts[..., a]
    depth = pts[..., b]
    if np.ptp(horiz) < np.ptp(depth):
        horiz = depth
    vert = pts[..., up]
    w, h = cell
    span = max(np.ptp(vert), 1e-3) * 1.15
    px = (h - 40) / span
    canvas = Canvas(w * len(frames), h, background=(28, 28, 32))
    parents = db.skeleton.parents
    for i, f in enumerate(frames):
        x0 = i * w
        cx = x0 + w / 2
        hx = (horiz[i] - horiz[i].mean()) * px + cx
        vy = (h - 24) - (vert[i] - vert.min()) * px
        colour = (230, 230, 230)
        if i == 0 or i == len(frames) - 1:
            edge = (90, 200, 120) if i == 0 else (230, 110, 90)
            canvas.rect_outline(x0 + 2, 2, x0 + w - 3, h - 3, edge, width=3)
            canvas.text(cx, 8, start_label if i == 0 else end_label, edge, scale=2, anchor="tc")
            colour = edge
        for j, p in enumerate(parents):
            if p >= 0 and j != 0 and not (p == 0 and db.root != 0 and j == db.root):
                canvas.polyline(np.array([[hx[p], vy[p]], [hx[j], vy[j]]]), 3.0, colour)
        for j in range(len(parents)):
            canvas.disc(hx[j], vy[j], 2.5, colour, outline=None)
        canvas.text(cx, h - 14, f"frame {int(f)}", (170, 170, 180), anchor="tc")
    return canvas.to_rgba()
