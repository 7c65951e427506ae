"""GUI smoke test, run by tools/gui_smoke.sh inside a real Blender window (Xvfb).

    blender --factory-startup --python tests/gui/smoke.py -- [--expect-tab] [--out PNG]

Enables the add-on as a legacy add-on (``keypose_addon`` on
BLENDER_USER_SCRIPTS, prepared by gui_smoke.sh), then from timers: opens the
3D viewport's sidebar, optionally brings its "KeyPose" tab to the front,
saves a screenshot of the whole window and exits.  The result, with what was
seen, goes to ``<png>.json`` beside the screenshot.

``--expect-tab`` (or KEYPOSE_GUI_EXPECT_TAB=1) also requires that the add-on
registers a VIEW_3D sidebar panel in the "KeyPose" category and that this tab
is really in front.  Blender 4.2+ selects it with ``Region.active_panel_category``.
Blender 3.4 has no such API (and under Xvfb without a window manager Blender
receives no xdotool input), so the smoke test registers a header-less, empty
probe panel in the "KeyPose" category with ``bl_order = -1``: that puts the
category first in the sidebar, and with no tab ever clicked Blender shows the
first one.  Proof that the tab is in front: Blender draws only the active
tab's panels, so the probe's ``draw`` runs on forced redraws.
Exit codes: 0 ok, 1 check failed, 2 add-on did not enable.
"""
import json
import os
import pathlib
import sys
import time
import traceback

import bpy

ROOT = pathlib.Path(__file__).resolve().parents[2]
CATEGORY = "KeyPose"


def _args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    opts = {"expect_tab": os.environ.get("KEYPOSE_GUI_EXPECT_TAB", "") not in ("", "0"),
            "out": ROOT / "out" / "screenshots" / "smoke.png",
            "module": os.environ.get("KEYPOSE_GUI_ADDON", "keypose_addon")}
    it = iter(argv)
    for arg in it:
        if arg == "--expect-tab":
            opts["expect_tab"] = True
        elif arg == "--out":
            opts["out"] = pathlib.Path(next(it)).resolve()
        else:
            raise SystemExit(f"smoke.py: unknown argument {arg!r}")
    return opts


OPTS = _args()
INFO = {"blender": bpy.app.version_string, "expect_tab": OPTS["expect_tab"], "png": str(OPTS["out"]),
        "tab_method": None, "tab_shown": None, "keypose_panels": [], "errors": []}
STATE = {"step": "open_sidebar", "draws": 0, "tries": 0, "started": time.time()}


def finish(code):
    INFO["exit_code"] = code
    INFO["seconds"] = round(time.time() - STATE["started"], 2)
    OPTS["out"].parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(str(OPTS["out"]) + ".json").write_text(json.dumps(INFO, indent=1))
    print("smoke.py:", json.dumps(INFO), flush=True)
    sys.stderr.flush()
    os._exit(code)


def fail(message):
    INFO["errors"].append(message)
    finish(1)


def view3d():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                region = next(r for r in area.regions if r.type == "UI")
                return window, area, region
    fail("no 3D viewport in the startup screen")


def keypose_panels():
    return [cls for cls in bpy.types.Panel.__subclasses__()
            if getattr(cls, "bl_space_type", "") == "VIEW_3D" and getattr(cls, "bl_region_type", "") == "UI"
            and getattr(cls, "bl_category", "") == CATEGORY]


class KEYPOSE_PT_smoke_probe(bpy.types.Panel):
    """Test-only probe: draws nothing, counts how often Blender draws the KeyPose tab."""
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY
    bl_label = "KeyPose smoke probe"
    bl_options = {"HIDE_HEADER"}
    bl_order = -1

    def draw(self, context):
        STATE["draws"] += 1


def force_redraw(window, area):
    # A synchronous redraw of the whole window: tag_redraw() from a timer is
    # only a request, and whether it is served within a second varies.
    with bpy.context.temp_override(window=window, area=area):
        bpy.ops.wm.redraw_timer(type="DRAW_WIN_SWAP", iterations=2)


def tick():
    try:
        return _tick()
    except SystemExit:
        raise
    except BaseException:  # noqa: BLE001 - a timer's exception would be swallowed, keep it
        INFO["errors"].append(traceback.format_exc())
        finish(1)


def _tick():
    window, area, region = view3d()
    step = STATE["step"]
    if step == "open_sidebar":
        area.spaces.active.show_region_ui = True
        area.tag_redraw()
        STATE["step"] = "select_tab" if OPTS["expect_tab"] else "screenshot"
        return 1.0
    if step == "select_tab":
        panels = [cls for cls in keypose_panels() if cls is not KEYPOSE_PT_smoke_probe]
        INFO["keypose_panels"] = [cls.__name__ for cls in panels]
        if not panels:
            fail(f"the add-on registers no 3D viewport sidebar panel in the {CATEGORY!r} category")
        if hasattr(region, "active_panel_category"):
            INFO["tab_method"] = "Region.active_panel_category"
            region.active_panel_category = CATEGORY
        else:
            INFO["tab_method"] = "probe panel with bl_order -1 (first tab is the default)"
        area.tag_redraw()
        STATE["step"] = "check_tab"
        return 0.5
    if step == "check_tab":
        STATE["draws"] = 0
        force_redraw(window, area)
        INFO["tab_draws"] = STATE["draws"]
        INFO["tab_shown"] = STATE["draws"] > 0
        if not INFO["tab_shown"]:
            # still take the screenshot: it shows what is in front instead
            INFO["errors"].append(f"the {CATEGORY!r} sidebar tab is not in front (its panels are not drawn)")
        STATE["step"] = "screenshot"
        return 0.5
    if step == "screenshot":
        out = OPTS["out"]
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.exists():
            out.unlink()
        INFO["sidebar_open"] = bool(area.spaces.active.show_region_ui)
        INFO["window"] = [window.width, window.height]
        main_region = next(r for r in area.regions if r.type == "WINDOW")
        with bpy.context.temp_override(window=window, area=area, region=main_region):
            result = bpy.ops.screen.screenshot(filepath=str(out), check_existing=False)
        INFO["screenshot"] = sorted(result)
        if not out.exists():
            fail(f"bpy.ops.screen.screenshot returned {result} but wrote no {out}")
        finish(1 if INFO["errors"] else 0)
    return None


def main():
    if bpy.app.background:
        print("smoke.py needs a real window: run it through tools/gui_smoke.sh", file=sys.stderr)
        os._exit(1)
    bpy.context.preferences.view.show_splash = False
    if OPTS["expect_tab"]:
        bpy.utils.register_class(KEYPOSE_PT_smoke_probe)
    try:
        result = bpy.ops.preferences.addon_enable(module=OPTS["module"])
    except Exception as exc:  # noqa: BLE001
        result = {f"error: {exc}"}
    enabled = OPTS["module"] in bpy.context.preferences.addons
    INFO["addon"] = {"module": OPTS["module"], "enabled": enabled, "operator": sorted(result)}
    if not enabled:
        INFO["errors"].append(f"add-on {OPTS['module']!r} did not enable ({result})")
        finish(2)
    import importlib
    INFO["addon"]["file"] = importlib.import_module(OPTS["module"]).__file__
    bpy.app.timers.register(tick, first_interval=1.5)


main()
