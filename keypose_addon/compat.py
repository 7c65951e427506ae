"""The ONE place that knows how the Blender API differs between the versions we
support (Debian's 3.4.1, 4.2 LTS, 4.5 LTS, 5.0).

Everything else in the add-on calls these helpers instead of testing
``bpy.app.version`` itself.

Differences handled here (all measured on the real builds):

* Actions.  Up to 4.3 an action is a flat list ``action.fcurves``.  4.4
  introduced slotted actions: F-curves live in a *channelbag* of a
  (layer, strip, slot); ``action.fcurves`` survives in 4.4/4.5 as a proxy for
  the first slot and is gone in 5.0.  The object picks its slot through
  ``animation_data.action_slot`` (NLA strips through ``strip.action_slot``).
* F-curve groups: ``action.fcurves.new(..., action_group=)`` (<4.4),
  ``channelbag.fcurves.new(data_path, index)`` without a group argument in
  4.4/4.5 (groups via ``channelbag.groups.new`` + ``fcurve.group``), and with
  ``group_name=`` in 5.0.
* Assigning a new action on 4.4+ does not pick a slot unless the slot's name
  matches the object, so the slot is set explicitly (and only when it
  differs: setting ``action_slot`` on an armature object without bones
  crashes bpy 4.5/5.0).
* GPU built-in shader names: ``2D_UNIFORM_COLOR``/``2D_IMAGE`` before 4.0
  (3.4 also accepts the unprefixed names, 4.0 removed the prefixed ones).
* Debian's Blender 3.4.1 runs Python 3.11, where the bundled BVH importer's
  ``open(path, 'rU')`` raises ``ValueError: invalid mode: 'rU'``;
  ``bvh_importer_fixed()`` works around it for the duration of one import.
"""
from __future__ import annotations

import builtins
import contextlib

import addon_utils
import bpy
from bpy_extras import anim_utils

VERSION = tuple(bpy.app.version)
SLOTTED_ACTIONS = VERSION >= (4, 4, 0)
LEGACY_ACTION_FCURVES = hasattr(bpy.types.Action, "fcurves")
GPU_PREFIXED_SHADERS = VERSION < (4, 0, 0)
# checked on the RNA type: reading it on a 3.4 action whose id_root is unset warns
HAS_ACTION_ID_ROOT = "id_root" in bpy.types.Action.bl_rna.properties


# ---------------------------------------------------------------------------
# reading actions
# ---------------------------------------------------------------------------
def _channelbag(action, slot):
    """The channelbag of ``slot`` in the action's first keyframe strip (4.4+)."""
    if slot is None:
        return None
    getter = getattr(anim_utils, "action_get_channelbag_for_slot", None)
    if getter is not None:
        return getter(action, slot)
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    return None


def object_slot(obj, action):
    """The slot of ``action`` that animates ``obj`` (None before 4.4).

    Preference: the slot the object (or one of its NLA strips) uses for this
    action, then a slot named after the object, then the first object slot."""
    if not SLOTTED_ACTIONS:
        return None
    all_slots = action.slots
    if len(all_slots) == 1 and all_slots[0].target_id_type in {'OBJECT', 'UNSPECIFIED'}:
        # the only slot: whatever the object or a strip uses for this action is
        # this slot, and so is the fallback -- without scanning every NLA strip
        # (per action, that scan made reading a library of 1,000 takes quadratic)
        return all_slots[0]
    ad = getattr(obj, "animation_data", None) if obj is not None else None
    if ad is not None:
        if ad.action == action and ad.action_slot is not None:
            return ad.action_slot
        for track in ad.nla_tracks:
            for strip in track.strips:
                if strip.action == action and getattr(strip, "action_slot", None) is not None:
                    return strip.action_slot
    slots = [s for s in action.slots if s.target_id_type in {'OBJECT', 'UNSPECIFIED'}]
    if obj is not None:
        for s in slots:
            if s.identifier == "OB" + obj.name:
                return s
        if ad is not None:
            last = getattr(ad, "last_slot_identifier", "")
            for s in slots:
                if last and s.identifier == last:
                    return s
    return slots[0] if slots else None


def action_fcurves(action, obj=None):
    """List of the F-curves of ``action`` that animate ``obj`` (its slot on 4.4+;
    every F-curve before)."""
    if not SLOTTED_ACTIONS:
        return list(action.fcurves)
    bag = _channelbag(action, object_slot(obj, action))
    return list(bag.fcurves) if bag is not None else []


def all_action_fcurves(action):
    """Every F-curve of every slot (for checksums of source data)."""
    if not SLOTTED_ACTIONS:
        return list(action.fcurves)
    out = []
    for layer in action.layers:
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", ()):
                out.extend(bag.fcurves)
    return out


# ---------------------------------------------------------------------------
# writing actions
# ---------------------------------------------------------------------------
class FCurveWriter:
    """Creates F-curves on a new action for one object's slot.

    ``writer.new(data_path, index, group)`` returns the new F-curve on every
    version; ``writer.slot`` is the slot to assign (None before 4.4)."""

    def __init__(self, action, obj):
        self.action = action
        self.slot = None
        self._bag = None
        self._groups = {}
        if SLOTTED_ACTIONS:
            self.slot = action.slots.new(id_type='OBJECT', name=obj.name)
            layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
            strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type='KEYFRAME')
            self._bag = strip.channelbag(self.slot, ensure=True)

    def new(self, data_path, index=0, group=""):
        if not SLOTTED_ACTIONS:
            return self.action.fcurves.new(data_path, index=index, action_group=group)
        fc = self._bag.fcurves.new(data_path, index=index)
        if group:
            grp = self._groups.get(group)
            if grp is None:
                grp = self._bag.groups.get(group) if hasattr(self._bag.groups, "get") else None
                if grp is None:
                    grp = self._bag.groups.new(group)
                self._groups[group] = grp
            fc.group = grp
        return fc


def new_action_for(obj, name):
    """A new empty action prepared to animate ``obj``: ``(action, writer)``."""
    action = bpy.data.actions.new(name)
    # Before 4.4 the ID type is the action's; from 4.4 the slot carries it, and
    # setting the legacy ``id_root`` (gone in 5.0) would add an empty "Legacy
    # Slot" beside the writer's (and make ``object_slot`` search every strip)
    if HAS_ACTION_ID_ROOT and not SLOTTED_ACTIONS:
        action.id_root = 'OBJECT'
    return action, FCurveWriter(action, obj)


def _set_slot(holder, slot):
    # Only assign when it differs (see the module docstring about the crash).
    if slot is not None and getattr(holder, "action_slot", None) != slot:
        holder.action_slot = slot


def assign_action(obj, action, slot=None):
    """Make ``action`` the object's active action (with its slot on 4.4+)."""
    ad = obj.animation_data or obj.animation_data_create()
    ad.action = action
    if SLOTTED_ACTIONS:
        _set_slot(ad, slot if slot is not None else object_slot(obj, action))
    return ad


def add_nla_strip(obj, action, frame, *, track=None, track_name="", name=None, slot=None):
    """Add ``action`` as an NLA strip starting at scene frame ``frame``.
    A new track is made unless ``track`` is given.  Returns the strip."""
    ad = obj.animation_data or obj.animation_data_create()
    if track is None:
        track = ad.nla_tracks.new()
        if track_name:
            track.name = track_name
    # NlaStrips.new takes an int start on every version.
    strip = track.strips.new(name or action.name, int(round(frame)), action)
    if SLOTTED_ACTIONS:
        _set_slot(strip, slot if slot is not None else object_slot(obj, action))
    return strip


def action_slot_of_strip(strip):
    return getattr(strip, "action_slot", None) if SLOTTED_ACTIONS else None


# ---------------------------------------------------------------------------
# GPU, importer, misc
# ---------------------------------------------------------------------------
def shader_name(kind: str = "UNIFORM_COLOR", dim: int = 2) -> str:
    """Built-in shader identifier: 'UNIFORM_COLOR', 'IMAGE', 'SMOOTH_COLOR',
    'POLYLINE_UNIFORM_COLOR' with the 2D_/3D_ prefix before 4.0."""
    kind = kind.upper()
    if GPU_PREFIXED_SHADERS:
        if kind.startswith("POLYLINE"):
            return "3D_" + kind
        return f"{'2D' if dim == 2 else '3D'}_{kind}"
    return kind


def scene_fps(scene) -> float:
    return float(scene.render.fps) / float(scene.render.fps_base or 1.0)


@contextlib.contextmanager
def bvh_importer_fixed():
    """Lets Blender 3.4's BVH importer run on Python 3.11 (``'rU'`` mode)."""
    module = None
    if VERSION < (3, 6, 0):
        try:
            from io_anim_bvh import import_bvh as module   # here: Blender's bundled add-on, maybe absent
        except ImportError:
            module = None
    if module is None:
        yield
        return

    def _open(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    had = "open" in vars(module)
    old = vars(module).get("open")
    module.open = _open
    try:
        yield
    finally:
        if had:
            module.open = old
        else:
            del module.open


def ensure_bvh_io():
    """Enable the bundled BVH importer/exporter if a user turned it off."""
    if hasattr(bpy.ops.import_anim, "bvh") and _op_exists("import_anim.bvh"):
        return
    addon_utils.enable("io_anim_bvh", default_set=True)


def _op_exists(idname: str) -> bool:
    mod, name = idname.split(".")
    try:
        getattr(getattr(bpy.ops, mod), name).get_rna_type()
        return True
    except (AttributeError, KeyError):
        return False


def temp_override(context=None, **kwargs):
    """``context.temp_override`` (3.2+ on every version we support)."""
    return (context or bpy.context).temp_override(**kwargs)
