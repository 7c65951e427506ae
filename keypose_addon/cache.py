"""Built motion graphs in memory, one per armature, keyed by a hash of the inputs.

An entry holds the database read from the scene, the motion graph, the
latent maps (per type filter) and the last generated paths.  ``build``
returns the cached entry when the fingerprint of the inputs (every included
action's keys, the markers, the NLA layout, rest pose, object transform and
the graph settings) is unchanged, and rebuilds otherwise.  Nothing here is
saved with the .blend: after loading a file the graph is rebuilt on first use.

``pipeline.py`` builds through ``build`` and searches / writes on the
entries; the panel reads them through ``view.py``.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import bpy

from . import compat, scene_fingerprint, scene_read
from .core import timebase
from .core.graph import build_motion_graph
from .core.latent import build_latent_map
from .core.lost import coverage_warnings
from .core.mirror import MirrorError, with_mirrored_clips
from .core.progress import advance, drain, scaled, scaled_steps, stage

# A build without key poses makes the graph only (no map, nothing to generate)
NO_KEY_POSES = ("No key poses: the motion graph is built, but generating needs key poses: mark poses "
                "with timeline markers named by type (punch, kick.001, ...) or pose markers in the source "
                "actions, then build again")


@dataclass
class Entry:
    key: str
    armature: str
    data: scene_read.SceneData
    graph: object
    settings: dict
    timings: dict = field(default_factory=dict)
    maps: dict = field(default_factory=dict)
    last_paths: list | None = None
    last_motion: object = None
    derived: dict = field(default_factory=dict)     # derived sources (the mirrored fill graph)

    @property
    def db(self):
        return self.data.db

    def fill_source(self, mirror: bool):
        """``(database, graph, note)`` Continue and Fill search: the scene's, or
        with ``mirror`` the scene's takes and their mirror images (built once,
        on the same graph settings; the scene's key poses keep their indices,
        their mirror images follow).  ``note``
        says why the mirror could not be used ("" when it is or was not asked).
        A build already under way in a worker thread (``start_mirror``) is
        waited for, not repeated."""
        if not mirror:
            return self.db, self.graph, ""
        worker, _ = self.derived.get("mirror_worker", (None, None))
        if worker is not None and "mirror" not in self.derived:
            worker.join()
        if "mirror" not in self.derived:
            self.derived["mirror"] = self._mirrored()
        return self.derived["mirror"]

    def _mirrored(self, progress=None):
        """The mirrored fill source (bpy-free: reads only this entry)."""
        try:
            # the mirrored key poses come along: a walk to a punch that passes a
            # mirrored kick has passed a kick (Avoid Unspecified Types)
            db = with_mirrored_clips(self.db, key_poses=True)
        except MirrorError as exc:
            return self.db, self.graph, f"no mirrored motion: {exc}"
        return db, _graph(db, self.settings, progress=progress), ""

    def start_mirror(self, progress=None):
        """Build the mirrored fill source in a worker thread (the panel's
        first fill waits for it with a progress bar instead of freezing the
        window).  Returns the thread, or None when it is built already.
        ``progress``: a ``core.progress.Progress`` (its ``cancel()`` stops the
        build, nothing is stored).  A build that fails for any other reason
        stores nothing either: ``fill_source`` then builds it again and the
        operator reports the error."""
        if "mirror" in self.derived:
            return None
        worker, running = self.derived.get("mirror_worker", (None, None))
        if worker is not None and worker.is_alive():
            if running is None or not running.cancelled:
                return worker
            worker.join()                  # cancelled: it stops at its next block of work

        def build():
            self.derived["mirror"] = self._mirrored(progress)

        # its error (Cancelled, or one fill_source raises again on the main thread) stays in the box
        worker, _ = _start_worker(build, "KeyPose mirror")
        self.derived["mirror_worker"] = (worker, progress)
        return worker

    @property
    def warnings(self):
        """The scene's reading warnings, then the graph's lost key poses."""
        head = [] if self.db.key_poses else [NO_KEY_POSES]
        return head + list(self.data.warnings) + coverage_warnings(self.db, self.graph)


_ENTRIES: dict = {}      # armature name -> Entry
_STALE_MEMO: dict = {}   # armature name -> (time, fingerprint, seconds it cost): cheap panel redraws
_THREADS: list = []      # worker threads of threaded builds still running
_BUILDING: list = []     # armature names of the stepped builds under way
_STALE_STEPS: dict = {}  # armature name -> the panel's stale fingerprint, computed in timer steps


def building() -> bool:
    """True while a stepped (modal) build is under way."""
    return bool(_BUILDING)


def graph_settings(settings) -> dict:
    """The settings that change the graph (not the generation options)."""
    if settings is None:
        return {"window": 6, "threshold": None, "part": 600}
    scene = settings.id_data
    fps = compat.scene_fps(scene) if hasattr(scene, "render") else timebase.REFERENCE_FPS
    return {"window": int(settings.window),
            "threshold": None if settings.auto_threshold else float(settings.threshold),
            "part": timebase.frames(timebase.DEFAULT_PART_S, fps)}


def _extra(gs):
    return (("window", gs["window"]), ("threshold", gs["threshold"]), ("part", gs["part"]))


def fingerprint(scene, obj, settings) -> str:
    gs = graph_settings(settings)
    actions = scene_read.included_actions(settings, obj, sync=False)
    return scene_fingerprint.scene_fingerprint(scene, obj, settings, actions=actions, extra=_extra(gs))


def get(armature):
    """The entry built for this armature object (or name), or None."""
    if armature is None:
        return None
    name = armature if isinstance(armature, str) else armature.name
    return _ENTRIES.get(name)


def clear(armature=None):
    if armature is None:
        _ENTRIES.clear()
        for handlers in (bpy.app.handlers.undo_pre, bpy.app.handlers.redo_pre, bpy.app.handlers.load_pre):
            if _drop_stale_steps in handlers:
                handlers.remove(_drop_stale_steps)
    else:
        _ENTRIES.pop(armature if isinstance(armature, str) else armature.name, None)
    _STALE_MEMO.clear()
    _STALE_STEPS.clear()


def is_stale(scene, max_age: float = 1.0, *, stepped=False, on_change=None) -> bool:
    """True when the scene armature's inputs changed since its build.

    ``stepped`` (the panel's redraws): an old answer is renewed by a
    fingerprint computed a few actions per timer tick, the last answer (or
    False) is returned meanwhile and ``on_change()`` is called when the new
    one is in; for the panel an answer holds for ``max_age`` or five times
    what it cost, so an hour of capture is not re-hashed on every redraw."""
    settings = scene.keypose
    obj = settings.armature
    entry = get(obj)
    if entry is None:
        return False
    now = time.monotonic()
    memo = _STALE_MEMO.get(obj.name)
    hold = max(max_age, 5 * memo[2]) if stepped and memo is not None else max_age
    if memo is not None and (now - memo[0] < hold or building()):
        return memo[1] != entry.key
    if building():            # a build reads the scene in steps: no full pass between them
        return False
    if stepped:
        _renew_in_steps(scene, obj, settings, on_change)
        return memo is not None and memo[1] != entry.key
    try:
        fp = fingerprint(scene, obj, settings)
    except (ValueError, ReferenceError, KeyError, AttributeError):
        return True
    _STALE_MEMO[obj.name] = (now, fp, time.monotonic() - now)
    return fp != entry.key


def _fingerprint_steps(scene, obj, settings):
    actions = yield from scene_read.included_actions_steps(settings, obj, sync=False)
    gs = graph_settings(settings)
    return (yield from scene_fingerprint.scene_fingerprint_steps(scene, obj, settings, actions=actions, extra=_extra(gs)))


def _renew_in_steps(scene, obj, settings, on_change):
    """The stale fingerprint of ``obj`` in timer steps (one run at a time;
    an undo, redo or file load drops it, as its references die)."""
    name = obj.name
    if name in _STALE_STEPS:
        return
    steps = _fingerprint_steps(scene, obj, settings)
    _STALE_STEPS[name] = steps
    spent = [0.0]
    for handlers in (bpy.app.handlers.undo_pre, bpy.app.handlers.redo_pre, bpy.app.handlers.load_pre):
        if _drop_stale_steps not in handlers:
            handlers.append(_drop_stale_steps)

    def tick():
        if _STALE_STEPS.get(name) is not steps:
            return None
        t = time.monotonic()
        try:
            done, fp = advance(steps, 0.02)
        except (ValueError, ReferenceError, KeyError, AttributeError):
            _STALE_STEPS.pop(name, None)
            return None
        spent[0] += time.monotonic() - t
        if not done:
            return 0.05
        _STALE_STEPS.pop(name, None)
        _STALE_MEMO[name] = (time.monotonic(), fp, spent[0])
        if on_change is not None:
            on_change()
        return None

    bpy.app.timers.register(tick, first_interval=0.0)


def _drop_stale_steps(*_args):
    _STALE_STEPS.clear()


def build(scene, obj, settings=None, *, progress=None, force=False, actions=None, keyed=None) -> Entry:
    """Read the scene and build the motion graph and the full latent map
    (or return the cached entry when nothing changed).  ``progress(f)``
    gets fractions 0..1 (a ``core.progress.Progress`` also the stages read,
    distance, graph, map).  ``keyed``: see ``scene_read.read_clips_steps``.
    Raises ValueError with a user-facing message."""
    return drain(build_steps(scene, obj, settings, progress=progress, force=force, actions=actions, keyed=keyed))


def build_steps(scene, obj, settings=None, *, progress=None, force=False, actions=None, threaded=False, keyed=None):
    """``build`` as a generator of main-thread steps (for a modal operator):
    the scene is read in steps between redraws; with ``threaded`` the
    bpy-free graph and map are built in a worker thread while the steps
    yield ``None`` ("waiting").  Returns the Entry.  Nothing is stored until
    the end, so closing the generator (or ``Cancelled`` raised by
    ``progress``) leaves the cache as it was."""
    if obj is None or obj.type != 'ARMATURE':
        raise ValueError("Choose an armature first (KeyPose panel > Armature)")
    if not threaded:
        return (yield from _build_steps(scene, obj, settings, progress, force, actions, threaded, keyed))
    _BUILDING.append(obj.name)
    try:
        return (yield from _build_steps(scene, obj, settings, progress, force, actions, threaded, keyed))
    finally:
        _BUILDING.remove(obj.name)


def _build_steps(scene, obj, settings, progress, force, actions, threaded, keyed=None):
    report = progress or (lambda f: None)
    stage(report, "read")
    t = time.perf_counter()
    gs = graph_settings(settings)
    if actions is None:
        actions = yield from scaled_steps(scene_read.included_actions_steps(settings, obj), 0.0, 0.01, report)
    key = yield from scaled_steps(scene_fingerprint.scene_fingerprint_steps(scene, obj, settings, actions=actions,
                                                                            extra=_extra(gs)),
                                  0.01, 0.04, report)
    entry = _ENTRIES.get(obj.name)
    if entry is not None and entry.key == key and not force:
        return entry
    data = yield from scaled_steps(scene_read.read_scene_steps(scene, obj, settings, actions=actions, keyed=keyed),
                                   0.04, 0.1, report)
    timings = {"read": time.perf_counter() - t}
    report(0.1)
    if threaded:
        graph, lm = yield from _in_thread(lambda: _compute(data.db, gs, report, timings))
    else:
        graph, lm = _compute(data.db, gs, report, timings)
    entry = Entry(key=key, armature=obj.name, data=data, graph=graph, settings=gs, timings=timings)
    entry.maps[None] = lm
    report(1.0)
    _ENTRIES[obj.name] = entry
    _STALE_MEMO.pop(obj.name, None)
    return entry


def _graph(db, gs, progress=None):
    """The motion graph of ``db`` on the entry's graph settings ``gs``."""
    return build_motion_graph(db, window=gs["window"], threshold=gs["threshold"], part=gs["part"], progress=progress)


def _compute(db, gs, report, timings):
    """The bpy-free part: motion graph and full latent map (thread-safe)."""
    t = time.perf_counter()
    graph = _graph(db, gs, progress=scaled(report, 0.1, 0.9))
    total = time.perf_counter() - t
    timings["distance"] = float(graph.stats.get("seconds_distance", 0.0))
    timings["graph"] = total - timings["distance"]
    stage(report, "map")
    t = time.perf_counter()
    lm = build_latent_map(db) if db.key_poses else None      # a graph only: nothing to map yet
    timings["map"] = time.perf_counter() - t
    report(1.0)
    end = getattr(report, "end", None)
    if end is not None:
        end()
    return graph, lm


def _start_worker(work, name):
    """Start ``work()`` in a daemon thread listed in ``_THREADS`` (a new build
    waits for it, ``wait_for_workers`` joins it).  Returns ``(thread, box)``;
    the box gets ``"value"``, or ``"error"``: the exception, for the main thread."""
    box = {}

    def run():
        try:
            box["value"] = work()
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            box["error"] = exc

    thread = threading.Thread(target=run, name=name, daemon=True)
    thread.start()
    _THREADS.append(thread)
    return thread, box


def _in_thread(work):
    """Run ``work()`` in a worker thread; yields None (waiting) until it ends,
    then returns its result or raises its exception."""
    thread, box = _start_worker(work, "KeyPose build")
    while thread.is_alive():
        yield None
    thread.join()
    _THREADS.remove(thread)
    if "error" in box:
        raise box["error"]
    return box["value"]


def wait_for_workers(timeout=None):
    """Join the worker threads still running (a cancelled build's thread stops
    at its next block); True when none is left."""
    for thread in list(_THREADS):
        thread.join(timeout)
    alive = [t for t in _THREADS if t.is_alive()]
    _THREADS[:] = alive
    return not alive


def latent_map(entry, types=None):
    """The MDS map of ``entry``'s key poses of ``types`` (None: all), cached."""
    if isinstance(types, str):
        types = [types] if types else None
    key = None if not types else tuple(sorted(types))
    if key not in entry.maps:
        entry.maps[key] = build_latent_map(entry.db, types=list(key) if key else None)
    return entry.maps[key]


def last_paths(entry):
    return entry.last_paths if entry is not None else None
