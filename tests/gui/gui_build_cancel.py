"""Part of the real-window test (tests/gui/test_panel_gui.py): a build on a
large set started from the panel runs in steps, the window keeps handling
events, and a real Esc key press (xdotool) cancels it -- the graph built
before stays, and the scene is as it was.

``scenario(h)`` is a generator of timer delays like the panel scenario;
``h`` is that script's module (check, request, override, redraw, RESULT).
"""
import importlib
import threading
import time

import bpy

COPIES = 4          # the sample's takes 4 times: 9,120 frames, about 9 s of building in 3.4
HOLD_S = 120        # how long the worker thread waits for Esc at most


def _hold_worker(progress, held):
    """Make the build's worker thread wait, at its first block of the
    distance or graph stage, until the build is cancelled (or HOLD_S).

    Without it the test races the machine: on a fast one the worker finished
    the whole build during the redraws before the Esc arrived (a CI run saw
    the map stage at 100%).  The wait is inside the real ``Progress`` call,
    so the cancel still travels the real way: Esc -> the modal operator ->
    ``cancel()`` -> ``Cancelled`` raised in the worker."""
    base = type(progress)

    class Held(base):
        def __call__(self, fraction):
            if not held and self.name in ("distance", "graph") \
                    and threading.current_thread() is not threading.main_thread():
                held.append((self.name, time.time()))
                self._cancel.wait(HOLD_S)
            return base.__call__(self, fraction)

    progress.__class__ = Held


def _scene_state(scene):
    s = scene.keypose
    curves = sorted((a.name, len(a.fcurves), sum(len(fc.keyframe_points) for fc in a.fcurves))
                    for a in bpy.data.actions)
    return (curves, [(it.action.name if it.action else None, it.include) for it in s.actions], s.action_index,
            sorted(o.name for o in bpy.data.objects), sorted((m.name, m.frame) for m in scene.timeline_markers),
            s.window, s.auto_threshold)


def scenario(h):
    base = h.MODULE
    cache = importlib.import_module(base + ".cache")
    build_job = importlib.import_module(base + ".build_job")
    scene_read = importlib.import_module(base + ".scene_read")
    scene = bpy.context.scene
    s = scene.keypose
    arm = s.armature
    entry = cache.get(arm)
    h.check("a graph is built before the large set", entry is not None)
    key = entry.key
    sources = scene_read.armature_actions(arm)
    for _ in range(COPIES - 1):
        for action in sources:
            action.copy()
    with h.override():
        bpy.ops.keypose.sync_actions()
    before = _scene_state(scene)
    frames = sum(scene_read.action_rows(a)[1] for a in scene_read.armature_actions(arm))

    # the window's own pace before the build (this timer asks for 0.05 s)
    idle, t = [], time.time()
    for _ in range(10):
        yield 0.05
        idle.append(time.time() - t)
        t = time.time()
    with h.override():
        res = bpy.ops.keypose.build_graph('INVOKE_DEFAULT')
    h.check("the panel's build runs modal", res == {'RUNNING_MODAL'}, str(res))
    held = []
    _hold_worker(build_job.current().progress, held)
    # this timer runs on the same main thread: it only ticks when the build
    # gives control back to the window between its steps
    t0 = last = time.time()
    gaps, seen = [], []
    while True:
        yield 0.05
        now = time.time()
        job = build_job.current()
        gaps.append((round(now - last, 3), job.progress.name if job else "ended",
                     round(job.progress.fraction, 3) if job else 1.0))
        last = now
        if job is None:
            h.check("the build is still under way", False, f"ended after {now - t0:.1f} s, stages {seen}")
        if not seen or seen[-1] != job.progress.name:
            seen.append(job.progress.name)
        if held:                # the worker thread computes, and waits there for the Esc
            break
        if now - t0 > 150:
            h.check("the build reaches the distance stage", False, f"stages {seen} after {now - t0:.0f} s")
    for _ in range(3):          # a few redraws of the panel with its progress line
        yield 0.1
        for area in bpy.context.window_manager.windows[0].screen.areas:
            area.tag_redraw()
    h.check("panels draw during the build", not h.STATE["draw_errors"], "\n".join(h.STATE["draw_errors"][:2]))
    at_esc = (job.progress.name, round(job.progress.fraction, 3), round(time.time() - t0, 2))
    yield from h.request("key", key="Escape")
    h.check("Esc cancels the build", build_job.current() is None and job.finished and job.entry is None,
            f"at {at_esc}")
    h.check("the worker was still computing at the Esc", held and time.time() - held[0][1] < HOLD_S,
            f"held {held[:1]}")
    stop = time.time()
    h.check("the worker thread stops", cache.wait_for_workers(30))
    stopped = time.time() - stop
    h.check("the graph built before is kept", cache.get(arm) is entry and entry.key == key)
    h.check("the scene is as before", _scene_state(scene) == before)
    h.check("the panel says the graph is stale", cache.is_stale(scene, max_age=0))
    worst = max(gaps)
    longest = job.longest_step
    h.RESULT["build_cancel"] = {"frames": frames, "actions": len(s.actions), "stages_seen": seen,
                                "esc_at": at_esc, "held_in": held[0][0] if held else None, "steps": job.steps, "longest_step": longest,
                                "max_tick_gap": worst, "ticks": len(gaps), "idle_tick_max_s": round(max(idle), 3),
                                "thread_stop_s": round(stopped, 3)}
    # the build's own steps (reading on the main thread, handing over to the
    # thread) are what it adds to the window's frame time; redraws under Xvfb
    # are slow on a busy machine and are reported, not judged (max_tick_gap).
    # How many steps there were depends on the machine's redraw pace (a CI
    # run had 9 where this one has 20+); a build done in one or two calls
    # would still fail here.
    h.check("the window kept handling events", job.steps >= 3 and longest[0] < 0.5,
            f"{job.steps} steps, the longest {longest[0]:.2f} s (in {longest[1]}); longest pause between "
            f"this timer's ticks {worst[0]:.2f} s (in {worst[1]} at {worst[2]:.0%})")
    yield from h.redraw(2)
    h.check("no draw errors after the cancel", not h.STATE["draw_errors"], "\n".join(h.STATE["draw_errors"][:2]))
