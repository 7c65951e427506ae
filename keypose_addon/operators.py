"""KEYPOSE_OT_* operators: thin glue over pipeline / scene_read / bvh_import
(the CLI calls the same functions).

Every operator: ``poll``, ``bl_options = {'REGISTER', 'UNDO'}``, user errors
through ``self.report({'ERROR'}, ...)`` and CANCELLED (never a traceback),
progress through ``window_manager.progress_*``.

Ids: keypose.build_graph, keypose.generate, keypose.mark_key_pose,
keypose.import_bvh, keypose.sync_actions.  (The sequence list operators --
keypose.sequence_set_start/_set_end/_append/_remove/_move/_swap/_clear --
live in selection.py with the panel.)
"""
from __future__ import annotations

import os
import sys
import time
import traceback

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from . import build_job, bvh_import, cache, pipeline, scene_read, state
from .core.database import key_pose_type
from .core.progress import Progress


class _Progress(Progress):
    """window_manager progress over 0..1 fractions (a no-op without a window
    manager); a core ``Progress``, so stages are timed.  Main thread only."""

    def __init__(self, context):
        super().__init__()
        self.wm = getattr(context, "window_manager", None)

    def __enter__(self):
        if self.wm is not None:
            self.wm.progress_begin(0, 100)
        return self

    def __call__(self, fraction):
        super().__call__(fraction)
        if self.wm is not None:
            self.wm.progress_update(int(max(0.0, min(1.0, fraction)) * 100))

    def __exit__(self, *exc):
        if self.wm is not None:
            self.wm.progress_end()
        return False


def _fail(op, exc):
    """Report an exception as one line; unexpected ones also print their
    traceback to the console for bug reports."""
    if isinstance(exc, ValueError):
        op.report({'ERROR'}, str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
    else:
        traceback.print_exc(file=sys.stderr)
        op.report({'ERROR'}, f"Internal error ({type(exc).__name__}: {exc}); details in the system console")
    return {'CANCELLED'}


def _poll_armature(cls, context):
    """Poll of the operators that need the panel's armature; the reason goes
    to the tooltip and to the error of a scripted call."""
    s = getattr(context.scene, "keypose", None)
    obj = s.armature if s is not None else None
    if obj is not None and obj.type == 'ARMATURE':
        return True
    why = ("Choose an armature first (KeyPose panel > Armature)" if obj is None else
           f"{obj.name!r} is not an armature: choose an armature (KeyPose panel > Armature)")
    if hasattr(cls, "poll_message_set"):
        cls.poll_message_set(why)
    return False


def _poll_not_building(cls):
    """False (with the reason) while the panel's build runs: it would start a second one."""
    if build_job.current() is None:
        return True
    if hasattr(cls, "poll_message_set"):
        cls.poll_message_set("A motion-graph build is under way (Esc cancels it)")
    return False


def _armature(context):
    s = context.scene.keypose
    return s.armature


def _report_warnings(op, warnings, limit=3):
    for w in warnings[:limit]:
        op.report({'WARNING'}, w)
    if len(warnings) > limit:
        op.report({'WARNING'}, f"... and {len(warnings) - limit} more warnings (see the system console)")
        for w in warnings[limit:]:
            print("KeyPose:", w, file=sys.stderr)


# ---------------------------------------------------------------------------
class KEYPOSE_OT_sync_actions(bpy.types.Operator):
    """Refresh the list of source actions of the armature (keeps include toggles)"""
    bl_idname = "keypose.sync_actions"
    bl_label = "Refresh Source Actions"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and context.scene.keypose.armature is not None

    def execute(self, context):
        try:
            settings = context.scene.keypose
            added, removed = scene_read.sync_actions(settings, settings.armature)
        except Exception as exc:
            return _fail(self, exc)
        n = len(settings.actions)
        if not n:
            self.report({'WARNING'}, f"No action animates the bones of {settings.armature.name!r}")
        else:
            self.report({'INFO'}, f"{n} source actions ({len(added)} new, {len(removed)} removed)")
        return {'FINISHED'}


class ModalProgress:
    """A modal operator's timer, progress bar and status-bar line (the
    panel's Build, the first mirrored fill)."""

    def _begin(self, context, seconds, text):
        wm = context.window_manager
        self._timer = wm.event_timer_add(seconds, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        self._status(context, text)

    def _status(self, context, text):
        workspace = getattr(context, "workspace", None)
        if workspace is not None:
            workspace.status_text_set(text)

    def _end(self, context):
        timer = getattr(self, "_timer", None)
        if timer is None:
            return
        wm = context.window_manager
        wm.event_timer_remove(timer)
        self._timer = None
        wm.progress_end()
        self._status(context, None)
        state.tag_redraw(context)


class KEYPOSE_OT_build_graph(ModalProgress, bpy.types.Operator):
    """Read the included actions and key-pose markers and build the motion graph and the latent map
(in the panel: in the background with progress; Esc cancels)"""
    bl_idname = "keypose.build_graph"
    bl_label = "Build Motion Graph"
    bl_options = {'REGISTER', 'UNDO'}

    force: BoolProperty(name="Rebuild", default=False, options={'SKIP_SAVE'},
                        description="Rebuild even when nothing changed")

    STEP_SECONDS = 0.1     # main-thread work per timer tick (reading the actions)
    SHOW_SECONDS = 0.5     # progress shown (panel, status bar) this often

    @classmethod
    def poll(cls, context):
        return _poll_not_building(cls) and _poll_armature(cls, context)

    def execute(self, context):
        """Synchronous (scripts, background mode, the CLI)."""
        try:
            with _Progress(context) as progress:
                build_job.remember(progress)
                entry = pipeline.build_for_scene(context.scene, progress=progress, force=self.force)
                progress.end()
        except Exception as exc:
            return _fail(self, exc)
        return self._built(context, entry, progress)

    def invoke(self, context, event):
        """From the panel: modal, the graph built in a worker thread."""
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._job = build_job.start(context.scene, force=self.force)
        except ValueError as exc:
            return _fail(self, exc)
        self._begin(context, 0.02, "KeyPose: starting the build (Esc: cancel)")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
            self._end(context)
            self.report({'INFO'}, f"Build cancelled after {job.seconds:.1f} s; nothing changed")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if job.finished and job.entry is None:      # stopped by an undo or a file load
            self._end(context)
            self.report({'INFO'}, "Build cancelled (undo or file load); nothing changed")
            return {'CANCELLED'}
        try:
            done = job.advance(self.STEP_SECONDS)
        except Exception as exc:
            self._end(context)
            return _fail(self, exc)
        if done:
            self._end(context)
            return self._built(context, job.entry, job.progress)
        now = time.perf_counter()
        if now - getattr(self, "_shown", 0.0) >= self.SHOW_SECONDS:    # a redraw costs too: not every tick
            self._shown = now
            context.window_manager.progress_update(int(100 * job.progress.fraction))
            self._status(context, f"KeyPose: {job.status()}  (Esc: cancel)")
            state.tag_redraw(context)
        return {'PASS_THROUGH'}      # other handlers' timers too

    def cancel(self, context):
        """Blender ends the operator (file loaded, window closed): stop the build."""
        job = getattr(self, "_job", None)
        if job is not None:
            job.cancel()
        self._end(context)

    def _built(self, context, entry, progress):
        _report_warnings(self, entry.warnings)
        st = entry.graph.stats
        times = ", ".join(f"{name} {seconds:.1f} s" for name, seconds in progress.seconds().items())
        self.report({'INFO'}, f"Motion graph: {st['nodes']} nodes, {st['transitions']} transitions, "
                              + (f"{st['key_poses_reachable']}/{st['key_poses']} key poses reachable"
                                 if st['key_poses'] else "no key poses (graph only)")
                              + (f" ({times})" if times else ""))
        state.refresh_images(context.scene)
        return {'FINISHED'}


class KEYPOSE_OT_generate(bpy.types.Operator):
    """Find the path through the chosen key poses and write it as a new action"""
    bl_idname = "keypose.generate"
    bl_label = "Generate Motion"
    bl_options = {'REGISTER', 'UNDO'}

    # for scripting; empty: the panel's sequence (scene.keypose.sequence)
    from_key: StringProperty(name="From", default="", options={'SKIP_SAVE'},
                             description="Start key pose: a marker name or a type (its first marker)")
    to_key: StringProperty(name="To", default="", options={'SKIP_SAVE'},
                           description="End key pose: a marker name or a type")
    via: StringProperty(name="Via", default="", options={'SKIP_SAVE'},
                        description="Comma-separated key poses visited in between")
    frames: IntProperty(name="Frames", default=0, min=0, options={'SKIP_SAVE'},
                        description="Frames of each segment (0: as fast as possible / the sequence's settings)")
    shortest: BoolProperty(name="Shortest", default=False, options={'SKIP_SAVE'},
                           description="Plain shortest path (do not avoid unrequested key-pose types)")
    output: EnumProperty(name="Output", default='SETTINGS', options={'SKIP_SAVE'}, items=(
        ('SETTINGS', "Panel Setting", "Use the Output setting of the panel"),
        ('ACTIVE', "Active Action", "Assign as the armature's active action"),
        ('NLA', "NLA Strip", "Add as an NLA strip at the current frame")))

    @classmethod
    def poll(cls, context):
        return _poll_not_building(cls) and _poll_armature(cls, context)

    def execute(self, context):
        settings = context.scene.keypose
        if self.from_key or self.to_key:
            if not (self.from_key and self.to_key):
                self.report({'ERROR'}, "Give both From and To (or neither, to use the panel's sequence)")
                return {'CANCELLED'}
            keys = [self.from_key] + [v.strip() for v in self.via.split(",") if v.strip()] + [self.to_key]
            frames = self.frames or None
        else:
            keys, frames = pipeline.sequence_keys(settings)
            if self.frames:
                frames = self.frames
            if len(keys) < 2:
                self.report({'ERROR'}, "Pick a start and an end key pose first (Latent Space panel)")
                return {'CANCELLED'}
        try:
            with _Progress(context) as progress:
                action, report, entry = pipeline.generate_for_scene(
                    context.scene, keys, frames=frames, avoid_unspecified=(False if self.shortest else None),
                    mode=None if self.output == 'SETTINGS' else self.output, progress=progress)
        except Exception as exc:
            return _fail(self, exc)
        _report_warnings(self, entry.warnings, limit=1)
        for key in ("foot_lock_warning", "rig_warning"):
            if report.get(key):
                self.report({'WARNING'}, report[key])
        extra = ""
        if report.get("unspecified_types"):
            extra = f"; passes unrequested {', '.join(report['unspecified_types'])} (no path avoids it)"
        self.report({'INFO'}, f"{action.name}: {report['frames']} frames, {report['transitions']} transitions{extra}")
        state.refresh_images(context.scene)
        return {'FINISHED'}


class KEYPOSE_OT_mark_key_pose(bpy.types.Operator):
    """Add a timeline marker of the chosen key-pose type at the current frame"""
    bl_idname = "keypose.mark_key_pose"
    bl_label = "Mark Key Pose"
    bl_options = {'REGISTER', 'UNDO'}

    type: StringProperty(name="Type", default="", options={'SKIP_SAVE'},
                         description="Key-pose type (empty: the panel's Type)")

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "keypose")

    def execute(self, context):
        scene = context.scene
        kind = key_pose_type(self.type or scene.keypose.mark_type)
        if not kind:
            self.report({'ERROR'}, "Give the key pose a type name (for example 'punch')")
            return {'CANCELLED'}
        frame = scene.frame_current
        there = [m.name for m in scene.timeline_markers if m.frame == frame]
        if there:
            self.report({'ERROR'}, f"Frame {frame} already has marker {there[0]!r}: rename or delete it instead")
            return {'CANCELLED'}
        names = {m.name for m in scene.timeline_markers}
        n = 0
        name = kind
        while name in names:
            n += 1
            name = f"{kind}.{n:03d}"
        marker = scene.timeline_markers.new(name, frame=frame)
        for m in scene.timeline_markers:
            m.select = m == marker
        self.report({'INFO'}, f"Marked {name!r} at frame {frame}")
        state.refresh_images(scene)
        return {'FINISHED'}


class KEYPOSE_PG_bvh_file(bpy.types.PropertyGroup):
    name: StringProperty()


class KEYPOSE_OT_import_bvh(bpy.types.Operator):
    """Import BVH files (or a folder) onto one armature, one NLA strip per file, with optional key-pose markers"""
    bl_idname = "keypose.import_bvh"
    bl_label = "Import BVH Clips"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(subtype='FILE_PATH', options={'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'SKIP_SAVE'})
    files: CollectionProperty(type=KEYPOSE_PG_bvh_file, options={'SKIP_SAVE'})
    filter_glob: StringProperty(default="*.bvh;*.json", options={'HIDDEN'})
    scale_mode: EnumProperty(name="Scale", default='AUTO', items=(
        ('AUTO', "Automatic", "Centimetre data is scaled by 0.01"),
        ('CUSTOM', "Custom", "Use the given scale")))
    scale: FloatProperty(name="Custom Scale", default=1.0, min=1e-6, soft_max=100.0)
    keyposes: StringProperty(name="Key Poses JSON", subtype='FILE_PATH', default="",
                             description="Optional key-pose JSON ({file: [{frame, type}]}): markers for the clips")
    importer: EnumProperty(name="Importer", default='KEYPOSE', items=(
        ('KEYPOSE', "KeyPose", "The add-on's own BVH reader: the same armature and keys as Blender's importer, "
                               "many times faster; strict about malformed files"),
        ('BLENDER', "Blender", "Blender's BVH importer, one file at a time: for files the KeyPose reader refuses")))
    rate_mode: EnumProperty(name="Frame Rate", default='AUTO', items=(
        ('AUTO', "Automatic", "The scene's rate; a scene without animation takes the most common rate of the files"),
        ('SCENE', "Scene", "Keep the scene's rate; files at other rates are resampled to it"),
        ('FILES', "Files", "Set the scene to the most common rate of the files; the others are resampled"),
        ('CUSTOM', "Custom", "Set the scene to the given rate; every file at another rate is resampled")))
    fps: FloatProperty(name="Custom Rate", default=30.0, min=1.0, soft_max=240.0,
                       description="Frames per second of the scene and of every clip (Frame Rate: Custom)")

    @classmethod
    def poll(cls, context):
        return context.scene is not None and (context.object is None or context.object.mode == 'OBJECT')

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def _sources(self):
        names = [f.name for f in self.files if f.name]
        bvh = [n for n in names if n.lower().endswith(".bvh")]
        keyposes = self.keyposes or next((os.path.join(self.directory, n) for n in names
                                          if n.lower().endswith(".json")), "")
        if bvh:
            return [os.path.join(self.directory, n) for n in bvh], keyposes
        if self.filepath and os.path.isfile(self.filepath) and self.filepath.lower().endswith(".bvh"):
            return [self.filepath], keyposes
        folder = self.directory or self.filepath
        return [folder], keyposes

    def execute(self, context):
        sources, keyposes = self._sources()
        scale = "AUTO" if self.scale_mode == 'AUTO' else self.scale
        try:
            with _Progress(context) as progress:
                result = bvh_import.import_bvh(context.scene, sources, scale=scale, keyposes=keyposes or None,
                                               progress=progress, importer=self.importer,
                                               fps=self.fps if self.rate_mode == 'CUSTOM' else self.rate_mode)
            settings = context.scene.keypose
            scene_read.use_imported_armature(settings, result.armature)
        except Exception as exc:
            return _fail(self, exc)
        _report_warnings(self, result.warnings)
        self.report({'INFO'}, f"{result.armature.name}: {len(result.actions)} clips, "
                              f"{len(result.markers)} key-pose markers (scale {result.scale:g}); {result.rate}")
        state.refresh_images(context.scene)
        return {'FINISHED'}


classes = (KEYPOSE_PG_bvh_file, KEYPOSE_OT_sync_actions, KEYPOSE_OT_build_graph, KEYPOSE_OT_generate,
           KEYPOSE_OT_mark_key_pose, KEYPOSE_OT_import_bvh)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def menu_import(self, context):
    self.layout.operator(KEYPOSE_OT_import_bvh.bl_idname, text="BVH Clips onto One Armature (KeyPose)")


def register():
    _register()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    build_job.stop_all()
    cache.clear()
    _unregister()
