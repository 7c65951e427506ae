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

import time
from dataclasses import dataclass, field

from . import scene_read
from .core.graph import build_motion_graph
from .core.latent import build_latent_map
from .core.lost import coverage_warnings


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

    @property
    def db(self):
        return self.data.db

    @property
    def warnings(self):
        """The scene's reading warnings, then the graph's lost key poses."""
        return list(self.data.warnings) + coverage_warnings(self.db, self.graph)


_ENTRIES: dict = {}      # armature name -> Entry
_STALE_MEMO: dict = {}   # armature name -> (time, fingerprint) to keep panel redraws cheap


def graph_settings(settings) -> dict:
    """The settings that change the graph (not the generation options)."""
    if settings is None:
        return {"window": 6, "threshold": None}
    return {"window": int(settings.window),
            "threshold": None if settings.auto_threshold else float(settings.threshold)}


def _extra(gs):
    return (("window", gs["window"]), ("threshold", gs["threshold"]))


def fingerprint(scene, obj, settings) -> str:
    gs = graph_settings(settings)
    actions = scene_read.included_actions(settings, obj, sync=False)
    return scene_read.scene_fingerprint(scene, obj, settings, actions=actions, extra=_extra(gs))


def get(armature):
    """The entry built for this armature object (or name), or None."""
    if armature is None:
        return None
    name = armature if isinstance(armature, str) else armature.name
    return _ENTRIES.get(name)


def clear(armature=None):
    if armature is None:
        _ENTRIES.clear()
    else:
        _ENTRIES.pop(armature if isinstance(armature, str) else armature.name, None)
    _STALE_MEMO.clear()


def is_stale(scene, max_age: float = 1.0) -> bool:
    """True when the scene armature's inputs changed since its build."""
    settings = scene.keypose
    obj = settings.armature
    entry = get(obj)
    if entry is None:
        return False
    now = time.monotonic()
    memo = _STALE_MEMO.get(obj.name)
    if memo is not None and now - memo[0] < max_age:
        return memo[1] != entry.key
    try:
        fp = fingerprint(scene, obj, settings)
    except (ValueError, ReferenceError, KeyError, AttributeError):
        return True
    _STALE_MEMO[obj.name] = (now, fp)
    return fp != entry.key


def build(scene, obj, settings=None, *, progress=None, force=False, actions=None) -> Entry:
    """Read the scene and build the motion graph and the full latent map
    (or return the cached entry when nothing changed).  ``progress(f)``
    gets fractions 0..1.  Raises ValueError with a user-facing message."""
    if obj is None or obj.type != 'ARMATURE':
        raise ValueError("Choose an armature first (KeyPose panel > Armature)")
    gs = graph_settings(settings)
    if actions is None:
        actions = scene_read.included_actions(settings, obj)
    key = scene_read.scene_fingerprint(scene, obj, settings, actions=actions, extra=_extra(gs))
    entry = _ENTRIES.get(obj.name)
    if entry is not None and entry.key == key and not force:
        return entry
    report = progress or (lambda f: None)
    timings = {}
    t = time.perf_counter()
    data = scene_read.read_scene(scene, obj, settings, actions=actions)
    timings["read"] = time.perf_counter() - t
    report(0.1)
    if not data.db.key_poses:
        raise ValueError("No key poses: mark poses with timeline markers named by type "
                         "(punch, kick.001, ...) or pose markers in the source actions")
    t = time.perf_counter()
    graph = build_motion_graph(data.db, window=gs["window"], threshold=gs["threshold"],
                               progress=lambda f: report(0.1 + 0.75 * f))
    total = time.perf_counter() - t
    stats = graph.stats
    timings["distance"] = float(stats.get("seconds_distance", 0.0))
    timings["graph"] = total - timings["distance"]
    t = time.perf_counter()
    entry = Entry(key=key, armature=obj.name, data=data, graph=graph, settings=gs, timings=timings)
    entry.maps[None] = build_latent_map(data.db)
    timings["map"] = time.perf_counter() - t
    report(1.0)
    _ENTRIES[obj.name] = entry
    _STALE_MEMO.pop(obj.name, None)
    return entry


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
