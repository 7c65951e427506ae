"""Part of the real-window test (tests/gui/test_panel_gui.py): the panel's
first Fill Gap with Mirrored Motion builds the mirrored takes in a worker
thread -- the window keeps handling events, a real Esc (xdotool) cancels
with nothing changed -- and then fills; the next fill starts at once.

``scenario(h)`` is a generator of timer delays like the panel scenario;
``h`` is that script's module (check, request, override, redraw, RESULT).
"""
import importlib
import json
import time

import bpy

HOLD_S = 120        # how long the held worker waits for Esc at most
GAP = (3, 20)       # frames of the active action around the gap


def _actions():
    return sorted(a.name for a in bpy.data.actions)


def scenario(h):
    base = h.MODULE
    cache = importlib.import_module(base + ".cache")
    scene_read = importlib.import_module(base + ".scene_read")
    scene = bpy.context.scene
    arm = scene.keypose.armature
    entry = cache.get(arm)
    h.check("a graph is built before the fill", entry is not None and arm.animation_data.action is not None)
    entry.derived.pop("mirror", None)          # as after a fresh build
    entry.derived.pop("mirror_worker", None)
    cs = scene.keypose_continue
    cs.use_mirror, cs.output, cs.use_preview_range = True, 'NLA', False
    cs.gap_start, cs.gap_end = GAP

    # Esc while the worker mirrors: it waits inside the real build until cancelled
    held = []
    real = cache.Entry._mirrored

    def held_mirror(self, progress=None):
        held.append(time.time())
        progress._cancel.wait(HOLD_S)
        return real(self, progress)

    cache.Entry._mirrored = held_mirror
    before = _actions()
    try:
        with h.override():
            res = bpy.ops.keypose.fill_gap('INVOKE_DEFAULT')
        h.check("the panel's first mirrored fill runs modal", res == {'RUNNING_MODAL'}, str(res))
        t0 = time.time()
        while not held and time.time() - t0 < 30:
            yield 0.05
        h.check("the mirrored takes build in a worker thread", bool(held))
        ticks = 0
        for _ in range(6):                     # this timer ticks on the main thread meanwhile
            yield 0.05
            ticks += 1
        yield from h.request("key", key="Escape")
        h.check("the worker thread stops after Esc", cache.wait_for_workers(30))
    finally:
        cache.Entry._mirrored = real
    h.check("Esc cancels: nothing written, nothing kept", _actions() == before and "mirror" not in entry.derived,
            str(sorted(set(_actions()) - set(before))))

    # the same fill to the end: progress while the worker builds, then the fill
    with h.override():
        res = bpy.ops.keypose.fill_gap('INVOKE_DEFAULT')
    h.check("the mirrored fill runs modal again", res == {'RUNNING_MODAL'}, str(res))
    t0, waited = time.time(), 0
    while set(_actions()) == set(before):
        yield 0.05
        waited += 1
        if time.time() - t0 > 180:
            h.check("the fill is written after the mirror", False, f"{time.time() - t0:.0f} s")
    new = sorted(set(_actions()) - set(before))
    h.check("one new action", len(new) == 1, str(new))
    report = json.loads(bpy.data.actions[new[0]][scene_read.REPORT_PROP])
    h.check("it filled from the mirrored takes", report["mirrored_motion"] is True
            and report["gap_frames"] == GAP[1] - GAP[0] - 1, json.dumps(report)[:200])
    h.check("the mirrored takes are kept for the next fill", "mirror" in entry.derived)
    pipeline = importlib.import_module(base + ".pipeline")
    fetch, fetches = pipeline.build_for_scene, []

    def counted(*args, **kwargs):
        fetches.append(1)
        return fetch(*args, **kwargs)

    pipeline.build_for_scene = counted
    try:
        with h.override():
            res = bpy.ops.keypose.fill_gap('INVOKE_DEFAULT')
    finally:
        pipeline.build_for_scene = fetch
    h.check("the next fill starts at once", res == {'FINISHED'}, str(res))
    h.check("it reads the scene once", len(fetches) == 1, f"{len(fetches)} fetches")
    h.RESULT["fill_mirror"] = {"ticks_before_esc": ticks, "ticks_while_building": waited,
                               "seconds": round(time.time() - t0, 2)}
    yield from h.redraw(2)
    h.check("no draw errors after the fills", not h.STATE["draw_errors"], "\n".join(h.STATE["draw_errors"][:2]))
