"""Registers the add-on's modules in dependency order.

Kept apart from ``__init__`` so that importing the package (for example the
bpy-free core in plain pytest) never imports bpy."""


def _modules():
    # Order matters: properties first (operators and panels read them).
    from . import properties
    mods = [properties]
    # operators (issue 6): before the UI, whose panels call them
    from . import operators
    mods += [operators]
    # UI (issue 7): after the operators, which the panels call
    from . import selection, gui, picker
    mods += [selection, gui, picker]
    from . import gapfill_ops   # Continue and Fill: a sub-panel of the main panel, so after gui
    mods += [gapfill_ops]
    return mods


def register():
    for mod in _modules():
        mod.register()


def unregister():
    for mod in reversed(_modules()):
        mod.unregister()
