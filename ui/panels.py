"""The 3D Viewport sidebar tab "OrthoFace", in workflow order (``bl_order``, :data:`ORDER`): Take, Regions, Model,
Curves (ui/curves.py), Weights, Preview (ui/preview.py), Output. Draw only: no data changes, no math (counts,
slider names and the stored model's statistics are read through the operators' helpers)."""

import bpy

from .. import props, schema
from ..core.regions import LOWER_FACE, REGION_COLORS, REGION_NAMES, UPPER_FACE
from ..operators import animator_tools, backups, base
from ..operators import live as live_ops
from ..operators import model as model_ops
from ..operators import regions as regions_ops
from ..operators.take_data import take_markers

CATEGORY = "OrthoFace"
#: The sidebar's panels in workflow order: each panel's ``bl_order``.
ORDER = {name: i for i, name in enumerate(("Take", "Regions", "Model", "Curves", "Weights", "Preview", "Output"))}


def _title(name: str) -> str:
    return name.replace("_", " ").title()


def _stored_model(obj):
    if obj is None:
        return None
    try:
        return model_ops.get_model(obj)
    except base.OrthoFaceError:
        return None


class _OrthoFacePanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = CATEGORY


class VIEW3D_PT_orthoface(_OrthoFacePanel, bpy.types.Panel):
    """Facial motion capture editing with orthogonal blendshapes"""
    bl_idname = "VIEW3D_PT_orthoface"
    bl_label = "OrthoFace"

    def draw(self, context):
        row = self.layout.row(align=True)
        row.operator("import_anim.facial_mocap", text="Import Facial Mocap", icon='IMPORT')
        row.operator("orthoface.import_demo_take", text="Demo", icon='USER')


class VIEW3D_PT_orthoface_take(_OrthoFacePanel, bpy.types.Panel):
    """The active take: its rate and frames"""
    bl_idname = "VIEW3D_PT_orthoface_take"
    bl_label = "Take"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_order = ORDER["Take"]

    def draw(self, context):
        layout = self.layout
        take = base.active_take(context)
        if base.takes():
            row = layout.row(align=True)
            row.label(text="Take")
            row.operator_menu_enum("orthoface.set_active_take", "take", text=take.name if take else "Choose",
                                   icon='OUTLINER_COLLECTION')
        if take is None:
            layout.label(text="No take: import one", icon='INFO')
            return
        info = schema.read_take_info(take)
        col = layout.column(align=True)
        col.label(text=f"Rate: {info.rate:g} Hz")
        start, step, n_frames = info.frame_start, info.frame_step, info.n_frames
        col.label(text=f"Frames: {n_frames} ({start:g} to {start + step * max(n_frames - 1, 0):g})")
        col.label(text=f"Markers: {len(take_markers(take))}")
        if info.stabilized:
            col.label(text="Head motion removed", icon='CHECKMARK')
        else:
            layout.operator("orthoface.stabilize_head", icon='CON_CHILDOF')


class VIEW3D_PT_orthoface_regions(_OrthoFacePanel, bpy.types.Panel):
    """Face regions of the active take's markers: click a region to select its markers"""
    bl_idname = "VIEW3D_PT_orthoface_regions"
    bl_label = "Regions"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_order = ORDER["Regions"]

    def draw(self, context):
        layout = self.layout
        counts = regions_ops.region_counts(base.active_take(context))
        col = layout.column(align=True)
        for region in REGION_NAMES:
            row = col.row(align=True)
            op = row.operator("orthoface.select_region", text=_title(region),
                              icon='DOT' if counts[region] else 'BLANK1', emboss=False)
            op.region = region
            sub = row.row()
            sub.alignment = 'RIGHT'
            sub.label(text=str(counts[region]))
        row = layout.row(align=True)
        row.operator("orthoface.auto_regions", icon='AUTO')
        row.operator_menu_enum("orthoface.assign_region", "region", text="Assign", icon='GROUP_VERTEX')


class VIEW3D_PT_orthoface_model(_OrthoFacePanel, bpy.types.Panel):
    """Build the blendshape model, project the take onto it, and put back earlier weight curves"""
    bl_idname = "VIEW3D_PT_orthoface_model"
    bl_label = "Model"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_order = ORDER["Model"]

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "orthoface", None)
        if settings is None:
            return
        col = layout.column(align=True)
        for name in props.BUILD_OPTION_NAMES:
            if name not in props.ADVANCED_BUILD_OPTIONS:
                col.prop(settings, name)
        op = layout.operator("orthoface.build_model", icon='MESH_DATA')
        for name in props.BUILD_OPTION_NAMES:
            setattr(op, name, getattr(settings, name))
        layout.prop(settings, "model")
        obj = base.active_model_object(context)
        model = _stored_model(obj)
        if model is None:
            return
        layout.operator("orthoface.project_take", icon='SHAPEKEY_DATA')
        if model_ops.has_projection(obj):
            row = layout.row(align=True)
            op = row.operator("orthoface.set_neutral_frame", text=f"Neutral: Frame {context.scene.frame_current}",
                              icon='ARMATURE_DATA')
            op.model, op.frame = obj.name, -1
            if schema.NEUTRAL_FRAME_KEY in obj:
                row.label(text=f"(now {obj[schema.NEUTRAL_FRAME_KEY]:g})")
        kept = backups.backups_of(obj)
        if kept:
            box = layout.box()
            box.label(text=f"Weights backups: {len(kept)} (newest: {kept[0].name})", icon='FILE_BACKUP')
            op = box.operator("orthoface.restore_weights_backup", icon='RECOVER_LAST')
            op.model, op.backup = obj.name, kept[0].name


class VIEW3D_PT_orthoface_model_advanced(_OrthoFacePanel, bpy.types.Panel):
    """Build options only the Exact edit and Paper propagation methods use"""
    bl_idname = "VIEW3D_PT_orthoface_model_advanced"
    bl_label = "Advanced"
    bl_parent_id = "VIEW3D_PT_orthoface_model"
    bl_options = {'DEFAULT_CLOSED'}
    bl_order = 0

    def draw(self, context):
        settings = getattr(context.scene, "orthoface", None)
        if settings is None:
            return
        col = self.layout.column(align=True)
        col.label(text="Used by Exact edit and Paper only")
        for name in props.ADVANCED_BUILD_OPTIONS:
            col.prop(settings, name)


class VIEW3D_PT_orthoface_model_variance(_OrthoFacePanel, bpy.types.Panel):
    """How much of each region's motion the model's blendshapes keep"""
    bl_idname = "VIEW3D_PT_orthoface_model_variance"
    bl_label = "Motion Kept"
    bl_parent_id = "VIEW3D_PT_orthoface_model"
    bl_options = {'DEFAULT_CLOSED'}
    bl_order = 1

    def draw(self, context):
        layout = self.layout
        model = _stored_model(base.active_model_object(context))
        if model is None:
            layout.label(text="Build a model first", icon='INFO')
            return
        layout.label(text=f"Variance retained ({model.n_frames_fit} frames)")
        for node in [*model.hierarchy.internal, *model.region_names]:
            row = layout.row()
            row.label(text=f"{_title(node)} ({model.components[node]})")
            row.progress(factor=float(model.variance_retained[node]),
                         text=f"{100 * model.variance_retained[node]:.1f}%")


def _draw_live_status(layout, obj, live: bool) -> None:
    """What live mode last did on this model; a refused edit of a locked region, with Unlock and Revert."""
    status = live_ops.status(obj)
    if not live and not status["refused"]:
        return
    box = layout.box()
    if status["message"]:
        box.label(text=status["message"], icon='INFO')
    for region in status["refused"]:
        col = box.column(align=True)
        col.alert = True
        col.label(text=f"Refused: {_title(region)} is locked (edit left as made)", icon='LOCKED')
        row = col.row(align=True)
        for action, text, icon in (('UNLOCK', "Unlock Region", 'UNLOCKED'), ('REVERT', "Revert to Snapshot",
                                                                               'LOOP_BACK')):
            op = row.operator("orthoface.resolve_refused_edit", text=text, icon=icon)
            op.model, op.region, op.action = obj.name, region, action
    if status["warning"]:
        row = box.row()
        row.alert = True
        row.label(text=status["warning"], icon='ERROR')


def _draw_unusual_pose(layout, obj) -> None:
    """How unusual the current frame's pose is for this face (the Mahalanobis distance under the model's
    Gaussian of the captured poses): the bar is full, and red, at the 99.9th percentile of the captured frames."""
    reading = live_ops.current_naturalness(obj)
    if reading is None:
        return
    distance, threshold = reading
    row = layout.row()
    if threshold is None:
        row.label(text=f"Unusual pose: {distance:.1f} (rebuild the model for a scale)")
        return
    outside = distance > threshold
    row.alert = outside
    row.label(text="", icon='ERROR' if outside else 'CHECKMARK')
    row.progress(factor=min(distance / threshold, 1.0) if threshold > 0 else 1.0,
                 text="Unusual pose: beyond anything captured" if outside else
                 f"Unusual pose: {100 * distance / threshold:.0f}%" if threshold > 0 else "Unusual pose")


def _shown_regions(model, settings) -> list:
    wanted = {'UPPER': UPPER_FACE, 'LOWER': LOWER_FACE}.get(getattr(settings, "weights_filter", 'ALL'))
    return [r for r in model.region_names if wanted is None or r in wanted]


class VIEW3D_PT_orthoface_weights(_OrthoFacePanel, bpy.types.Panel):
    """The blendshape sliders, one collapsible section per region with its colour and lock"""
    bl_idname = "VIEW3D_PT_orthoface_weights"
    bl_label = "Weights"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_order = ORDER["Weights"]

    def draw(self, context):
        layout = self.layout
        obj = base.active_model_object(context)
        model = _stored_model(obj)
        key = model_ops.model_key(obj)
        if model is None or key is None:
            layout.label(text="Build a model first", icon='INFO')
            return
        settings = obj.orthoface
        live = live_ops.is_live(context.scene)
        row = layout.row(align=True)
        row.operator("orthoface.live_propagation", text="Live Propagation", icon='UV_SYNC_SELECT', depress=live)
        row.operator("orthoface.propagate_edits", icon='FORCE_HARMONIC')
        col = layout.column(align=True)
        col.prop(settings, "method", text="")
        row = col.row(align=True)
        row.prop(settings, "strength", slider=True)
        row.prop(settings, "edit_falloff")
        _draw_live_status(layout, obj, live)
        _draw_unusual_pose(layout, obj)
        scene_settings = getattr(context.scene, "orthoface", None)
        if scene_settings is not None:
            layout.row().prop(scene_settings, "weights_filter", expand=True)
        labels, shares = animator_tools.slider_labels(obj, model)
        for region in _shown_regions(model, scene_settings):
            _draw_region(layout, obj, model, key, region, labels, shares)


def _draw_region(layout, obj, model, key, region, labels, shares) -> None:
    """One region's collapsible section: colour, name, Solo and lock in the header; its sliders (display name and
    share of the region's motion, a Flip Sign each) and Mirror in the body."""
    settings = obj.orthoface
    lock = f"lock_{region}"
    locked = getattr(settings, lock)
    header, body = layout.panel(f"orthoface_weights_{region}", default_closed=False)
    header.template_node_socket(color=REGION_COLORS[region])      # the region's colour, as its markers have
    header.label(text=_title(region))
    op = header.operator("orthoface.solo_region", text="", icon='SOLO_OFF', emboss=False)
    op.model, op.region = obj.name, region
    header.prop(settings, lock, text="", icon='LOCKED' if locked else 'UNLOCKED', emboss=False)
    if body is None:
        return
    col = body.column(align=True)
    col.enabled = not locked
    for k in model.region_components[region]:
        name = model.names[k]
        block = key.key_blocks.get(name)
        if block is None:
            continue
        row = col.row(align=True)
        row.prop(block, "value", text=f"{labels[k]}  {100 * shares[k]:.0f}%", slider=True)
        op = row.operator("orthoface.flip_sign", text="", icon='ARROW_LEFTRIGHT')
        op.model, op.blendshape = obj.name, name
    target = animator_tools.mirror.mirror_region(region)
    if target is not None and target in model.region_components:
        op = body.operator("orthoface.mirror_edit", text=f"Mirror to {_title(target)}", icon='MOD_MIRROR')
        op.model, op.region = obj.name, region


class VIEW3D_PT_orthoface_output(_OrthoFacePanel, bpy.types.Panel):
    """Bake the edited weights back into markers, export them, and write the quality report"""
    bl_idname = "VIEW3D_PT_orthoface_output"
    bl_label = "Output"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_order = ORDER["Output"]

    def draw(self, context):
        layout = self.layout
        layout.operator("orthoface.bake_markers", icon='REC')
        obj = base.active_model_object(context)
        baked = base.last_baked_take(obj)
        if baked is not None:
            layout.label(text=f"Last bake: {baked.name}")
            op = layout.operator("export_anim.facial_mocap", text="Export Baked Take", icon='EXPORT')
            op.take = baked.name
        else:
            layout.operator("export_anim.facial_mocap", text="Export Take", icon='EXPORT')
        layout.operator("orthoface.write_report", icon='TEXT')


classes = (
    VIEW3D_PT_orthoface,
    VIEW3D_PT_orthoface_take,
    VIEW3D_PT_orthoface_regions,
    VIEW3D_PT_orthoface_model,
    VIEW3D_PT_orthoface_model_advanced,
    VIEW3D_PT_orthoface_model_variance,
    VIEW3D_PT_orthoface_weights,
    VIEW3D_PT_orthoface_output,
)

register, unregister = bpy.utils.register_classes_factory(classes)
