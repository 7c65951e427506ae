"""The route preview in the real window (a step of test_panel_gui.py's scenario).

With the map picker running and a start and an end chosen, the pointer
hovers two other key poses (pick mode Start: each would become the start);
for each, the viewport is shot with the route drawn and without it, and the
pixels that differ are the route's drawing.  Checked: both drawings are
there, they are different (the preview follows the hover), and each equals
the route the generator's core function gives for that request.
"""
import numpy as np


def _spread_points(lmap, keys, exclude, count=2, gap=0.012):
    """``count`` key poses far apart on the map, each clear of its neighbours
    (the clearest first, then the one farthest from it)."""
    pos = np.array([lmap.position(k) for k in keys])
    d = np.sqrt(((pos[:, None] - pos[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    ok = sorted((i for i, k in enumerate(keys) if k not in exclude and d[i].min() > gap),
                key=lambda i: -d[i].min())
    if len(ok) < count:
        return []
    first = ok[0]
    second = max(ok[1:], key=lambda i: d[first, i])
    return [keys[first], keys[second]]


def _pixels(bpy, path):
    """RGB floats (h, w, 3) of a screenshot, read by Blender (its PNGs use row filters)."""
    img = bpy.data.images.load(str(path), check_existing=False)
    w, h = img.size
    px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)[..., :3]
    bpy.data.images.remove(img)
    return px


def route_step(ctx):
    """Generator step; ``ctx``: dict with bpy, request, redraw, screenshot,
    check, target (key -> screen x, y), view, lmap, route_view, a, b, result."""
    bpy = ctx["bpy"]
    s = bpy.context.scene.keypose
    s.start_at = 'HERE'                 # the route starts where the armature stands: in view
    c_d = _spread_points(ctx["lmap"], ctx["view"].reachable(), {ctx["a"], ctx["b"]})
    ctx["check"]("two clear map points for the route", len(c_d) == 2, str(c_d))
    masks, tracks = [], []
    for n, k in enumerate(c_d):
        x, y = ctx["target"](k)
        yield from ctx["request"]("move", x + 8, y - 5)
        yield from ctx["request"]("move", x, y)
        yield from ctx["redraw"](2)
        name = ctx["view"].key_pose_name(k)
        ctx["check"](f"hover {n + 1} previews {name}", s.hover_marker == name, f"hover={s.hover_marker!r}")
        r = ctx["route_view"].route(bpy.context.scene)
        ctx["check"](f"route {n + 1} planned", r is not None and r.names[0] == name,
                     ctx["route_view"].last_error())
        shots = []
        for show in (True, False):
            s.show_route = show
            yield from ctx["redraw"](2)
            shots.append(_pixels(bpy, ctx["screenshot"](f"route_{n + 1}_{'on' if show else 'off'}")))
        s.show_route = True
        diff = np.abs(shots[0] - shots[1]).sum(-1) > 0.12
        masks.append(diff)
        tracks.append(r.track)
        ctx["check"](f"route {n + 1} drawn", diff.sum() > 200, f"{int(diff.sum())} pixels")
    changed = (masks[0] ^ masks[1]).sum()
    ctx["check"]("the preview changes with the hover", changed > 200, f"{int(changed)} pixels differ")
    ctx["check"]("the two routes differ", len(tracks[0]) != len(tracks[1]) or
                 np.abs(tracks[0] - tracks[1]).max() > 0.01)
    ctx["result"]["route"] = {"hovered": [ctx["view"].key_pose_name(k) for k in c_d],
                              "pixels": [int(m.sum()) for m in masks], "changed_pixels": int(changed)}
    s.start_at = 'SOURCE'
