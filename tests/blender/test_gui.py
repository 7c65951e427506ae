"""The KeyPose sidebar, the selection operators and the picker, in background Blender.

Panel draw code is exercised two ways:

* a REAL ``UILayout``: background Blender has no region to draw into, but
  ``WindowManager.popup_menu`` calls its draw function with a real layout
  before it needs one.  It then crashes while opening the popup, so this runs
  in a child process that draws every KeyPose panel (and every UI list row)
  into that layout, writes what happened to a JSON file and leaves with
  ``os._exit`` before the crash.  Blender reports a wrong property, operator
  or list name on stderr (``rna_uiItemR: property not found``), which the
  test reads.
* a recording layout in this process, which checks every call against RNA:
  property names exist on their data, keyword arguments exist on the
  UILayout function, icons and enum values are valid, operator properties
  exist.  It also lets the test assert what the panels show.
"""
from __future__ import annotations

import importlib
import json
import os
import pathlib
import subprocess
import sys
import textwrap
import types

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIGHTER = ROOT / "sample_blends" / "fighter.blend"


# ---------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------
@pytest.fixture
def mods(addon_module):
    name = addon_module.__name__
    return types.SimpleNamespace(
        gui=importlib.import_module(name + ".gui"),
        selection=importlib.import_module(name + ".selection"),
        picker=importlib.import_module(name + ".picker"),
        state=importlib.import_module(name + ".state"),
        posing=importlib.import_module(name + ".posing"),
        sequence=importlib.import_module(name + ".sequence"),
        ghosts=importlib.import_module(name + ".ghosts"),
    )


def _markers(scene, names):
    for i, n in enumerate(names):
        scene.timeline_markers.new(n, frame=1 + 10 * i)


@pytest.fixture
def marked_scene(clean_scene):
    _markers(clean_scene, ["punch", "kick", "punch.001", "guard", "kick.001"])
    return clean_scene


def _require_build_ops():
    for op in ("build_graph", "generate"):
        try:
            getattr(bpy.ops.keypose, op).get_rna_type()
        except (AttributeError, KeyError):
            pytest.skip(f"keypose.{op} not available in this checkout")


@pytest.fixture
def fighter(clean_scene, mods):
    """sample_blends/fighter.blend with the motion graph built."""
    if not FIGHTER.exists():
        pytest.skip(f"{FIGHTER} missing (tools/make_sample_blend.py)")
    _require_build_ops()
    bpy.ops.wm.open_mainfile(filepath=str(FIGHTER))
    scene = bpy.context.scene
    s = scene.keypose
    if s.armature is None:
        s.armature = bpy.data.objects["Fighter"]
    result = bpy.ops.keypose.build_graph()
    assert result == {'FINISHED'}
    assert mods.state.current_build(scene) is not None
    return scene


def seq(scene):
    return [it.marker for it in scene.keypose.sequence]


# ---------------------------------------------------------------------------
# recording layout (RNA-checked)
# ---------------------------------------------------------------------------
_UIL = bpy.types.UILayout.bl_rna


def _icons():
    return {i.identifier for i in _UIL.functions["label"].parameters["icon"].enum_items}


ICONS = _icons()


class LayoutError(AssertionError):
    pass


class OpProps:
    """Operator properties returned by layout.operator(): assignments checked."""

    def __init__(self, idname):
        mod, name = idname.split(".")
        try:
            rna = getattr(getattr(bpy.ops, mod), name).get_rna_type()
        except (AttributeError, KeyError):
            raise LayoutError(f"layout.operator: unknown operator {idname!r}") from None
        object.__setattr__(self, "_rna", rna)
        object.__setattr__(self, "_idname", idname)
        object.__setattr__(self, "values", {})

    def __setattr__(self, key, value):
        props = self._rna.properties
        if key not in props:
            raise LayoutError(f"operator {self._idname} has no property {key!r}")
        p = props[key]
        if p.type == 'ENUM' and not p.is_enum_flag:
            allowed = {i.identifier for i in p.enum_items}
            if allowed and value not in allowed:
                raise LayoutError(f"{self._idname}.{key} = {value!r}: not one of {sorted(allowed)}")
        self.values[key] = value


class Recorder:
    """Stands in for UILayout; every call is checked and recorded in ``log``."""

    _ATTRS = {"alert", "enabled", "active", "scale_x", "scale_y", "alignment", "use_property_split",
              "use_property_decorate", "operator_context", "emboss", "active_default", "ui_units_x",
              "ui_units_y"}

    def __init__(self, log, uilists):
        object.__setattr__(self, "log", log)
        object.__setattr__(self, "uilists", uilists)

    def __setattr__(self, key, value):
        if key not in self._ATTRS or key not in _UIL.properties:
            raise LayoutError(f"UILayout has no attribute {key!r}")
        self.log.append(("set", key, value))

    def _check_call(self, fname, kwargs):
        if fname not in _UIL.functions:
            raise LayoutError(f"UILayout has no function {fname!r}")
        params = _UIL.functions[fname].parameters
        for k, v in kwargs.items():
            if k not in params:
                raise LayoutError(f"UILayout.{fname}() has no argument {k!r}")
            if k == "icon" and v not in ICONS:
                raise LayoutError(f"UILayout.{fname}(icon={v!r}): no such icon")

    def _child(self, fname, kwargs):
        self._check_call(fname, kwargs)
        self.log.append((fname, kwargs))
        return Recorder(self.log, self.uilists)

    def row(self, **kw):
        return self._child("row", kw)

    def column(self, **kw):
        return self._child("column", kw)

    def box(self, **kw):
        return self._child("box", kw)

    def split(self, **kw):
        return self._child("split", kw)

    def grid_flow(self, **kw):
        return self._child("grid_flow", kw)

    def column_flow(self, **kw):
        return self._child("column_flow", kw)

    def label(self, **kw):
        self._check_call("label", kw)
        self.log.append(("label", kw.get("text", ""), kw.get("icon", "NONE")))

    def separator(self, **kw):
        self._check_call("separator", kw)

    def _check_prop(self, data, prop):
        if data is None:
            raise LayoutError(f"prop({prop!r}) on None")
        if prop not in data.bl_rna.properties:
            raise LayoutError(f"{data.bl_rna.identifier} has no property {prop!r}")
        return data.bl_rna.properties[prop]

    def prop(self, data, prop, **kw):
        self._check_call("prop", kw)
        self._check_prop(data, prop)
        self.log.append(("prop", data.bl_rna.identifier, prop, kw.get("text")))

    def prop_enum(self, data, prop, value, **kw):
        self._check_call("prop_enum", kw)
        p = self._check_prop(data, prop)
        if value not in {i.identifier for i in p.enum_items}:
            raise LayoutError(f"{prop} has no item {value!r}")

    def prop_search(self, data, prop, search_data, search_prop, **kw):
        self._check_call("prop_search", kw)
        self._check_prop(data, prop)
        p = self._check_prop(search_data, search_prop)
        if p.type != 'COLLECTION':
            raise LayoutError(f"prop_search: {search_prop} is not a collection")
        self.log.append(("prop_search", prop, search_prop))

    def operator(self, idname, **kw):
        self._check_call("operator", kw)
        props = OpProps(idname)
        self.log.append(("operator", idname, kw.get("text"), props))
        return props

    def template_icon(self, **kw):
        self._check_call("template_icon", kw)
        if not kw.get("icon_value"):
            raise LayoutError("template_icon without an icon")
        self.log.append(("template_icon", kw["icon_value"], kw.get("scale")))

    def template_list(self, listtype_name, list_id, dataptr, propname, active_dataptr, active_propname,
                      **kw):
        self._check_call("template_list", kw)
        cls = getattr(bpy.types, listtype_name, None)
        if cls is None or not issubclass(cls, bpy.types.UIList):
            raise LayoutError(f"template_list: no registered UIList {listtype_name!r}")
        coll = self._check_prop(dataptr, propname)
        if coll.type != 'COLLECTION':
            raise LayoutError(f"template_list: {propname} is not a collection")
        act = self._check_prop(active_dataptr, active_propname)
        if act.type != 'INT':
            raise LayoutError(f"template_list: {active_propname} is not an int property")
        self.log.append(("template_list", listtype_name, propname))
        self.uilists.append((cls, dataptr, propname, active_dataptr, active_propname))


def fake_uilist(cls, **attrs):
    """An object that behaves like a UIList instance for draw_item / filter_items."""
    ns = types.SimpleNamespace(filter_name="", use_filter_sort_alpha=False, use_filter_invert=False,
                               bitflag_filter_item=1 << 30, layout_type='DEFAULT')
    for key in getattr(cls, "__annotations__", {}):
        ns.__dict__[key] = ""
    ns.__dict__.update(attrs)
    ns.bl_rna = cls.bl_rna          # the list's own RNA: filter_name, filter_type, ...
    for name in ("draw_item", "filter_items", "draw_filter"):
        fn = cls.__dict__.get(name)
        if fn is not None:
            setattr(ns, name, types.MethodType(fn, ns))
    return ns


def draw_all(gui, context=None):
    """Draw every KeyPose panel and every row of every UI list into Recorders.
    Returns {panel idname: log}."""
    context = context or bpy.context
    out = {}
    for cls in gui.PANELS:
        log, lists = [], []
        panel = types.SimpleNamespace(layout=Recorder(log, lists))
        if hasattr(cls, "draw_header"):
            cls.draw_header(panel, context)
        cls.draw(panel, context)
        for lcls, data, propname, adata, aprop in lists:
            ul = fake_uilist(lcls)
            items = getattr(data, propname)
            if "filter_items" in lcls.__dict__:
                flags, order = ul.filter_items(context, data, propname)
                assert len(flags) in (0, len(items)) and len(order) in (0, len(items))
            if "draw_filter" in lcls.__dict__:
                ul.draw_filter(context, Recorder(log, []))
            for i, item in enumerate(items):
                ul.draw_item(context, Recorder(log, []), data, item, 0, adata, aprop, i)
        out[cls.bl_idname] = log
    return out


def labels(log):
    return [entry[1] for entry in log if entry[0] == "label"]


def operators(log):
    return [entry[1] for entry in log if entry[0] == "operator"]


# ---------------------------------------------------------------------------
# panel structure
# ---------------------------------------------------------------------------
def test_panels_are_a_keypose_sidebar_tab_with_sub_panels(mods):
    gui = mods.gui
    ids = [c.bl_idname for c in gui.PANELS]
    assert ids[0] == "KEYPOSE_PT_main"
    for sub in ("KEYPOSE_PT_source", "KEYPOSE_PT_latent", "KEYPOSE_PT_detail", "KEYPOSE_PT_generate",
                "KEYPOSE_PT_graph"):
        assert sub in ids
    for cls in gui.PANELS:
        registered = getattr(bpy.types, cls.bl_idname)
        assert registered.bl_space_type == 'VIEW_3D' and registered.bl_region_type == 'UI'
        assert registered.bl_category == "KeyPose"
        if cls.bl_idname != "KEYPOSE_PT_main":
            assert registered.bl_parent_id in ids[:ids.index(cls.bl_idname)]
    assert isinstance(getattr(bpy.types, "KEYPOSE_UL_key_poses"), type)


def test_every_operator_has_a_readable_name_and_tooltip(mods):
    for module in (mods.selection, mods.picker, mods.ghosts):
        for cls in module.classes:
            if not issubclass(cls, bpy.types.Operator):
                continue
            assert cls.bl_idname.startswith("keypose.")
            assert cls.bl_label and cls.bl_label[0].isupper()
            assert (cls.__doc__ or "").strip(), f"{cls.bl_idname} has no tooltip"
            assert 'UNDO' in cls.bl_options and 'REGISTER' in cls.bl_options


# ---------------------------------------------------------------------------
# draw code, recording layout
# ---------------------------------------------------------------------------
def test_draw_empty_scene(clean_scene, mods):
    logs = draw_all(mods.gui)
    assert "Choose the source armature below" in labels(logs["KEYPOSE_PT_main"])
    assert any("Build the motion graph" in t for t in labels(logs["KEYPOSE_PT_latent"]))
    assert "Choose a start and an end pose" in labels(logs["KEYPOSE_PT_generate"])


def test_draw_marker_summary_and_lists(marked_scene, mods):
    s = marked_scene.keypose
    s.key_pose_index = 1
    bpy.ops.keypose.sequence_set_start(marker="kick")
    bpy.ops.keypose.sequence_set_end(marker="guard")
    logs = draw_all(mods.gui)
    src = labels(logs["KEYPOSE_PT_source"])
    assert "Key poses: 5 markers, 3 types" in src
    assert "guard  1" in src and "kick  2" in src and "punch  2" in src
    latent = labels(logs["KEYPOSE_PT_latent"])
    # the sequence rows and the key-pose rows were drawn
    assert "Start" in latent and "End" in latent and "kick" in latent and "guard" in latent
    assert "keypose.sequence_set_start" in operators(logs["KEYPOSE_PT_latent"])
    assert "keypose.pick_pose" in operators(logs["KEYPOSE_PT_latent"])


def test_draw_last_report(clean_scene, mods):
    clean_scene.keypose.last_report = json.dumps({
        "action": "KeyPose punch-guard", "frames": 45, "fps": 30, "via": ["punch", "guard"],
        "unspecified_types": ["kick"], "transitions": 2, "max_joint_jump_m": 0.0123,
        "foot_skate_m_s": 0.04})
    out = labels(draw_all(mods.gui)["KEYPOSE_PT_generate"])
    assert "Duration: 45 frames (1.50 s)" in out
    assert "Path: punch \u2192 guard" in out
    assert "Unrequested: kick (no path avoids it)" in out
    assert "Max jump: 0.012 m" in out
    assert "Transitions: 2" in out
    # the cost used is part of the line when it was not the default
    clean_scene.keypose.last_report = json.dumps({"frames": 45, "transitions": 3, "transition_cost": 6.0})
    assert "Transitions: 3 (cost 6 f)" in labels(draw_all(mods.gui)["KEYPOSE_PT_generate"])
    # and the Generate panel draws the setting itself, in seconds with its frames beside
    clean_scene.render.fps, clean_scene.render.fps_base = 30, 1.0
    drawn = draw_all(mods.gui)["KEYPOSE_PT_generate"]
    assert any(e[0] == "prop" and e[2] == "transition_cost_s" for e in drawn)
    assert "20 fr" in labels(drawn) and "6 fr (window)" in labels(drawn)
    clean_scene.render.fps = 60                    # the same seconds, twice the frames
    assert "40 fr" in labels(draw_all(mods.gui)["KEYPOSE_PT_generate"])
    clean_scene.keypose.last_report = "not json"
    draw_all(mods.gui)  # a broken report never breaks the panel


def test_recorder_catches_wrong_names(clean_scene):
    """The checker itself: a wrong property / operator / icon fails."""
    rec = Recorder([], [])
    with pytest.raises(LayoutError):
        rec.prop(clean_scene.keypose, "no_such_setting")
    with pytest.raises(LayoutError):
        rec.operator("keypose.no_such_operator")
    with pytest.raises(LayoutError):
        rec.label(text="x", icon="NO_SUCH_ICON")
    with pytest.raises(LayoutError):
        rec.operator("keypose.sequence_move").direction = 'SIDEWAYS'


# ---------------------------------------------------------------------------
# draw code, real layout (child process)
# ---------------------------------------------------------------------------
_CHILD = textwrap.dedent(r'''
    import json, os, sys, traceback, types
    out_path, addon_parent, addon_name, site, blend, build = sys.argv[sys.argv.index("--") + 1:]
    if site:
        sys.path.insert(0, site)
    sys.path.insert(0, addon_parent)
    import bpy, importlib
    report = {"panels": [], "rows": 0, "errors": []}
    try:
        if blend:
            bpy.ops.wm.open_mainfile(filepath=blend)
        mod = importlib.import_module(addon_name)
        mod.register()
        scene = bpy.context.scene
        if blend and build == "1":
            if scene.keypose.armature is None:
                scene.keypose.armature = bpy.data.objects["Fighter"]
            report["build"] = sorted(bpy.ops.keypose.build_graph())
            names = [m.name for m in scene.timeline_markers]
            bpy.ops.keypose.sequence_set_start(marker=names[0])
            bpy.ops.keypose.sequence_set_end(marker=names[-1])
            bpy.ops.keypose.sequence_append(marker=names[1])
            scene.keypose.key_pose_index = 0
            bpy.ops.keypose.detail_find(mode='NEARBY', marker=names[0])
        else:
            for i, n in enumerate(["punch", "kick", "punch.001"]):
                scene.timeline_markers.new(n, frame=1 + 5 * i)
            bpy.ops.keypose.sequence_set_start(marker="kick")
        gui = importlib.import_module(addon_name + ".gui")
    except Exception:
        report["errors"].append(traceback.format_exc())
        open(out_path, "w").write(json.dumps(report)); sys.stdout.flush(); os._exit(3)

    class Real:
        """The real layout, except template_list: without a region that
        segfaults in background, so its arguments are checked against RNA
        here and its rows are drawn below, into the real layout."""
        def __init__(self, layout):
            object.__setattr__(self, "_l", layout)
        def __getattr__(self, name):
            if name == "template_list":
                return self._template_list
            attr = getattr(self._l, name)
            if not callable(attr):
                return attr
            def call(*a, **kw):
                out = attr(*a, **kw)
                return Real(out) if isinstance(out, bpy.types.UILayout) else out
            return call
        def __setattr__(self, name, value):
            setattr(self._l, name, value)
        def _template_list(self, listtype, list_id, data, prop, adata, aprop, **kw):
            cls = getattr(bpy.types, listtype, None)
            assert cls is not None and issubclass(cls, bpy.types.UIList), listtype
            assert data.bl_rna.properties[prop].type == 'COLLECTION', prop
            assert adata.bl_rna.properties[aprop].type == 'INT', aprop
            report.setdefault("lists", []).append(listtype)

    def draw(menu, context):
        try:
            for cls in gui.PANELS:
                box = Real(menu.layout.column())
                panel = types.SimpleNamespace(layout=box)
                if hasattr(cls, "draw_header"):
                    cls.draw_header(panel, context)
                cls.draw(panel, context)
                report["panels"].append(cls.bl_idname)
            # every UI list row, drawn into the real layout too
            lists = [("KEYPOSE_UL_key_poses", scene, "timeline_markers", scene.keypose, "key_pose_index"),
                     ("KEYPOSE_UL_sequence", scene.keypose, "sequence", scene.keypose, "sequence_index"),
                     ("KEYPOSE_UL_actions", scene.keypose, "actions", scene.keypose, "action_index"),
                     ("KEYPOSE_UL_detail", scene.keypose_detail, "items", scene.keypose_detail, "index")]
            for lname, data, prop, adata, aprop in lists:
                cls = getattr(bpy.types, lname)
                ns = types.SimpleNamespace(filter_name="", use_filter_sort_alpha=False,
                                           bitflag_filter_item=1 << 30, filter_type="")
                for fn in ("draw_item", "filter_items", "draw_filter"):
                    if fn in cls.__dict__:
                        setattr(ns, fn, types.MethodType(cls.__dict__[fn], ns))
                # (draw_filter needs a real UIList instance for its props:
                # covered by the recording layout and the Xvfb test)
                if hasattr(ns, "filter_items"):
                    ns.filter_items(context, data, prop)
                for i, item in enumerate(getattr(data, prop)):
                    ns.draw_item(context, menu.layout.row(), data, item, 0, adata, aprop, i)
                    report["rows"] += 1
        except Exception:
            report["errors"].append(traceback.format_exc())
        open(out_path, "w").write(json.dumps(report))
        sys.stdout.flush(); sys.stderr.flush()
        os._exit(0)   # before popup_menu goes on and crashes without a region

    bpy.context.window_manager.popup_menu(draw, title="KeyPose draw test")
    report["errors"].append("popup_menu did not call draw")
    open(out_path, "w").write(json.dumps(report)); sys.stdout.flush(); os._exit(4)
''')


def _child_command(script, args):
    if bpy.app.binary_path and "blender" in os.path.basename(bpy.app.binary_path).lower():
        return [bpy.app.binary_path, "--background", "--factory-startup", "--python", str(script), "--", *args]
    return [sys.executable, str(script), "--", *args]


def _extension_site():
    if bpy.app.version < (4, 2, 0):
        return ""          # legacy add-on on the system's scipy
    base = pathlib.Path(bpy.utils.user_resource("EXTENSIONS")) / ".local"
    found = sorted(base.glob("lib/python*/site-packages"))
    return str(found[0]) if found else ""


def _run_real_layout(tmp_path, addon_root, blend="", build=False):
    script = tmp_path / "draw_child.py"
    script.write_text(_CHILD)
    out = tmp_path / "draw.json"
    args = [str(out), str(addon_root.parent), addon_root.name, _extension_site(), str(blend),
            "1" if build else "0"]
    env = dict(os.environ)
    env.pop("BLENDER_USER_SCRIPTS", None)
    proc = subprocess.run(_child_command(script, args), capture_output=True, text=True, timeout=600,
                          env=env, cwd=str(tmp_path))
    assert out.exists(), f"child wrote no report (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    report = json.loads(out.read_text())
    assert not report["errors"], "\n".join(report["errors"])
    text = proc.stdout + proc.stderr
    bad = [ln for ln in text.splitlines()
           if "property not found" in ln or "unknown operator" in ln or "missing srna" in ln
           or "List type" in ln and "not found" in ln or "unknown uilisttype" in ln
           or ln.startswith("Traceback") or "Error:" in ln and "rna_ui" in ln]
    assert not bad, "draw problems reported by Blender:\n" + "\n".join(bad)
    return report


def test_draw_into_real_layout(tmp_path, addon_root, addon_module):
    report = _run_real_layout(tmp_path, addon_root)
    assert report["panels"] == [c.bl_idname for c in importlib.import_module(addon_module.__name__ + ".gui").PANELS]
    assert report["rows"] >= 4   # 3 key poses + the start row


def test_draw_built_fighter_into_real_layout(tmp_path, addon_root, addon_module):
    if not FIGHTER.exists():
        pytest.skip(f"{FIGHTER} missing")
    _require_build_ops()
    report = _run_real_layout(tmp_path, addon_root, blend=FIGHTER, build=True)
    assert report["build"] == ["FINISHED"]
    assert len(report["panels"]) == len(importlib.import_module(addon_module.__name__ + ".gui").PANELS)
    assert report["rows"] > 10


# ---------------------------------------------------------------------------
# selection operators (no window needed)
# ---------------------------------------------------------------------------
def test_start_end_append_from_marker_or_active_list_row(marked_scene):
    s = marked_scene.keypose
    s.key_pose_index = marked_scene.timeline_markers.find("kick")
    assert bpy.ops.keypose.sequence_set_start() == {'FINISHED'}       # active row
    assert seq(marked_scene) == ["kick"]
    bpy.ops.keypose.sequence_set_end(marker="guard")
    assert seq(marked_scene) == ["kick", "guard"]
    bpy.ops.keypose.sequence_append(marker="punch.001")
    assert seq(marked_scene) == ["kick", "guard", "punch.001"]
    bpy.ops.keypose.sequence_set_end(marker="punch")                   # replaces the end only
    assert seq(marked_scene) == ["kick", "guard", "punch"]
    bpy.ops.keypose.sequence_set_start(marker="kick.001")              # replaces the start only
    assert seq(marked_scene) == ["kick.001", "guard", "punch"]


def test_end_before_start_leaves_an_empty_start_slot(marked_scene):
    bpy.ops.keypose.sequence_set_end(marker="guard")
    assert seq(marked_scene) == ["", "guard"]
    bpy.ops.keypose.sequence_set_start(marker="punch")
    assert seq(marked_scene) == ["punch", "guard"]


def test_reorder_swap_remove_clear(marked_scene):
    for name in ("punch", "kick", "guard"):
        bpy.ops.keypose.sequence_append(marker=name)
    s = marked_scene.keypose
    s.sequence_index = 2
    bpy.ops.keypose.sequence_move(direction='UP')
    assert seq(marked_scene) == ["punch", "guard", "kick"] and s.sequence_index == 1
    s.sequence[2].frames = 40
    bpy.ops.keypose.sequence_swap()
    assert seq(marked_scene) == ["kick", "guard", "punch"]
    assert [it.frames for it in s.sequence] == [0, 0, 40]   # segment lengths stay with their slot
    s.sequence_index = 0
    assert bpy.ops.keypose.sequence_move(direction='UP') == {'CANCELLED'}   # a warning, no change
    assert seq(marked_scene) == ["kick", "guard", "punch"]
    bpy.ops.keypose.sequence_remove(index=1)
    assert seq(marked_scene) == ["kick", "punch"]
    bpy.ops.keypose.sequence_clear()
    assert seq(marked_scene) == []
    assert not bpy.ops.keypose.sequence_clear.poll()


def test_errors_are_reported_not_raised_as_tracebacks(marked_scene):
    with pytest.raises(RuntimeError, match="No timeline marker named 'nope'"):
        bpy.ops.keypose.sequence_set_start(marker="nope")
    marked_scene.keypose.key_pose_index = 99
    with pytest.raises(RuntimeError, match="No key pose chosen"):
        bpy.ops.keypose.sequence_append()
    assert not bpy.ops.keypose.pick_pose.poll()          # no armature chosen
    with pytest.raises(RuntimeError, match="Build the motion graph first"):
        bpy.ops.keypose.detail_find(mode='NEARBY', marker="punch")


def test_selection_is_undoable_state_on_the_scene(marked_scene):
    """Selections live in scene.keypose (saved with the .blend), not in module globals."""
    bpy.ops.keypose.sequence_set_start(marker="punch")
    bpy.ops.keypose.set_map_type(type="kick")
    assert marked_scene.keypose.map_type == "kick"
    assert marked_scene.keypose.sequence[0].marker == "punch"


# ---------------------------------------------------------------------------
# with a built motion graph (sample_blends/fighter.blend)
# ---------------------------------------------------------------------------
def _uv_of(scene, mods, name):
    view = mods.state.current_build(scene)
    lmap = view.latent_map(mods.state.map_types(scene))
    return lmap.position(view.key_pose_index(name))


def test_map_image_drawn_after_build_and_updated_by_selection(fighter, mods):
    state = mods.state
    scene = fighter
    img = bpy.data.images.get(state.MAP_IMAGE)
    if img is None:      # the build operator may leave drawing to the panel's first refresh
        state.refresh_images(scene)
        img = bpy.data.images[state.MAP_IMAGE]
    size = scene.keypose.map_size
    assert tuple(img.size) == (size, size)
    before = np.empty(size * size * 4, dtype=np.float32)
    img.pixels.foreach_get(before)
    assert before.reshape(-1, 4)[:, :3].std() > 0.02           # a picture, not a blank
    view = state.current_build(scene)
    name = view.key_pose_name(view.reachable()[0])
    bpy.ops.keypose.sequence_set_start(marker=name)
    after = np.empty_like(before)
    img.pixels.foreach_get(after)
    changed = np.abs(after - before).reshape(size, size, 4).max(axis=2) > 1e-3
    assert changed.any()
    # the change is around the start pose's point on the map (v is top->bottom,
    # Blender's pixel rows bottom->top)
    u, v = _uv_of(scene, mods, name)
    rows, cols = np.nonzero(changed)
    cy, cx = (1.0 - v) * size, u * size
    near = np.hypot(rows - cy, cols - cx) < size * 0.12
    assert near.mean() > 0.5
    # the exact picture the rasteriser draws
    version, rgba = state.last_pixels(state.MAP_IMAGE)
    np.testing.assert_allclose(after.reshape(size, size, 4), rgba[::-1] / 255.0, atol=1.0 / 255)


def test_undo_redraws_the_map_for_the_restored_selection(fighter, mods):
    """Ctrl+Z after picking a start: the map must not keep showing the
    undone start (pictures are not undo data; a handler redraws them)."""
    scene = fighter
    state = mods.state
    state.refresh_images(scene)
    _, before = state.last_pixels(state.MAP_IMAGE)
    before = before.copy()
    view = state.current_build(scene)
    name = view.key_pose_name(view.reachable()[0])
    bpy.ops.ed.undo_push(message="before the pick")
    assert bpy.ops.keypose.sequence_set_start('EXEC_DEFAULT', True, marker=name) == {'FINISHED'}
    _, picked = state.last_pixels(state.MAP_IMAGE)
    assert not np.array_equal(picked, before)
    bpy.ops.ed.undo()
    scene = bpy.context.scene
    assert seq(scene) in ([], [""])
    _, after = state.last_pixels(state.MAP_IMAGE)
    assert np.array_equal(after, before)
    bpy.ops.ed.redo()
    assert seq(bpy.context.scene)[0] == name
    assert np.array_equal(state.last_pixels(state.MAP_IMAGE)[1], picked)


def test_pick_pose_execute_sets_start_end_append_at_map_points(fighter, mods):
    scene = fighter
    view = mods.state.current_build(scene)
    names = [view.key_pose_name(k) for k in view.reachable()]
    a, b, c = names[0], names[len(names) // 2], names[-1]
    ua, va = _uv_of(scene, mods, a)
    assert bpy.ops.keypose.pick_pose(u=ua, v=va, mode='START') == {'FINISHED'}
    ub, vb = _uv_of(scene, mods, b)
    bpy.ops.keypose.pick_pose(u=ub + 1e-4, v=vb - 1e-4, mode='END')
    assert seq(scene) == [a, b]
    uc, vc = _uv_of(scene, mods, c)
    scene.keypose.pick_mode = 'APPEND'
    bpy.ops.keypose.pick_pose(u=uc, v=vc)                       # DEFAULT: the panel's pick mode
    assert seq(scene) == [a, b, c]
    with pytest.raises(RuntimeError, match="Give map coordinates"):
        bpy.ops.keypose.pick_pose()


def test_map_zoom_operator_and_picks_in_map_coordinates(fighter, mods):
    """keypose.map_zoom magnifies the map about a point (the picture changes
    and says so), a scripted pick still means whole-map coordinates, zooming
    out or switching the map shows the whole map again."""
    scene = fighter
    s = scene.keypose
    state = mods.state
    view = state.current_build(scene)
    k = view.reachable()[0]
    name = view.key_pose_name(k)
    u, v = _uv_of(scene, mods, name)
    _, whole = state.last_pixels(state.MAP_IMAGE)
    whole = whole.copy()
    # zoom about the pose's own image point: it stays under it
    assert bpy.ops.keypose.map_zoom(factor=4.0, x=u, y=v) == {'FINISHED'}
    assert s.map_zoom == pytest.approx(4.0)
    mv = state.map_view(scene)
    assert mv.to_map(u, v) == pytest.approx((u, v), abs=1e-5)
    _, zoomed = state.last_pixels(state.MAP_IMAGE)
    assert np.abs(zoomed.astype(int) - whole.astype(int)).max() > 0
    assert bpy.ops.keypose.pick_pose(u=u, v=v, mode='START') == {'FINISHED'}
    assert seq(scene)[0] == name
    bpy.ops.keypose.map_zoom(factor=0.5)
    assert s.map_zoom == pytest.approx(2.0)
    bpy.ops.keypose.map_zoom(factor=0.0)
    assert s.map_zoom == 1.0 and tuple(s.map_centre) == pytest.approx((0.5, 0.5))
    bpy.ops.keypose.map_zoom(factor=3.0, x=0.2, y=0.8)
    bpy.ops.keypose.set_map_type(type=view.db.types[0])
    assert s.map_zoom == 1.0                                    # another map starts whole
    bpy.ops.keypose.set_map_type(type="")


def test_pick_respects_the_type_filter(fighter, mods):
    scene = fighter
    view = mods.state.current_build(scene)
    kind = view.db.types[0]
    bpy.ops.keypose.set_map_type(type=kind)
    for u, v in ((0.1, 0.1), (0.5, 0.5), (0.9, 0.8)):
        bpy.ops.keypose.pick_pose(u=u, v=v, mode='START')
        k = view.key_pose_index(seq(scene)[0])
        assert view.db.key_poses[k].type == kind


def test_detail_nearby_lists_ghosts_and_selecting_previews(fighter, mods):
    scene = fighter
    view = mods.state.current_build(scene)
    name = view.key_pose_name(view.reachable()[0])
    scene.keypose.detail_count = 5
    assert bpy.ops.keypose.detail_find(mode='NEARBY', marker=name) == {'FINISHED'}
    det = scene.keypose_detail
    assert len(det.items) == 5 and det.source == name
    dists = [it.distance for it in det.items]
    assert dists == sorted(dists)
    colours = {tuple(round(c, 3) for c in it.color) for it in det.items}
    assert len(colours) == 5                                    # one colour per ghost
    bpy.ops.keypose.detail_select(index=3)
    assert det.index == 3 and scene.frame_current == det.items[3].scene_frame
    # the ghosts: the key pose's own posture aligned onto itself stays put,
    # the others land on it (same floor position of the root)
    kp = view.db.key_poses[view.key_pose_index(name)]
    ref = view.db.positions(kp.clip)[kp.row]
    ghosts = mods.ghosts.ghost_positions(view, list(det.items), key_pose=view.key_pose_index(name))
    assert ghosts.shape == (5,) + ref.shape
    root = view.db.root
    floor = list(view.db.floor)
    assert np.abs(ghosts[:, root, floor] - ref[root, floor]).max() < 0.5
    # in the viewport they stand in a row beside it, 0.8 m apart, same height
    row = mods.ghosts.ghost_positions(view, list(det.items), key_pose=view.key_pose_index(name),
                                      spacing=0.8)
    shift = row[:, root] - ghosts[:, root]
    np.testing.assert_allclose(np.linalg.norm(shift, axis=1), [0.8, 0.8, 1.6, 1.6, 2.4], atol=1e-9)
    np.testing.assert_allclose(shift[:, view.db.up], 0.0, atol=1e-9)
    assert np.dot(shift[0], shift[1]) < 0          # first two on opposite sides
    bpy.ops.keypose.detail_clear()
    assert len(det.items) == 0


def test_detail_target_with_empty(fighter, mods):
    scene = fighter
    s = scene.keypose
    view = mods.state.current_build(scene)
    hand = next(n for n in view.db.skeleton.names if "hand" in n.lower())
    s.target_bone = hand
    empty = bpy.data.objects.new("Target", None)
    scene.collection.objects.link(empty)
    arm = s.armature
    here = mods.posing.armature_positions(arm, view.db.skeleton.names)
    j = view.db.skeleton.names.index(hand)
    empty.location = here[j]                  # where the hand is now
    s.target_object = empty
    bpy.context.view_layer.update()
    assert bpy.ops.keypose.detail_find(mode='TARGET') == {'FINISHED'}
    det = scene.keypose_detail
    assert len(det.items) == s.detail_count
    # the best match puts the hand within a few cm of where it is now (the
    # current frame's posture is a candidate if it lies on the graph)
    assert det.items[0].distance < 0.15
    s.target_bone = ""
    with pytest.raises(RuntimeError, match="Choose the body part"):
        bpy.ops.keypose.detail_find(mode='TARGET')


def test_overlay_geometry_round_trip(mods):
    p = mods.picker
    rect = p.overlay_rect(1300, 850, left_inset=40, right_inset=300)
    x, y, w, h = rect
    assert x >= 40 and x + w <= 1300 - 300 and y + h <= 850
    for u, v in ((0.0, 0.0), (0.25, 0.75), (1.0, 1.0)):
        mx, my = p.uv_to_region(rect, u, v)
        assert p.region_to_uv(rect, mx, my) == pytest.approx((u, v))
    # v grows downwards on the map, Blender's y upwards
    assert p.uv_to_region(rect, 0.5, 0.0)[1] > p.uv_to_region(rect, 0.5, 1.0)[1]
    assert p.region_to_uv(rect, x - 5, y) is None
