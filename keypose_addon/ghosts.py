"""The detail query's postures as ghosts in the viewport, and picking them.

The ghosts (coloured stick figures, aligned onto the key pose or the
armature's current posture, standing in a row beside it) are drawn by a
POST_VIEW handler, registered only with a window (never in background
mode).  ``keypose.pick_detail`` (modal): click a ghost to select that
posture, as choosing it in the Detail list does.
"""
from __future__ import annotations

import bpy
import numpy as np
from bpy_extras.view3d_utils import location_3d_to_region_2d

from . import drawing, posing, state
from .core.alignment import apply_floor_transform, posture_distance
from .core.postures import character_frames

GHOST_SPACING = 0.8   # metres between ghosts standing in a row beside the character


def ghost_positions(view, items, reference=None, mode='NEARBY', key_pose=None, spacing=0.0):
    """World joint positions (n, J, 3) of the detail items, placed where the
    user compares them: aligned (rotation about the vertical + floor shift,
    the paper's T) onto the reference posture (the key pose for 'NEARBY', the
    armature's current posture for 'TARGET').  With ``spacing`` > 0 they
    then stand in a row beside it (right, left, 2x right, ...), so each one
    reads on its own instead of hiding inside the character's mesh."""
    db = view.db
    poses = np.stack([db.positions(it.clip)[it.row] for it in items]) if len(items) else \
        np.zeros((0, db.skeleton.n_joints, 3))
    if reference is None and key_pose is not None:
        kp = db.key_poses[key_pose]
        reference = db.positions(kp.clip)[kp.row]
    if reference is None or not len(poses):
        return poses
    _, theta, x0, z0 = posture_distance(np.broadcast_to(reference, poses.shape), poses,
                                        db.joint_weights, up=db.up)
    out = apply_floor_transform(poses, theta[:, None], x0[:, None], z0[:, None], up=db.up)
    if spacing > 0.0:
        _, _, left, _ = character_frames(db, np.asarray(reference)[None])
        slots = np.array([(g // 2 + 1) * (-1.0 if g % 2 == 0 else 1.0) for g in range(len(out))])
        out = out + (slots * spacing)[:, None, None] * left[0][None, None, :]
    return out


def _ghost_setup(scene):
    """(view, positions (n, J, 3), colours, active index) for the ghosts, or None."""
    det = getattr(scene, "keypose_detail", None)
    if det is None or not len(det.items):
        return None
    view = state.current_build(scene)
    if view is None:
        return None
    items = list(det.items)
    if any(it.clip >= len(view.db.clips) or it.row >= view.db.clips[it.clip].n_frames for it in items):
        return None
    key = (id(view.entry), det.mode, det.source, tuple((it.clip, it.row) for it in items))
    cached = _GHOST_CACHE.get("key")
    if cached == key and det.mode == 'NEARBY':
        pos = _GHOST_CACHE["pos"]
    else:
        ref = None
        kp = None
        if det.mode == 'NEARBY':
            kp = view.key_pose_index(det.source)
        elif scene.keypose.armature is not None:
            ref = posing.armature_positions(scene.keypose.armature, view.db.skeleton.names)
        pos = ghost_positions(view, items, reference=ref, mode=det.mode, key_pose=kp,
                              spacing=GHOST_SPACING)
        _GHOST_CACHE.update(key=key, pos=pos)
    return view, pos, [tuple(it.color) for it in items], det.index


_GHOST_CACHE = {}


def srgb_to_linear(c):
    """Display (sRGB) colour -> the linear value the viewport's colour
    management turns back into it (same treatment as the sRGB map texture)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _draw_ghosts():
    gpu, _, batch_for_shader = drawing.gpu_modules()
    context = bpy.context
    scene = context.scene
    if scene is None or not scene.keypose.show_ghosts:
        return
    setup = _ghost_setup(scene)
    if setup is None:
        return
    view, pos, colours, active = setup
    parents = view.db.skeleton.parents
    bones = [(j, int(p)) for j, p in enumerate(parents) if p >= 0]
    shader = drawing.shader("UNIFORM_COLOR")
    gpu.state.blend_set('ALPHA')
    gpu.state.depth_test_set('NONE')
    for g, (p, col) in enumerate(zip(pos, colours)):
        lines = []
        for j, pj in bones:
            lines.append(tuple(p[pj]))
            lines.append(tuple(p[j]))
        width = 4.0 if g == active else 2.0
        gpu.state.line_width_set(width)
        batch = batch_for_shader(shader, 'LINES', {"pos": lines})
        shader.bind()
        alpha = 1.0 if (active < 0 or g == active) else 0.55
        lin = srgb_to_linear(col[:3])
        shader.uniform_float("color", (float(lin[0]), float(lin[1]), float(lin[2]), alpha))
        batch.draw(shader)
        # joints as points
        gpu.state.point_size_set(6.0 if g == active else 4.0)
        batch = batch_for_shader(shader, 'POINTS', {"pos": [tuple(v) for v in p]})
        batch.draw(shader)
    gpu.state.line_width_set(1.0)
    gpu.state.point_size_set(1.0)
    gpu.state.blend_set('NONE')


_draw_ghosts_safe = drawing.safe(_draw_ghosts)
_HANDLES = {}


class KEYPOSE_OT_pick_detail(bpy.types.Operator):
    """Click one of the ghost postures in the viewport to select it"""
    bl_idname = "keypose.pick_detail"
    bl_label = "Pick Posture in Viewport"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and len(context.scene.keypose_detail.items) > 0

    def invoke(self, context, event):
        if bpy.app.background or context.area is None or context.area.type != 'VIEW_3D':
            self.report({'ERROR'}, "Picking ghosts needs a 3D viewport (scripts: keypose.detail_select)")
            return {'CANCELLED'}
        context.window_manager.modal_handler_add(self)
        context.area.header_text_set("KeyPose: click a ghost posture to select it  \u2022  Esc: done")
        self._area = context.area
        return {'RUNNING_MODAL'}

    def _nearest(self, context, event):
        setup = _ghost_setup(context.scene)
        region = next((r for r in self._area.regions if r.type == 'WINDOW'), None)
        rv3d = self._area.spaces.active.region_3d
        if setup is None or region is None:
            return -1
        _, pos, _, _ = setup
        mx, my = event.mouse_x - region.x, event.mouse_y - region.y
        best, best_d = -1, 30.0  # pixels
        for g, p in enumerate(pos):
            for joint in p:
                s = location_3d_to_region_2d(region, rv3d, joint)
                if s is None:
                    continue
                d = float(np.hypot(s[0] - mx, s[1] - my))
                if d < best_d:
                    best, best_d = g, d
        return best

    def modal(self, context, event):
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            self._area.header_text_set(None)
            return {'FINISHED'}
        if event.type == 'LEFTMOUSE' and event.value == 'PRESS':
            g = self._nearest(context, event)
            if g >= 0:
                bpy.ops.keypose.detail_select(index=g)
            self._area.tag_redraw()
            return {'RUNNING_MODAL'}
        return {'PASS_THROUGH'}


classes = (KEYPOSE_OT_pick_detail,)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    if not bpy.app.background:
        _HANDLES["ghosts"] = bpy.types.SpaceView3D.draw_handler_add(_draw_ghosts_safe, (), 'WINDOW', 'POST_VIEW')


def unregister():
    handle = _HANDLES.pop("ghosts", None)
    if handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(handle, 'WINDOW')
    _unregister()
