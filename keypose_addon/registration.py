"""Registers the add-on's modules in dependency order.

Kept apart from ``__init__`` so that importing the package (for example the
bpy-free core in plain pytest) never imports bpy."""

from . import dependencies

# the set of modules registered by the last register(), unregistered in reverse
_REGISTERED = []


def _modules():
    problem = dependencies.problem()
    if problem:
        # Registering the real modules would import the broken package and
        # fail half-way: show the one line instead (console and panel).
        print(problem)
        from . import dependency_panel   # here: only needed when the stack is broken
        return [dependency_panel]
    # here, not at the top: these modules import scipy / scikit-learn, which must pass the check first
    from . import (bake_ops, coverage_ops, gapfill_ops, ghosts, gui, operators, picker, properties, route_view, selection,
                   suggest_ops)
    # Order matters: properties first (operators and panels read them),
    # operators before the UI, whose panels call them; the suggestions',
    # Continue and Fill and Lost Key Poses panels are sub-panels of the main
    # one, so after gui (Placement: of Generate).
    return [properties, operators, bake_ops, selection, gui, route_view, picker, ghosts, suggest_ops, gapfill_ops, coverage_ops]


def register():
    mods = _modules()
    for mod in mods:
        mod.register()
    _REGISTERED[:] = mods


def unregister():
    for mod in reversed(_REGISTERED):
        mod.unregister()
    _REGISTERED.clear()
