"""What the panel and the picker show: the built graph of the scene's
armature (``BuildView``), the map and graph pictures (written by operators
and update callbacks, never in draw), the zoomed part of the map, redraws.

The pictures are stored in Blender images and shown through their preview
icons (``template_icon``), which works without ``gpu``, so they also exist
in background mode (scripts, tests); ``last_pixels`` keeps the last RGBA
array of each for the picker's GPU texture.
"""
from __future__ import annotations

import bpy
import numpy as np

from . import cache, pipeline, sequence
from .core import pictures, postures
from .core.latent import MapView

MAP_IMAGE = ".KeyPose Map"
GRAPH_IMAGE = ".KeyPose Graph"


# ---------------------------------------------------------------------------
# what is built (adapter over cache.py, so the panels read one small API)
class BuildView:
    """Read-only view of the built motion graph of the scene's armature."""

    def __init__(self, entry, scene):
        self.entry = entry
        self.scene = scene
        self.db = entry.db
        self.graph = entry.graph
        self._names = [kp.label for kp in self.db.key_poses]

    # key poses ---------------------------------------------------------
    def key_pose_index(self, name):
        """Index of the key pose with this marker label, None if not built."""
        try:
            return self.db.key_pose_index(str(name), types=False)
        except KeyError:
            return None

    def key_pose_name(self, k):
        return self._names[k] if 0 <= k < len(self._names) else ""

    def latent_map(self, types=None):
        return cache.latent_map(self.entry, types)

    def scene_frame(self, clip, row):
        return pipeline.scene_frame(self.entry, clip, row)

    def reachable(self):
        return [k for k in range(len(self._names)) if int(self.graph.key_pose_edge[k]) >= 0]

    # detail queries --------------------------------------------------------
    def nearby(self, k, count):
        found = postures.nearby_postures(self.db, k, count=count, graph=self.graph)
        return [(p.clip, p.row, p.distance, p.colour) for p in found]

    def for_target(self, bone, target_world, count, reference_positions):
        """Postures whose ``bone`` best reaches a world-space point, the
        point taken in the character frame of ``reference_positions`` (the
        armature's current posture, (J, 3) world)."""
        j = self.db.skeleton.index(bone)
        local = postures.to_character_frame(self.db, np.asarray(reference_positions)[None],
                                          np.asarray(target_world, dtype=np.float64)[None])[0]
        found = postures.postures_for_target(self.db, j, local, count=count,
                                           frames=postures.graph_frames(self.graph, self.db))
        return [(m.clip, m.row, m.distance, m.colour) for m in found]


def current_build(scene):
    """BuildView of the scene's armature, or None when nothing is built."""
    s = scene.keypose
    if s.armature is None:
        return None
    entry = cache.get(s.armature)
    if entry is None:
        return None
    return BuildView(entry, scene)


def is_stale(scene):
    """True when the armature's actions, markers or settings changed since
    the build (the graph on screen no longer matches the scene)."""
    try:
        return bool(cache.is_stale(scene, stepped=not bpy.app.background, on_change=_redraw_all))
    except AttributeError:
        return False


def _redraw_all():
    wm = bpy.context.window_manager
    for window in (wm.windows if wm is not None else ()):
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()


# ---------------------------------------------------------------------------
# images (written by operators / update callbacks, never in draw)
# ---------------------------------------------------------------------------
def _ensure_image(name, width, height):
    img = bpy.data.images.get(name)
    if img is not None and tuple(img.size) != (width, height):
        img.scale(width, height)
    if img is None:
        img = bpy.data.images.new(name, width, height, alpha=True)
        img.use_fake_user = False
    return img


_PIXELS = {}   # image name -> (version, rgba top-down): the picker's texture source


def last_pixels(name):
    """(version, (H, W, 4) uint8) of the last picture written to ``name``;
    the version grows with every write.  (0, None) when never drawn."""
    return _PIXELS.get(name, (0, None))


def set_image_pixels(name, rgba_top_down):
    """Write an (H, W, 4) uint8 picture (row 0 at the top, as the rasteriser
    draws it) into the image ``name`` and refresh its preview icon."""
    rgba = np.asarray(rgba_top_down)
    _PIXELS[name] = (_PIXELS.get(name, (0, None))[0] + 1, rgba)
    h, w = rgba.shape[:2]
    img = _ensure_image(name, w, h)
    # Blender's pixel rows go bottom to top
    flat = (np.ascontiguousarray(rgba[::-1], dtype=np.float32) / 255.0).reshape(-1)
    img.pixels.foreach_set(flat)
    img.update()
    _refresh_preview(img, rgba)
    return img


def _refresh_preview(img, rgba_top_down):
    """The preview icon of a generated image is not rebuilt when its pixels
    change; write the preview's own pixel buffer (works on 3.4 and 4.x, and
    in background where the icon system has no renderer)."""
    prev = img.preview_ensure() if hasattr(img, "preview_ensure") else img.preview
    if prev is None:
        return
    h, w = rgba_top_down.shape[:2]
    # at most 512 px: the icon fills a wide sidebar and the map's small
    # labels stay readable
    step = max(1, int(np.ceil(max(w, h) / 512)))
    small = np.ascontiguousarray(rgba_top_down[::step, ::step][::-1])
    ph, pw = small.shape[:2]
    try:
        prev.image_size = (pw, ph)
        prev.image_pixels_float.foreach_set((small.astype(np.float32) / 255.0).reshape(-1))
    except (AttributeError, RuntimeError, TypeError, ValueError):
        # fall back to the regular reload path
        try:
            prev.reload()
        except (AttributeError, RuntimeError):
            pass


def _selection_indices(scene, view):
    names = sequence.sequence_names(scene)
    idx = [view.key_pose_index(n) if n else None for n in names]
    start = idx[0] if idx else None
    end = idx[-1] if len(idx) >= 2 else None
    via = [k for k in idx[1:-1] if k is not None]
    return start, end, via


def map_types(scene):
    t = scene.keypose.map_type
    return [t] if t else None


def map_view(scene):
    """The part of the latent map the panel and the picker show (core MapView)."""
    s = scene.keypose
    return MapView.around(tuple(s.map_centre), s.map_zoom)


# Extra layers of the map picture that modules on higher floors add at register
# time (suggested key poses): fn(scene, view, latent_map) -> render_map keyword arguments.
MAP_LAYERS = []


def refresh_map(scene):
    """Redraw the latent map image from the built data and the selection."""
    view = current_build(scene)
    s = scene.keypose
    if view is None or not len(view.db.key_poses):
        return None
    try:
        lmap = view.latent_map(map_types(scene))
    except ValueError:
        lmap = view.latent_map(None)
    start, end, via = _selection_indices(scene, view)
    hover = view.key_pose_index(s.hover_marker) if s.hover_marker else None
    kwargs = dict(size=s.map_size, start=start, end=end, sequence=via, hover=hover,
                  reachable=view.reachable(), view=map_view(scene))
    highlights = _detail_highlights(scene, view)
    if highlights:
        kwargs["highlights"] = highlights
    for layer in MAP_LAYERS:
        kwargs.update(layer(scene, view, lmap))
    try:
        rgba = pictures.render_map(lmap, view.db, **kwargs)
    except TypeError:
        kwargs.pop("highlights", None)
        rgba = pictures.render_map(lmap, view.db, **kwargs)
    return set_image_pixels(MAP_IMAGE, rgba)


def _detail_highlights(scene, view):
    """{key pose index: rgba} of detail results that are key poses, so the
    map shows the ghosts' colours."""
    det = getattr(scene, "keypose_detail", None)
    if det is None:
        return {}
    out = {}
    offsets = view.db.clip_offsets
    kp_frame = {int(offsets[kp.clip] + kp.row): k for k, kp in enumerate(view.db.key_poses)}
    for item in det.items:
        k = kp_frame.get(int(offsets[item.clip] + item.row)) if item.clip < len(offsets) - 1 else None
        if k is not None:
            out[k] = tuple(item.color) + (1.0,)
    return out


def refresh_graph(scene):
    """Redraw the motion-graph picture with the last generated path."""
    view = current_build(scene)
    if view is None:
        return None
    path = cache.last_paths(view.entry)
    # near-square: the panel shows it through a (square) preview icon
    rgba = pictures.render_graph(view.graph, view.db, size=(800, 720), path=path)
    return set_image_pixels(GRAPH_IMAGE, rgba)


def refresh_images(scene, *, graph=True):
    """Called by every operator that changes the data or the selection
    (``graph=False``: the map alone, for a change of the map's view)."""
    try:
        refresh_map(scene)
        if graph:
            refresh_graph(scene)
    except Exception as exc:  # a picture must never break an operator
        print(f"KeyPose: could not redraw the map ({type(exc).__name__}: {exc})")


def tag_redraw(context):
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type == 'VIEW_3D':
            area.tag_redraw()
