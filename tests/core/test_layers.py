"""The add-on's import graph, read statically with ``ast``: the core never
imports Blender, and the glue's modules sit in floors that only import
downwards, with no circle."""
import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[2] / "keypose_addon"
BLENDER_MODULES = {"bpy", "bpy_extras", "bmesh", "mathutils", "gpu", "gpu_extras", "bgl", "blf", "addon_utils"}

# Floors, lowest first: a module may import its own floor or lower ones.
LAYERS = (
    ("core", ("core",)),
    ("compat, dependency check", ("compat", "dependencies")),
    ("scene read/write", ("nla", "scene_read", "scene_fingerprint", "scene_evaluate", "scene_controls", "scene_write",
                          "scene_bake", "scene_channels", "bvh_armature", "bvh_rates", "bvh_import")),
    ("pipeline", ("cache", "pipeline", "build_job", "placement_scene")),
    ("view/state", ("state", "posing", "sequence", "drawing")),
    ("panels/picker/operators", ("properties", "operators", "selection", "ui_lists", "gui", "picker", "ghosts",
                                 "dependency_panel", "suggest_ops", "gapfill_ops", "coverage_ops", "route_view",
                                 "bake_ops")),
    ("cli/registration", ("registration", "cli", "cli_options", "cli_report", "__init__")),
)


def _modules():
    """Dotted name inside the package (``core.graph``, ``gui``) -> file."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name, path):
    """(absolute top-level modules, package-internal modules) ``path`` imports,
    at any depth of the file (function-local imports count too)."""
    package = name.split(".")[:-1] if path.name != "__init__.py" else name.split(".")
    if name == "__init__":
        package = []
    external, internal = set(), set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            external.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            external.add((node.module or "").split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - (node.level - 1)] if node.level > 1 else package
            target = base + (node.module.split(".") if node.module else [])
            if node.module:
                internal.add(".".join(target) or "__init__")
            for alias in node.names:      # from . import gui / from .core import pictures
                internal.add(".".join(target + [alias.name]))
    modules = _modules()
    return external, {m if m in modules else m.rsplit(".", 1)[0] for m in internal
                      if m in modules or m.rsplit(".", 1)[0] in modules}


def _floor(module):
    top = module.split(".")[0]
    for level, (_, members) in enumerate(LAYERS):
        if top in members:
            return level
    raise AssertionError(f"keypose_addon/{module}: not in the layer table of {__file__}")


GRAPH = {name: _imports(name, path) for name, path in _modules().items()}


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if m == "core" or m.startswith("core.")))
def test_core_never_imports_blender(module):
    external, _ = GRAPH[module]
    assert not external & BLENDER_MODULES, f"keypose_addon/{module} imports {sorted(external & BLENDER_MODULES)}"


def test_every_module_has_a_floor():
    for module in GRAPH:
        _floor(module)


def test_no_import_goes_up_a_floor():
    upward = [f"{m} ({LAYERS[_floor(m)][0]}) imports {t} ({LAYERS[_floor(t)][0]})"
              for m, (_, internal) in GRAPH.items() for t in internal if _floor(t) > _floor(m)]
    assert not upward, "imports against the layering:\n" + "\n".join(upward)


def test_no_import_circle():
    edges = {m: {t for t in internal if t != m} for m, (_, internal) in GRAPH.items()}
    # a package imports its own submodules to re-export them: not a circle
    edges = {m: {t for t in ts if not t.startswith(m + ".")} for m, ts in edges.items()}
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(edges.get(m, ())):
            if state.get(t) == "open":
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_the_checker_sees_a_blender_import_and_an_upward_arrow(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    import mathutils\n    from ..gui import x\n", encoding="utf-8")
    external, _ = _imports("core.bad", bad)
    assert "mathutils" in external
    assert _floor("gui") > _floor("core.graph")


def test_the_maths_never_imports_the_pictures():
    maths = [m for m in GRAPH if m.startswith("core.") and not m.startswith("core.pictures")]
    wrong = [f"{m} imports {t}" for m in maths for t in GRAPH[m][1] if t.startswith("core.pictures")]
    assert not wrong, "\n".join(wrong)


def test_files_and_functions_stay_short():
    """No file over 500 lines; a function over 80 lines says why in a comment
    ("Over 80 lines: ...") near its top."""
    long_files, long_functions = [], []
    for name, path in _modules().items():
        lines = path.read_text(encoding="utf-8").split("\n")
        if len(lines) > 500:
            long_files.append(f"{name}: {len(lines)} lines")
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 80:
                head = "\n".join(lines[node.lineno - 1:node.lineno + 30])
                if "Over 80 lines:" not in head:
                    long_functions.append(f"{name}.{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert not long_files and not long_functions, "\n".join(long_files + long_functions)
