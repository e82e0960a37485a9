"""UI lists: the face regions with their marker counts (draw only)."""

import bpy

from ..operators import regions as regions_ops


class ORTHOFACE_UL_regions(bpy.types.UIList):
    """The 10 face regions of the active take; click one to select its markers"""
    bl_idname = "ORTHOFACE_UL_regions"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        count = regions_ops.region_counts(regions_ops.active_take(context)).get(item.name, 0)
        row = layout.row(align=True)
        row.label(text=item.name.replace("_", " ").title(), icon='DOT' if count else 'BLANK1')
        sub = row.row()
        sub.alignment = 'RIGHT'
        sub.label(text=str(count))


classes = (ORTHOFACE_UL_regions,)
