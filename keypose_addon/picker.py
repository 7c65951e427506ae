"""Picking key poses on the map in the 3D viewport, and zooming the map.

``keypose.pick_pose`` (modal): draws the latent map over the viewport; while
the mouse moves, the key pose under it is previewed on the armature (the
scene jumps to its marker frame); a left click sets the start (or end /
appends, per ``scene.keypose.pick_mode``; Shift = append, Ctrl = end).
Esc or right click restores the frame and ends.  With explicit ``u, v``
(map coordinates, u left->right, v top->bottom) it runs without a window:
``bpy.ops.keypose.pick_pose(u=0.3, v=0.6, mode='END')``.

``keypose.map_zoom`` zooms the map about a point (the panel's buttons and
the picker's wheel).  The overlay is drawn only while the modal runs, which
needs a window; the ghosts of the Detail panel are in ``ghosts.py``.
"""
from __future__ import annotations

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty

from . import drawing, posing, route_view, sequence, state
from .core.latent import MapView

HINT = ("KeyPose: move over the map to preview  \u2022  Click: {mode}  \u2022  Shift+Click: append  "
        "\u2022  Ctrl+Click: end  \u2022  Wheel / +/-: zoom, Home: whole map  \u2022  Esc / Right-click: done")

ZOOM_STEP = 1.25          # one wheel click

# Modal state shared with the draw callback (one picker at a time).
_OVERLAY = {"rect": None, "texture": None, "texture_version": -1, "hover_uv": None,
            "hover_label": "", "op": None}


# ---------------------------------------------------------------------------
# geometry helpers (pure numpy, also used by the tests)
# ---------------------------------------------------------------------------
def overlay_rect(region_width, region_height, left_inset=0, right_inset=0, *, aspect=1.0):
    """Screen rectangle (x, y, w, h) of the map inside the viewport region,
    bottom-left anchored, clear of the toolbar (``left_inset``) and the
    sidebar (``right_inset``)."""
    margin = 16
    usable_w = max(64, region_width - left_inset - right_inset - 2 * margin)
    usable_h = max(64, region_height - 2 * margin - 40)
    # big enough to aim at, small enough to leave the character in view
    size = int(min(usable_w, usable_h * aspect, max(320, 0.55 * region_height), 560))
    w = size
    h = int(round(size / aspect))
    return (int(left_inset + margin), margin, w, h)


def region_to_uv(rect, mx, my):
    """Region pixel (mx, my) (Blender: y up) -> map (u, v) with v top->bottom;
    None outside the map."""
    x, y, w, h = rect
    u = (mx - x) / float(w)
    v = 1.0 - (my - y) / float(h)
    if 0.0 <= u <= 1.0 and 0.0 <= v <= 1.0:
        return u, v
    return None


def uv_to_region(rect, u, v):
    x, y, w, h = rect
    return x + u * w, y + (1.0 - v) * h


def _insets(area):
    left = right = 0
    for r in area.regions:
        if r.type == 'TOOLS' and r.width > 1:
            left = r.width
        elif r.type == 'UI' and r.width > 1:
            right = r.width
    return left, right




# ---------------------------------------------------------------------------
# GPU drawing (GUI only)
# ---------------------------------------------------------------------------
def _map_texture():
    """GPUTexture of the last map picture (rebuilt when the picture changed)."""
    gpu, _, _ = drawing.gpu_modules()
    version, rgba = state.last_pixels(state.MAP_IMAGE)
    if rgba is None:
        return None
    if _OVERLAY["texture"] is None or _OVERLAY["texture_version"] != version:
        h, w = rgba.shape[:2]
        flat = (np.ascontiguousarray(rgba[::-1], dtype=np.float32) / 255.0).reshape(-1)
        buf = gpu.types.Buffer('FLOAT', len(flat), flat)
        # the picture is sRGB (as in the panel); an sRGB texture is decoded
        # to linear when sampled and encoded again on display, so the
        # overlay shows the same colours instead of a washed-out map
        _OVERLAY["texture"] = gpu.types.GPUTexture((w, h), format='SRGB8_A8', data=buf)
        _OVERLAY["texture_version"] = version
    return _OVERLAY["texture"]


def _draw_overlay():
    gpu, blf, batch_for_shader = drawing.gpu_modules()
    op = _OVERLAY["op"]
    rect = _OVERLAY["rect"]
    if op is None or rect is None:
        return
    tex = _map_texture()
    x, y, w, h = rect
    gpu.state.blend_set('ALPHA')
    # frame / shadow
    flat = drawing.shader("UNIFORM_COLOR")
    pad = 4
    quad = ((x - pad, y - pad), (x + w + pad, y - pad), (x + w + pad, y + h + pad), (x - pad, y + h + pad))
    batch = batch_for_shader(flat, 'TRIS', {"pos": quad}, indices=((0, 1, 2), (0, 2, 3)))
    flat.bind()
    flat.uniform_float("color", (0.08, 0.08, 0.08, 0.85))
    batch.draw(flat)
    if tex is not None:
        img = drawing.shader("IMAGE")
        verts = ((x, y), (x + w, y), (x + w, y + h), (x, y + h))
        uvs = ((0, 0), (1, 0), (1, 1), (0, 1))
        batch = batch_for_shader(img, 'TRIS', {"pos": verts, "texCoord": uvs},
                                 indices=((0, 1, 2), (0, 2, 3)))
        img.bind()
        img.uniform_sampler("image", tex)
        batch.draw(img)
    # hover ring
    uv = _OVERLAY["hover_uv"]
    if uv is not None:
        cx, cy = uv_to_region(rect, *uv)
        n = 32
        r = max(7.0, w / 60.0)
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = [(cx + r * np.cos(a), cy + r * np.sin(a)) for a in ang]
        edges = [(i, (i + 1) % n) for i in range(n)]
        gpu.state.line_width_set(2.5)
        batch = batch_for_shader(flat, 'LINES', {"pos": ring}, indices=edges)
        flat.bind()
        flat.uniform_float("color", (1.0, 1.0, 1.0, 1.0))
        batch.draw(flat)
        gpu.state.line_width_set(1.0)
    # caption
    font = 0
    size = 14
    try:
        blf.size(font, size)
    except TypeError:  # 3.x signature (font, size, dpi)
        blf.size(font, size, 72)
    blf.color(font, 1.0, 1.0, 1.0, 1.0)
    label = _OVERLAY["hover_label"] or "Move over the map"
    blf.position(font, x + 6, y + h + pad + 6, 0)
    blf.draw(font, f"{label}   [{op.mode_label}]")
    gpu.state.blend_set('NONE')


_draw_overlay_safe = drawing.safe(_draw_overlay)


# ---------------------------------------------------------------------------
# the picking logic (shared by the modal and execute paths)
# ---------------------------------------------------------------------------
def zoom_map(scene, factor, x=0.5, y=0.5):
    """Zoom the scene's map view by ``factor`` about image point (x, y);
    ``factor <= 0``: the whole map."""
    set_view(scene, MapView() if factor <= 0.0 else state.map_view(scene).zoomed(factor, x, y))


def set_view(scene, view):
    """Store a core MapView in the scene's map settings."""
    s = scene.keypose
    centre = tuple(round(c, 6) for c in view.centre)
    if tuple(s.map_centre) != centre:
        s.map_centre = centre
    if abs(s.map_zoom - view.zoom) > 1e-9:
        s.map_zoom = view.zoom


class KEYPOSE_OT_map_zoom(bpy.types.Operator):
    """Zoom the latent map in or out (about a map point), or show the whole map"""
    bl_idname = "keypose.map_zoom"
    bl_label = "Zoom Map"
    bl_options = {'REGISTER', 'UNDO'}

    factor: FloatProperty(name="Factor", default=2.0, min=0.0, max=16.0,
                          description="Magnification step (> 1 in, < 1 out); 0 shows the whole map")
    x: FloatProperty(name="X", default=0.5, min=0.0, max=1.0,
                     description="Image point that stays in place, 0 left .. 1 right")
    y: FloatProperty(name="Y", default=0.5, min=0.0, max=1.0,
                     description="Image point that stays in place, 0 top .. 1 bottom")

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "keypose")

    def execute(self, context):
        zoom_map(context.scene, self.factor, self.x, self.y)
        return {'FINISHED'}


def _latent_map(scene):
    view = state.current_build(scene)
    if view is None or not len(view.db.key_poses):
        return view, None
    try:
        lmap = view.latent_map(state.map_types(scene))
    except ValueError:
        lmap = view.latent_map(None)
    return view, lmap


def pick_at(scene, u, v, mode, *, max_distance=None):
    """Marker name of the key pose nearest to map point (u, v) after applying
    the pick (mode START / END / APPEND); None when nothing is there."""
    view, lmap = _latent_map(scene)
    if lmap is None:
        return None
    k = lmap.nearest(u, v, max_distance=max_distance)
    if k < 0:
        return None
    name = view.key_pose_name(k)
    sequence.apply_pick(scene, name, mode)
    return name


_MODES = (
    ('DEFAULT', "Panel Setting", "Use the Pick setting of the panel (scene.keypose.pick_mode)"),
    ('START', "Start", "Set the start pose"),
    ('END', "End", "Set the end pose"),
    ('APPEND', "Append", "Append a pose to the sequence"),
)


class KEYPOSE_OT_pick_pose(bpy.types.Operator):
    """Pick start, end or sequence poses on the latent map shown in the viewport;
    moving the mouse previews the key pose under it on the armature"""
    bl_idname = "keypose.pick_pose"
    bl_label = "Pick Key Pose on Map"
    bl_options = {'REGISTER', 'UNDO'}

    u: FloatProperty(name="U", default=-1.0, min=-1.0, max=1.0,
                     description="Map x, 0 left .. 1 right of the whole map, whatever the zoom (scripting: pick without the mouse)")
    v: FloatProperty(name="V", default=-1.0, min=-1.0, max=1.0,
                     description="Map y, 0 top .. 1 bottom of the whole map, whatever the zoom (scripting: pick without the mouse)")
    mode: EnumProperty(name="Mode", items=_MODES, default='DEFAULT')

    @classmethod
    def poll(cls, context):
        return context.scene is not None and context.scene.keypose.armature is not None

    def _mode(self, context, event=None):
        if event is not None and event.shift:
            return 'APPEND'
        if event is not None and event.ctrl:
            return 'END'
        return context.scene.keypose.pick_mode if self.mode == 'DEFAULT' else self.mode

    @property
    def mode_label(self):
        return {'START': "click = start", 'END': "click = end", 'APPEND': "click = append"}.get(
            self._mode(bpy.context), "")

    # -- scripted path ---------------------------------------------------
    def execute(self, context):
        if self.u < 0.0 or self.v < 0.0:
            self.report({'ERROR'}, "Give map coordinates u and v (0..1), or run the picker from the panel")
            return {'CANCELLED'}
        if state.current_build(context.scene) is None:
            self.report({'ERROR'}, "Build the motion graph first (KeyPose > Source > Build)")
            return {'CANCELLED'}
        name = pick_at(context.scene, self.u, self.v, self._mode(context))
        if name is None:
            self.report({'ERROR'}, "No key pose on the map")
            return {'CANCELLED'}
        state.refresh_images(context.scene)
        state.tag_redraw(context)
        self.report({'INFO'}, f"{self._mode(context).title()}: {name}")
        return {'FINISHED'}

    # -- interactive path --------------------------------------------------
    def invoke(self, context, event):
        if self.properties.is_property_set("u") and self.properties.is_property_set("v"):
            return self.execute(context)
        if bpy.app.background or context.area is None or context.area.type != 'VIEW_3D':
            self.report({'ERROR'}, "The map picker needs a 3D viewport (scripts: pass u and v)")
            return {'CANCELLED'}
        scene = context.scene
        view = state.current_build(scene)
        if view is None:
            self.report({'ERROR'}, "Build the motion graph first (KeyPose > Source > Build)")
            return {'CANCELLED'}
        if not len(view.db.key_poses):
            self.report({'ERROR'}, "No key poses on the map: mark poses with timeline markers named by type "
                                   "(punch, kick.001, ...), then build again")
            return {'CANCELLED'}
        if _OVERLAY["op"] is not None:
            self.report({'WARNING'}, "The map picker is already running")
            return {'CANCELLED'}
        if state.last_pixels(state.MAP_IMAGE)[1] is None:
            state.refresh_images(scene)
        self._frame = scene.frame_current
        route_view.begin_picking(scene)   # 'Start At: Here' is where the armature stands now
        arm = scene.keypose.armature
        self._pose = posing.save_pose(arm) if arm is not None and arm.type == 'ARMATURE' else None
        self._hover = scene.keypose.hover_marker
        self._area = context.area
        self._region = next((r for r in context.area.regions if r.type == 'WINDOW'), context.region)
        self._view, self._lmap = _latent_map(scene)
        self._last_k = -1
        self._update_rect()
        _OVERLAY.update(op=self, hover_uv=None, hover_label="")
        self._handle = bpy.types.SpaceView3D.draw_handler_add(_draw_overlay_safe, (), 'WINDOW', 'POST_PIXEL')
        context.window_manager.modal_handler_add(self)
        context.area.header_text_set(HINT.format(mode=self.mode_label))
        self._area.tag_redraw()
        return {'RUNNING_MODAL'}

    def _update_rect(self):
        left, right = _insets(self._area)
        _OVERLAY["rect"] = overlay_rect(self._region.width, self._region.height, left, right)

    def _finish(self, context, cancelled):
        if getattr(self, "_handle", None) is not None:
            bpy.types.SpaceView3D.draw_handler_remove(self._handle, 'WINDOW')
            self._handle = None
        _OVERLAY.update(op=None, rect=None, hover_uv=None, hover_label="", texture=None,
                        texture_version=-1)
        scene = context.scene
        scene.keypose.hover_marker = ""
        route_view.end_picking()
        # undo the preview: back to the frame, re-evaluate the animation, and
        # put back channels that no animation drives
        scene.frame_set(self._frame)
        arm = scene.keypose.armature
        if self._pose is not None and arm is not None:
            restore_needed = arm.animation_data is None or (arm.animation_data.action is None
                                                            and not len(arm.animation_data.nla_tracks))
            if restore_needed:
                posing.restore_pose(arm, self._pose)
        try:
            self._area.header_text_set(None)
            self._area.tag_redraw()
        except ReferenceError:
            pass
        state.refresh_images(scene)
        return {'CANCELLED'} if cancelled else {'FINISHED'}

    def _mouse_image(self, event):
        """Image point (x, y) of the overlay under the mouse, None outside it."""
        # region coordinates of the viewport's main region, from window coordinates
        mx = event.mouse_x - self._region.x
        my = event.mouse_y - self._region.y
        return region_to_uv(_OVERLAY["rect"], mx, my)

    def _mouse_uv(self, event):
        """Map point under the mouse (through the zoomed view), None outside."""
        xy = self._mouse_image(event)
        return None if xy is None else state.map_view(bpy.context.scene).to_map(*xy)

    def _hover_image(self, scene, k):
        """Image point of key pose k in the current view, None when out of view."""
        x, y = state.map_view(scene).to_image(*self._lmap.position(k))
        x, y = float(x), float(y)
        return (x, y) if 0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 else None

    def _zoom(self, context, event, factor):
        """Zoom about the mouse (or the centre) and keep the hover ring on its pose."""
        scene = context.scene
        zoom_map(scene, factor, *(self._mouse_image(event) or (0.5, 0.5)))
        if self._last_k >= 0:
            _OVERLAY.update(hover_uv=self._hover_image(scene, self._last_k))
        context.area.header_text_set(HINT.format(mode=self.mode_label))
        self._area.tag_redraw()
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        scene = context.scene
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            return self._finish(context, cancelled=not self._picked)
        if event.type in {'RET', 'NUMPAD_ENTER'} and event.value == 'PRESS':
            return self._finish(context, cancelled=False)
        if event.type == 'MOUSEMOVE' or event.type == 'INBETWEEN_MOUSEMOVE':
            self._update_rect()
            uv = self._mouse_uv(event)
            if uv is None or self._lmap is None:
                if _OVERLAY["hover_uv"] is not None:
                    _OVERLAY.update(hover_uv=None, hover_label="")
                    self._area.tag_redraw()
                return {'RUNNING_MODAL'}
            k = self._lmap.nearest(*uv)
            if k >= 0 and k != self._last_k:
                self._last_k = k
                name = self._view.key_pose_name(k)
                scene.keypose.hover_marker = name
                kp = self._view.db.key_poses[k]
                posing.show_posture(scene, self._view, kp.clip, kp.row)
                _OVERLAY.update(hover_uv=self._hover_image(scene, k), hover_label=name)
                self._area.tag_redraw()
            return {'RUNNING_MODAL'}
        if event.type == 'LEFTMOUSE' and event.value == 'PRESS':
            uv = self._mouse_uv(event)
            if uv is None:
                # a click beside the map ends picking (keeps what was picked)
                return self._finish(context, cancelled=not self._picked)
            mode = self._mode(context, event)
            name = pick_at(scene, uv[0], uv[1], mode)
            if name:
                self._picked = True
                # what Adjust Last Operation / repeat would replay
                self.u, self.v = uv
                self.mode = mode
                state.refresh_images(scene)
                state.tag_redraw(context)
                self.report({'INFO'}, f"{mode.title()}: {name}")
            return {'RUNNING_MODAL'}
        over_map = self._mouse_image(event) is not None
        if over_map and event.value == 'PRESS':
            # zoom the map under the pointer (elsewhere the viewport keeps its wheel)
            if event.type in {'WHEELUPMOUSE', 'NUMPAD_PLUS', 'EQUAL'}:
                return self._zoom(context, event, ZOOM_STEP)
            if event.type in {'WHEELDOWNMOUSE', 'NUMPAD_MINUS', 'MINUS'}:
                return self._zoom(context, event, 1.0 / ZOOM_STEP)
            if event.type in {'HOME', 'NUMPAD_PERIOD'}:
                return self._zoom(context, event, 0.0)
        if event.type in {'MIDDLEMOUSE', 'WHEELUPMOUSE', 'WHEELDOWNMOUSE', 'TRACKPADPAN', 'TRACKPADZOOM'}:
            return {'PASS_THROUGH'}
        return {'RUNNING_MODAL'}

    _picked = False


classes = (KEYPOSE_OT_pick_pose, KEYPOSE_OT_map_zoom)
register, unregister = bpy.utils.register_classes_factory(classes)
