"""KeyPose panel + map picker in a REAL Blender window (run by tests/gui/run_gui_test.sh).

    blender --factory-startup --window-geometry 0 0 1600 1000 --no-window-focus \
        --python tests/gui/test_panel_gui.py -- --handshake DIR --out DIR [--docs DIR]

Runs inside Blender as a sequence of steps driven by ``bpy.app.timers``.
Blender does not move the mouse itself: for each real input it writes
``DIR/req_<n>.json`` ({"do": "move"|"click"|"key"|"drag", "x", "y", "mods"})
with SCREEN coordinates (Xvfb without a window manager puts the window at
0,0, so screen y = window height - 1 - Blender's window y), and waits for
the shell driver to perform it with xdotool and write ``DIR/done_<n>``.

Checked from Blender's state:
* the KeyPose tab is in front and its panels draw without errors, the map
  preview is in the panel;
* the picker overlay is on screen: hovering the map point of key pose A
  previews it (hover marker, armature in A's posture), a click sets the
  start to A, Ctrl+click the end to B, Esc ends the picker and restores
  the frame;
* hovering two other key poses draws two different routes (the root's
  trajectory and the end-pose ghost; route_check.py), each the generator's;
* Generate writes a new action whose first and last frames are postures A
  and B (nearest key pose by the posture distance);
* the detail query draws its ghosts;
* the first mirrored Fill Gap from the panel builds the mirrored takes in a
  worker thread (modal): a real Esc cancels it with nothing written, done
  again it fills from them, and the next fill starts at once
  (gui_fill_mirror.py);
* a build on a large set started as the panel starts it (modal) keeps the
  window handling events, and a real Esc cancels it: the graph built before
  stays, the scene is as it was (gui_build_cancel.py).
Screenshots: out/panel.png, out/picker.png, out/detail.png (cropped copies
go to --docs when given).  Result: out/result.json; exit code 0 = passed.
"""
import importlib
import json
import os
import pathlib
import sys
import time
import traceback

import bpy
import faulthandler

faulthandler.enable()   # a crash in Blender prints the Python stack in the log

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIGHTER = ROOT / "sample_blends" / "fighter.blend"
MODULE = os.environ.get("KEYPOSE_GUI_ADDON", "keypose_addon")


def _args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    opts = {"handshake": None, "out": None, "docs": None, "only": None}
    it = iter(argv)
    for a in it:
        key = a.lstrip("-")
        if key not in opts:
            raise SystemExit(f"test_panel_gui.py: unknown argument {a}")
        value = next(it)
        opts[key] = value if key == "only" else pathlib.Path(value).resolve()
    if opts["handshake"] is None or opts["out"] is None:
        raise SystemExit("test_panel_gui.py: --handshake DIR and --out DIR are required")
    return opts


OPTS = _args()
RESULT = {"blender": bpy.app.version_string, "checks": {}, "errors": [], "screenshots": {}, "crops": {}}
STATE = {"req": 0, "t0": time.time(), "draw_errors": []}


class Failed(Exception):
    pass


def check(name, ok, detail=""):
    RESULT["checks"][name] = {"ok": bool(ok), "detail": detail}
    print(f"test_panel_gui: {'ok  ' if ok else 'FAIL'} {name} {detail}", flush=True)
    if not ok:
        raise Failed(f"{name}: {detail}")


def finish(code):
    RESULT["exit_code"] = code
    RESULT["seconds"] = round(time.time() - STATE["t0"], 1)
    OPTS["out"].mkdir(parents=True, exist_ok=True)
    (OPTS["out"] / "result.json").write_text(json.dumps(RESULT, indent=1))
    (OPTS["handshake"] / "finished").write_text(str(code))
    print("test_panel_gui: result", json.dumps({k: v for k, v in RESULT.items() if k != "checks"}), flush=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


# ---------------------------------------------------------------------------
# window helpers
# ---------------------------------------------------------------------------
def view3d():
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == 'VIEW_3D'), key=lambda a: a.width * a.height)
    regions = {r.type: r for r in area.regions}
    return win, area, regions["WINDOW"], regions["UI"]


def override(**extra):
    win, area, main, _ = view3d()
    kw = dict(window=win, screen=win.screen, area=area, region=main)
    kw.update(extra)
    return bpy.context.temp_override(**kw)


def to_screen(win, wx, wy):
    """Blender window coordinates (origin bottom-left) -> X screen pixels."""
    return int(round(win.x + wx)), int(round(win.height - 1 - wy + win.y))


def rect_on_screen(win, x, y, w, h):
    """Screen crop box (left, top, width, height) of a window-space rect."""
    return [int(x), int(win.height - (y + h)), int(w), int(h)]


def screenshot(name):
    win, area, main, _ = view3d()
    path = OPTS["out"] / f"{name}.png"
    if path.exists():
        path.unlink()
    with bpy.context.temp_override(window=win, screen=win.screen, area=area, region=main):
        bpy.ops.screen.screenshot(filepath=str(path), check_existing=False)
    check(f"screenshot {name}", path.exists(), str(path))
    RESULT["screenshots"][name] = str(path)
    return path


def request(do, x=0, y=0, mods=(), **extra):
    """Ask the shell driver for one real input event; yields until done."""
    STATE["req"] += 1
    n = STATE["req"]
    req = {"do": do, "x": int(x), "y": int(y), "mods": list(mods)}
    req.update(extra)
    tmp = OPTS["handshake"] / f"req_{n}.tmp"
    tmp.write_text(json.dumps(req))
    tmp.rename(OPTS["handshake"] / f"req_{n}.json")
    done = OPTS["handshake"] / f"done_{n}"
    t = time.time()
    while not done.exists():
        if time.time() - t > 30:
            raise Failed(f"the xdotool driver did not perform request {n} {req}")
        yield 0.1
    yield 0.4   # let Blender handle the events


def redraw(times=3):
    for _ in range(times):
        for area in bpy.context.window_manager.windows[0].screen.areas:
            area.tag_redraw()
        yield 0.3


# ---------------------------------------------------------------------------
# the scenario
# ---------------------------------------------------------------------------
def watch_draws(gui):
    """Count draws of the main panel and keep draw errors (Blender only prints them)."""
    cls = getattr(bpy.types, "KEYPOSE_PT_main")
    original = cls.draw

    def draw(self, context):
        STATE["main_draws"] = STATE.get("main_draws", 0) + 1
        original(self, context)
    cls.draw = draw
    # (Blender calls draw with exactly (self, context) and checks the
    # function's argument count: a wrapper with extra default arguments
    # crashes 3.4, hence the factory)
    def wrap(inner, name):
        def wrapped(self, context):
            try:
                inner(self, context)
            except Exception:
                STATE["draw_errors"].append(f"{name}: {traceback.format_exc()}")
                raise
        return wrapped

    for pcls in gui.PANELS:
        real = getattr(bpy.types, pcls.bl_idname)
        real.draw = wrap(real.draw, pcls.bl_idname)


def activate_tab(win, area, ui):
    """Bring the KeyPose category to the front of the sidebar."""
    if hasattr(ui, "active_panel_category"):          # 4.2+
        ui.active_panel_category = "KeyPose"
        yield from redraw()
        return
    # 3.4 has no API for it: click the tab strip (right edge of the sidebar)
    # from top to bottom until the KeyPose panels are the ones drawn.
    x = ui.x + ui.width - 10
    for wy in range(ui.y + ui.height - 20, ui.y + ui.height - 400, -18):
        STATE["main_draws"] = 0
        sx, sy = to_screen(win, x, wy)
        yield from request("click", sx, sy)
        yield from redraw(2)
        if STATE.get("main_draws", 0) > 0:
            RESULT["tab_click"] = [sx, sy]
            return
    raise Failed("could not bring the KeyPose tab to the front")


def widen_sidebar(width=440):
    """Drag the sidebar's left edge so the map is big enough to use.  The
    resize zone of the (overlapping) sidebar sits a few pixels inside the
    region's left edge (3.4: x + 6); try a few offsets until it moves."""
    for inset in (6, 5, 7, 4, 8):
        win, area, main, ui = view3d()
        if ui.width >= width - 4:
            return
        sx, sy = to_screen(win, ui.x + inset, ui.y + ui.height // 2)
        yield from request("drag", sx, sy, x2=sx - (width - ui.width), y2=sy)
        yield from redraw(1)


def frame_character(arm, distance=1.0, select=True, target_x=None):
    """A three-quarter front view on the character, ``distance`` x the
    framed distance (room for the ghosts beside it)."""
    import math
    scene = bpy.context.scene
    for ob in scene.objects:
        ob.select_set(ob == arm or ob.parent == arm)
    bpy.context.view_layer.objects.active = arm
    win, area, main, ui = view3d()
    with override():
        bpy.ops.view3d.view_axis(type='FRONT')
        bpy.ops.view3d.view_orbit(angle=math.radians(25), type='ORBITLEFT')
        bpy.ops.view3d.view_orbit(angle=math.radians(12), type='ORBITUP')
        bpy.ops.view3d.view_selected()
    rv3d = area.spaces.active.region_3d
    rv3d.view_distance *= distance
    # the sidebar overlaps the viewport's right part: move the character to
    # ``target_x`` (default: the middle of what stays visible)
    from bpy_extras.view3d_utils import region_2d_to_location_3d
    from mathutils import Vector
    if target_x is None:
        target_x = (main.width - ui.width) / 2
    cx, cy = main.width / 2, main.height / 2
    depth = rv3d.view_location
    a = region_2d_to_location_3d(main, rv3d, (cx, cy), depth)
    b = region_2d_to_location_3d(main, rv3d, (cx + 100, cy), depth)
    metres_per_px = (b - a).length / 100.0
    right = rv3d.view_rotation @ Vector((1.0, 0.0, 0.0))
    rv3d.view_location = rv3d.view_location + right * (cx - target_x) * metres_per_px
    if not select:
        for ob in scene.objects:
            ob.select_set(False)


# wheel clicks from the top of the sidebar to the Generate / Detail panels
SCROLL_GENERATE = 200   # to the bottom: Generate result + Graph
SCROLL_DETAIL = 22


def posture_match(addon, view, positions, k):
    """(distance to key pose k, nearest key pose) for a posture (J, 3)."""
    import numpy as np
    alignment = importlib.import_module(addon + ".core.alignment")
    db = view.db
    kp_pos = db.key_pose_positions()
    d = alignment.pairwise_posture_distance(positions[None], kp_pos, db.joint_weights, up=db.up)[0]
    return float(d[k]), int(np.argmin(d)), float(np.sort(d)[1]) if len(d) > 1 else 0.0


def scenario():
    gui = importlib.import_module(MODULE + ".gui")
    picker = importlib.import_module(MODULE + ".picker")
    state = importlib.import_module(MODULE + ".state")
    posing = importlib.import_module(MODULE + ".posing")
    sequence = importlib.import_module(MODULE + ".sequence")
    ghosts = importlib.import_module(MODULE + ".ghosts")
    import numpy as np

    bpy.ops.wm.open_mainfile(filepath=str(FIGHTER), load_ui=False)
    yield 1.0
    watch_draws(gui)
    scene = bpy.context.scene
    s = scene.keypose
    if s.armature is None:
        s.armature = bpy.data.objects["Fighter"]
    win, area, main, ui = view3d()
    area.spaces.active.show_region_ui = True
    yield from redraw()
    win, area, main, ui = view3d()
    RESULT["window"] = [win.x, win.y, win.width, win.height]
    yield from widen_sidebar()
    win, area, main, ui = view3d()
    RESULT["sidebar_width"] = ui.width
    yield from activate_tab(win, area, ui)
    check("KeyPose tab in front", STATE.get("main_draws", 0) > 0 or hasattr(ui, "active_panel_category"))

    arm = s.armature
    frame_character(arm, distance=1.6)
    yield 0.5

    # build ------------------------------------------------------------------
    with override():
        res = bpy.ops.keypose.build_graph()
    check("build_graph", res == {'FINISHED'}, str(res))
    view = state.current_build(scene)
    check("graph built", view is not None)
    img = bpy.data.images.get(state.MAP_IMAGE)
    check("map image", img is not None and img.preview is not None and img.preview.icon_id > 0,
          str(img and tuple(img.size)))
    yield from redraw(4)
    check("panels draw without errors", not STATE["draw_errors"], "\n".join(STATE["draw_errors"][:2]))
    win, area, main, ui = view3d()
    screenshot("panel")
    RESULT["crops"]["panel"] = rect_on_screen(win, ui.x, ui.y, ui.width, ui.height)

    # choose A and B: reachable key poses of different types far apart on the map
    lmap = view.latent_map(None)
    reach = view.reachable()
    a = reach[0]
    ua, va = lmap.position(a)
    far = sorted((k for k in reach if view.db.key_poses[k].type != view.db.key_poses[a].type),
                 key=lambda k: -np.hypot(*(np.subtract(lmap.position(k), (ua, va)))))
    b = far[0]
    name_a, name_b = view.key_pose_name(a), view.key_pose_name(b)
    RESULT["A"], RESULT["B"] = name_a, name_b
    frame0 = scene.frame_current

    # picker ------------------------------------------------------------------
    # character between the map overlay (bottom-left) and the sidebar
    left, right_inset = picker._insets(area)
    ox, oy, ow, oh = picker.overlay_rect(main.width, main.height, left, right_inset)
    frame_character(arm, distance=1.5, target_x=(ox + ow + ui.x - main.x) / 2)
    with override():
        res = bpy.ops.keypose.pick_pose('INVOKE_DEFAULT')
    check("pick_pose modal started", res == {'RUNNING_MODAL'}, str(res))
    yield from redraw(2)
    rect = picker._OVERLAY["rect"]
    check("overlay on screen", rect is not None, str(rect))
    RESULT["overlay_rect_region"] = list(rect)

    def target(k):
        u, v = lmap.position(k)
        rx, ry = picker.uv_to_region(rect, u, v)
        return to_screen(win, main.x + rx, main.y + ry)

    ax, ay = target(a)
    RESULT["click_A"] = [ax, ay]
    # approach in two moves (a real pointer path), then hover
    yield from request("move", ax - 30, ay + 20)
    yield from request("move", ax, ay)
    yield from redraw(2)
    check("hover previews A", s.hover_marker == name_a, f"hover={s.hover_marker!r} want {name_a!r}")
    here = posing.armature_positions(arm, view.db.skeleton.names)
    d_a, nearest, _ = posture_match(MODULE, view, here, a)
    check("armature shows A while hovering", nearest == a or d_a < 1e-3, f"D={d_a:.5f} nearest={nearest}")
    screenshot("picker")
    RESULT["crops"]["picker"] = rect_on_screen(win, area.x, area.y, area.width, area.height)
    yield from request("click", ax, ay)
    check("click sets the start", sequence.start_name(scene) == name_a,
          f"sequence={sequence.sequence_names(scene)}")
    bx, by = target(b)
    RESULT["click_B"] = [bx, by]
    yield from request("move", bx, by)
    yield from request("click", bx, by, mods=["ctrl"])
    check("ctrl+click sets the end", sequence.end_name(scene) == name_b,
          f"sequence={sequence.sequence_names(scene)}")
    # the route preview follows the hover (tests/gui/route_check.py)
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    import route_check
    yield from route_check.route_step(dict(
        bpy=bpy, request=request, redraw=redraw, screenshot=screenshot, check=check, target=target, view=view,
        lmap=lmap, a=a, b=b, result=RESULT, route_view=importlib.import_module(MODULE + ".route_view")))
    yield from request("move", bx, by)      # back on B: the zoom below keeps it under the pointer
    # zoom with the keyboard about the pointer (on B): B stays under it, and
    # hovering goes through the zoomed view
    yield from request("key", key="KP_Add")
    yield from request("key", key="KP_Add")
    yield from redraw(2)
    check("+ zooms the map", abs(s.map_zoom - picker.ZOOM_STEP ** 2) < 1e-3, f"zoom={s.map_zoom}")
    mv = state.map_view(scene)
    bu, bv = lmap.position(b)
    ix, iy = (float(t) for t in mv.to_image(bu, bv))
    want_x, want_y = bu, bv              # where B was on the whole map, under the pointer
    check("B stays under the pointer", abs(ix - want_x) < 0.01 and abs(iy - want_y) < 0.01,
          f"image {ix:.3f},{iy:.3f} want {want_x:.3f},{want_y:.3f}")
    pts = np.column_stack([np.asarray(t, dtype=float) for t in mv.to_image(lmap.coords[:, 0], lmap.coords[:, 1])])
    px = pts * rect[2]
    gaps = np.sqrt(((px[:, None] - px[None]) ** 2).sum(-1))
    np.fill_diagonal(gaps, np.inf)
    clear = [i for i in range(len(px)) if np.all((pts[i] > 0.05) & (pts[i] < 0.95)) and gaps[i].min() > 14
             and int(lmap.key_poses[i]) != b]
    RESULT["zoom_clear_points"] = len(clear)
    if clear:
        c = int(lmap.key_poses[clear[0]])
        rx, ry = picker.uv_to_region(rect, *pts[clear[0]])
        cx_, cy_ = to_screen(win, main.x + rx, main.y + ry)
        yield from request("move", cx_ + 6, cy_)
        yield from request("move", cx_, cy_)
        yield from redraw(2)
        check("hover in the zoomed view", s.hover_marker == view.key_pose_name(c),
              f"hover={s.hover_marker!r} want {view.key_pose_name(c)!r}")
    yield from request("key", key="Home")
    yield from redraw(1)
    check("Home shows the whole map", s.map_zoom == 1.0, f"zoom={s.map_zoom}")
    yield from request("key", key="Escape")
    yield from redraw(1)
    check("Esc ends the picker", picker._OVERLAY["op"] is None)
    check("frame restored", scene.frame_current == frame0, f"{scene.frame_current} != {frame0}")
    check("selection kept", sequence.sequence_names(scene) == [name_a, name_b],
          str(sequence.sequence_names(scene)))

    # generate ----------------------------------------------------------------
    before = set(bpy.data.actions.keys())
    s.output_mode = 'ACTIVE'
    with override():
        res = bpy.ops.keypose.generate()
    check("generate", res == {'FINISHED'}, str(res))
    new = [bpy.data.actions[n] for n in set(bpy.data.actions.keys()) - before]
    check("a new action", len(new) == 1, str([a.name for a in new]))
    action = new[0]
    check("it is the armature's active action", arm.animation_data.action == action)
    first, last = (int(round(f)) for f in action.frame_range)
    scene.frame_set(first)
    d0, n0, _ = posture_match(MODULE, view, posing.armature_positions(arm, view.db.skeleton.names), a)
    scene.frame_set(last)
    d1, n1, _ = posture_match(MODULE, view, posing.armature_positions(arm, view.db.skeleton.names), b)
    RESULT["result"] = {"action": action.name, "frames": [first, last], "D_first_A": d0, "D_last_B": d1}
    check("first frame is pose A", n0 == a, f"D={d0:.5f}, nearest key pose {view.key_pose_name(n0)}")
    check("last frame is pose B", n1 == b, f"D={d1:.5f}, nearest key pose {view.key_pose_name(n1)}")
    rep = json.loads(s.last_report)
    check("report in the panel", rep.get("action") == action.name, s.last_report[:200])
    scene.frame_set(first)
    yield from redraw(3)
    check("panels draw without errors after generate", not STATE["draw_errors"],
          "\n".join(STATE["draw_errors"][:2]))
    # detail ghosts ---------------------------------------------------------------
    s.key_pose_index = scene.timeline_markers.find(name_a)
    s.detail_count = 5
    with override():
        res = bpy.ops.keypose.detail_find(mode='NEARBY', marker=name_a)
    check("detail_find", res == {'FINISHED'} and len(scene.keypose_detail.items) == 5, str(res))
    with override():
        bpy.ops.keypose.detail_select(index=0)
    # put the armature back on A (the ghosts are aligned onto it)
    kp = view.db.key_poses[a]
    posing.show_posture(scene, view, kp.clip, kp.row)
    frame_character(arm, distance=2.6, select=False)
    win, area, main, ui = view3d()
    # wheel in the sidebar's right margin (over a UI list it would scroll the
    # list); only downwards from the top: wheel-up was unreliable under Xvfb
    cx, cy = to_screen(win, ui.x + ui.width - 22, ui.y + ui.height // 2)
    yield from request("scroll", cx, cy, x2=SCROLL_DETAIL)
    # park the pointer on empty floor: no tooltip, no hover highlight
    px, py = to_screen(win, main.x + 40, main.y + 40)
    yield from request("move", px, py)
    yield from redraw(4)
    check("ghost geometry", ghosts._ghost_setup(scene) is not None)
    screenshot("detail")
    RESULT["crops"]["detail"] = rect_on_screen(win, area.x, area.y, area.width, area.height)
    # scroll the sidebar down to the Generate panel and its result
    yield from request("scroll", cx, cy, x2=SCROLL_GENERATE - SCROLL_DETAIL)
    px, py = to_screen(win, main.x + 40, main.y + 40)
    yield from request("move", px, py)
    yield from redraw(2)
    screenshot("generated")
    RESULT["crops"]["generated"] = rect_on_screen(win, ui.x, ui.y, ui.width, ui.height)

    check("no draw errors at the end", not STATE["draw_errors"], "\n".join(STATE["draw_errors"][:2]))

    yield from fill_mirror()
    yield from build_cancel()


def fill_mirror():
    """The panel's first mirrored Fill Gap: cancelled with Esc, then done (gui_fill_mirror.py)."""
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    import types
    import gui_fill_mirror
    yield from gui_fill_mirror.scenario(types.SimpleNamespace(**globals()))


def build_cancel():
    """A large build from the panel, cancelled with Esc (gui_build_cancel.py)."""
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    import types
    import gui_build_cancel
    yield from gui_build_cancel.scenario(types.SimpleNamespace(**globals()))


def build_cancel_only():
    """``--only build-cancel``: the sample built, then the cancelled build alone."""
    bpy.ops.wm.open_mainfile(filepath=str(FIGHTER), load_ui=False)
    yield 1.0
    watch_draws(importlib.import_module(MODULE + ".gui"))
    s = bpy.context.scene.keypose
    if s.armature is None:
        s.armature = bpy.data.objects["Fighter"]
    win, area, main, ui = view3d()
    area.spaces.active.show_region_ui = True
    with override():
        check("build_graph", bpy.ops.keypose.build_graph() == {'FINISHED'})
    yield from redraw()
    yield from build_cancel()


def runner(gen):
    def tick():
        try:
            delay = next(gen)
            return float(delay)
        except StopIteration:
            finish(0)
        except Failed as exc:
            RESULT["errors"].append(str(exc))
            finish(1)
        except Exception:  # noqa: BLE001 - timers swallow exceptions: keep it
            RESULT["errors"].append(traceback.format_exc())
            print(traceback.format_exc(), flush=True)
            finish(1)
        return None
    return tick


def main():
    if bpy.app.background:
        print("test_panel_gui.py needs a real window: run tests/gui/run_gui_test.sh", file=sys.stderr)
        os._exit(1)
    bpy.context.preferences.view.show_splash = False
    OPTS["out"].mkdir(parents=True, exist_ok=True)
    try:
        bpy.ops.preferences.addon_enable(module=MODULE)
    except Exception as exc:  # noqa: BLE001
        RESULT["errors"].append(f"addon_enable: {exc}")
    if MODULE not in bpy.context.preferences.addons:
        RESULT["errors"].append(f"add-on {MODULE} did not enable")
        finish(2)
    # persistent: the scenario opens the sample file, which would drop a normal timer
    steps = {None: scenario, "build-cancel": build_cancel_only}[OPTS["only"]]
    bpy.app.timers.register(runner(steps()), first_interval=1.5, persistent=True)


main()
