"""What the add-on registers when its scientific stack is broken: one sidebar
panel in the KeyPose tab that says which package is wrong and what to do
(see dependencies.py).  Nothing else is registered, so no operator or panel
can fail half-way on a missing or shadowed scipy / scikit-learn."""
import textwrap

import bpy

from . import dependencies


class KEYPOSE_PT_dependencies(bpy.types.Panel):
    bl_label = "KeyPose Motion Graph"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "KeyPose"

    def draw(self, context):
        layout = self.layout
        message = dependencies.problem() or "The add-on's packages work again: restart Blender."
        col = layout.column(align=True)
        col.alert = True
        # a sidebar label does not wrap by itself; about 7 px a character
        width = max(24, int(context.region.width / 7.5)) if context.region else 48
        for i, line in enumerate(textwrap.wrap(message, width)):
            col.label(text=line, icon='ERROR' if i == 0 else 'BLANK1')


classes = (KEYPOSE_PT_dependencies,)
register, unregister = bpy.utils.register_classes_factory(classes)
