"""Pictures: the latent map and the motion graph, plus PNG / Blender output."""
import pathlib
import zlib

import numpy as np
import pytest

from keypose_addon.core import colours, latent, pictures, postures
from keypose_addon.core.pictures import font5x7
from keypose_addon.core.graph import MotionGraph

OUT = pathlib.Path(__file__).resolve().parents[2] / "out"


@pytest.fixture(scope="module")
def fight_map(fight_db):
    return latent.build_latent_map(fight_db)


def _colour_count(img, colour):
    return int(np.all(img[..., :3] == np.asarray(colour, dtype=np.uint8), axis=-1).sum())


def test_palette_is_distinguishable():
    pal = np.asarray(colours.TYPE_PALETTE[:8], dtype=float)
    d = np.sqrt(((pal[:, None] - pal[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    assert d.min() > 60
    bg = np.asarray(colours.PLOT_BACKGROUND, dtype=float)
    grey = np.asarray(colours.UNREACHABLE, dtype=float)
    assert np.sqrt(((pal - bg) ** 2).sum(-1)).min() > 150
    assert np.sqrt(((pal - grey) ** 2).sum(-1)).min() > 80
    cols = colours.result_colours(8)
    assert len(set(cols)) == 8 and all(len(c) == 4 and max(c) <= 1.0 for c in cols)


def test_font_covers_printable_ascii():
    assert all(chr(c) in font5x7.GLYPHS for c in range(32, 127))
    assert font5x7.text_mask("ab", 2).shape == (18, 22)
    # every visible character has ink, the space none, glyphs differ
    inks = {ch: g.tobytes() for ch, g in font5x7.GLYPHS.items()}
    assert not font5x7.GLYPHS[" "].any()
    assert all(g.any() for ch, g in font5x7.GLYPHS.items() if ch != " ")
    assert len(set(inks.values())) == len(inks)


def test_render_map_shape_colours_legend(fight_db, fight_map):
    OUT.mkdir(exist_ok=True)
    img = pictures.render_map(fight_map, fight_db, size=512)
    assert img.shape == (512, 512, 4) and img.dtype == np.uint8
    assert np.all(img[..., 3] == 255)
    present = [c for c in colours.TYPE_PALETTE[:8] if _colour_count(img, c) >= 20]
    assert len(present) == 8, "every type's colour must be visible"
    # legend text: the TEXT colour appears in glyph-sized amounts
    assert _colour_count(img, colours.TEXT) > 200
    # background is dark (fits Blender's UI)
    assert np.median(img[..., :3]) < 60
    for size in (256, 1024, 100, 5000):
        im = pictures.render_map(fight_map, fight_db, size=size)
        assert im.shape == (int(np.clip(size, 256, 1024)),) * 2 + (4,)
    picked = pictures.render_map(fight_map, fight_db, size=512, start=0, end=40, sequence=[12, 70],
                               hover=60, reachable=np.arange(len(fight_db.key_poses)) < 100)
    pictures.write_png(OUT / "test_latent_map.png", picked)
    assert _colour_count(picked, colours.START) > 10 and _colour_count(picked, colours.END) > 10
    assert _colour_count(picked, colours.SEQUENCE) > 10
    # unreachable key poses (the last 14) are drawn grey
    assert _colour_count(picked, colours.UNREACHABLE) > 50
    assert _colour_count(img, colours.UNREACHABLE) == 0


def test_points_are_where_the_map_says(fight_db, fight_map):
    img = pictures.render_map(fight_map, fight_db, size=512, legend=False, title="")
    px = fight_map.coords * 512
    gap = np.sqrt(((px[:, None] - px[None]) ** 2).sum(-1))
    np.fill_diagonal(gap, np.inf)
    checked = 0
    for i in np.flatnonzero(gap.min(axis=1) > 20):
        # an isolated point: its centre pixel has exactly its type's colour
        x, y = px[i].astype(int)
        want = colours.type_colour(fight_db.types, fight_map.types[i])
        assert tuple(img[y, x, :3]) == tuple(want)
        checked += 1
    assert checked >= 5
    # picking back from a pixel: nearest() on pixel/size
    x, y = fight_map.coords[20] * 512
    assert fight_map.nearest(x / 512, y / 512) == 20


def test_hover_and_highlights_change_the_picture(fight_db, fight_map):
    base = pictures.render_map(fight_map, fight_db, size=512)
    hover = pictures.render_map(fight_map, fight_db, size=512, hover=3)
    assert not np.array_equal(base, hover)
    res = postures.postures_for_target(fight_db, "Hand_R", (0.5, -0.1, 1.2), count=4)
    hi = pictures.render_map(fight_map, fight_db, size=512, highlights=res)
    for r in res:
        c = (np.asarray(r.colour[:3]) * 255 + 0.5).astype(np.uint8)
        x, y = fight_map.coords[fight_map.index_of(r.key_pose)] * 512
        patch = hi[int(y) - 20:int(y) + 20, int(x) - 20:int(x) + 20, :3].astype(int)
        assert np.abs(patch - c).sum(-1).min() < 30, "the result's colour rings its point"


def _synthetic_graph(db):
    """Clip edges over most of every clip (start of clip 3 pruned) and a few
    transitions between and within clips."""
    spans = []
    for c, clip in enumerate(db.clips):
        start = 60 if c == 3 else 0
        spans += [(c, start, clip.n_frames // 2), (c, clip.n_frames // 2, clip.n_frames)]
    trans = [(0, 40, 1, 30), (1, 100, 2, 50), (2, 200, 0, 100), (5, 50, 6, 80), (6, 10, 6, 120),
             (9, 60, 10, 20), (10, 150, 4, 300)]
    n_clip, n_tr = len(spans), len(trans)
    n = n_clip + n_tr
    a = lambda v: np.asarray(v, dtype=np.int64)
    kind = [0] * n_clip + [1] * n_tr
    clip = [s[0] for s in spans] + [t[0] for t in trans]
    start = [s[1] for s in spans] + [t[1] for t in trans]
    end = [s[2] for s in spans] + [t[1] + 10 for t in trans]
    to_clip = [-1] * n_clip + [t[2] for t in trans]
    to_frame = [-1] * n_clip + [t[3] for t in trans]
    kp_edge = []
    for kp in db.key_poses:
        e = [i for i, (c, s, en) in enumerate(spans) if c == kp.clip and s <= kp.row < en]
        kp_edge.append(e[0] if e else -1)
    return MotionGraph(window=10, threshold=1.0, node_clip=a(range(n)), node_frame=a(range(n)),
                       edge_src=a(range(n)), edge_dst=a(range(n)), edge_kind=a(kind),
                       edge_length=a(np.subtract(end, start)), edge_clip=a(clip), edge_start=a(start),
                       edge_end=a(end), edge_to_clip=a(to_clip), edge_to_frame=a(to_frame),
                       edge_align=np.zeros((n, 3)), key_pose_edge=a(kp_edge),
                       key_pose_offset=a([0] * len(db.key_poses)),
                       stats={"frames": db.n_frames, "frames_kept": db.n_frames - 60})


def test_render_graph_synthetic(fight_db):
    OUT.mkdir(exist_ok=True)
    g = _synthetic_graph(fight_db)
    n_clip = int((g.edge_kind == 0).sum())
    path = [0, n_clip + 0, 2, n_clip + 1, 4]
    img = pictures.render_graph(g, fight_db, size=(1024, 512), path=path)
    assert img.shape == (512, 1024, 4) and img.dtype == np.uint8
    pictures.write_png(OUT / "test_motion_graph.png", img)
    assert _colour_count(img, colours.PATH) > 100
    assert _colour_count(img, colours.TEXT) > 300          # clip labels
    # ticks of all 8 types
    assert sum(_colour_count(img, c) > 5 for c in colours.TYPE_PALETTE[:8]) == 8
    # without the path no yellow
    plain = pictures.render_graph(g, fight_db, size=(800, 400))
    assert plain.shape == (400, 800, 4)
    assert _colour_count(plain, colours.PATH) == 0
    # transitions are visible: the transition hue appears off the bars
    blueish = (plain[..., 2].astype(int) - plain[..., 0].astype(int)) > 60
    assert blueish.sum() > 200


def test_render_real_graph_when_available(fight_db):
    from keypose_addon.core import graph as graph_mod

    if not hasattr(graph_mod, "build_motion_graph"):
        pytest.skip("core.graph.build_motion_graph not written yet")
    g = graph_mod.build_motion_graph(fight_db)
    img = pictures.render_graph(g, fight_db, size=(1024, 512))
    OUT.mkdir(exist_ok=True)
    pictures.write_png(OUT / "test_motion_graph_real.png", img)
    assert img.shape == (512, 1024, 4)
    assert _colour_count(img, colours.PATH) == 0
    # the map greys out what the real graph lost
    lost = int((g.key_pose_edge < 0).sum())
    m = latent.build_latent_map(fight_db)
    grey = pictures.render_map(m, fight_db, size=512, reachable=g)
    assert (_colour_count(grey, colours.UNREACHABLE) > 0) == (lost > 0)
    try:
        from keypose_addon.core.search import plan_sequence
    except ImportError:
        pytest.skip("core.search not available")
    reach = [k for k in range(len(fight_db.key_poses)) if g.key_pose_edge[k] >= 0]
    by_type = {}
    for k in reach:
        by_type.setdefault(fight_db.key_poses[k].type, k)
    seq = [by_type[t] for t in ("punch", "kick", "stance") if t in by_type]
    paths = plan_sequence(g, fight_db, seq)
    img = pictures.render_graph(g, fight_db, size=(1024, 512), path=paths)
    pictures.write_png(OUT / "test_motion_graph_real_path.png", img)
    assert _colour_count(img, colours.PATH) > 200
    assert _colour_count(img, colours.START) > 10 and _colour_count(img, colours.END) > 10


def test_png_roundtrip_and_format(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(37, 53, 4), dtype=np.uint8)
    p = tmp_path / "x.png"
    pictures.write_png(p, img)
    data = p.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR" and data[-8:-4] == b"IEND"
    # chunk CRCs are right (any PNG reader checks them)
    pos = 8
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        body = data[pos + 4:pos + 8 + n]
        assert int.from_bytes(data[pos + 8 + n:pos + 12 + n], "big") == zlib.crc32(body)
        pos += 12 + n
    assert np.array_equal(pictures.read_png(p), img)
    pictures.write_png(p, img[..., :3])
    assert np.array_equal(pictures.read_png(p), img[..., :3])
    with pytest.raises(ValueError):
        pictures.write_png(p, img[..., 0])


def test_blender_pixels_flip_rows():
    img = np.zeros((4, 3, 4), dtype=np.uint8)
    img[0] = 255                                   # top row white
    px = pictures.to_blender_pixels(img)
    assert px.dtype == np.float32 and px.shape == (4 * 3 * 4,)
    rows = px.reshape(4, 3, 4)
    assert np.all(rows[-1] == 1.0) and np.all(rows[0] == 0.0)   # Blender: last row is the top


def test_zoomed_view_spreads_the_crowd(fight_db, fight_map):
    """Zoomed 4x on the most crowded point: its neighbours move 4x apart on the
    image, each at the pixel the view says, in its colour; what the view does
    not cover is not drawn."""
    px = fight_map.coords * 512
    gap = np.sqrt(((px[:, None] - px[None]) ** 2).sum(-1))
    np.fill_diagonal(gap, np.inf)
    crowded = int(np.argmin(np.sort(gap, axis=1)[:, :4].sum(axis=1)))
    view = latent.MapView.around(fight_map.coords[crowded], 4.0)
    assert view.zoom == pytest.approx(4.0)
    img = pictures.render_map(fight_map, fight_db, size=512, legend=False, title="", view=view)
    x, y = view.to_image(fight_map.coords[:, 0], fight_map.coords[:, 1])
    zpx = np.column_stack([x, y]) * 512
    inside = np.all((zpx > 10) & (zpx < 502), axis=1)
    zgap = np.sqrt(((zpx[:, None] - zpx[None]) ** 2).sum(-1))
    np.fill_diagonal(zgap, np.inf)
    isolated = np.flatnonzero(inside & (zgap.min(axis=1) > 20))
    assert len(isolated) > np.sum(inside & (gap.min(axis=1) > 20))   # zooming separated points
    for i in isolated:
        cx, cy = zpx[i].astype(int)
        assert tuple(img[cy, cx, :3]) == tuple(colours.type_colour(fight_db.types, fight_map.types[i]))
    # points outside the view are not drawn: where the whole map shows them,
    # the zoomed image has no point colour unless an in-view point lies there
    type_colours = {tuple(colours.type_colour(fight_db.types, t)) for t in fight_db.types}
    whole = pictures.render_map(fight_map, fight_db, size=512, legend=False, title="")
    hidden = 0
    for i in np.flatnonzero(~np.all((zpx > -40) & (zpx < 552), axis=1) & (gap.min(axis=1) > 20)):
        fx, fy = px[i].astype(int)
        if np.hypot(*(zpx[inside] - (fx, fy)).T).min() < 15:
            continue
        assert tuple(whole[fy, fx, :3]) in type_colours
        assert tuple(img[fy, fx, :3]) not in type_colours
        hidden += 1
    assert hidden >= 3
    # picking through the view lands on the pose drawn under the pixel
    k = int(fight_map.key_poses[isolated[0]])
    u, v = view.to_map(*(zpx[isolated[0]] / 512))
    assert fight_map.nearest(u, v) == k
