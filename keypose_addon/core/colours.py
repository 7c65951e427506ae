"""Colours shared by the query results and the pictures.

The type palette (one colour per key-pose type, the same on every map of a
database), the result colours of the detail queries (the ghosts in the
viewport and the rings on the map use the same ones) and the named colours
of the pictures.  Plain tuples: nothing here draws.
"""
from __future__ import annotations

import colorsys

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

