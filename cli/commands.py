"""The command line's subcommands, run inside Blender (the PyPI bpy or a real Blender) with the add-on enabled.

Each subcommand opens its input (``--blend IN``, or ``--take-file FILE`` imported into a new file), calls the
same operators as the UI (``bpy.ops.*``) and core, and saves ``--save OUT`` only when every step succeeded, so a
failure never leaves a half-written file. Operators report errors as ``self.report({'ERROR'}, ...)``; from a
script ``bpy.ops`` raises ``RuntimeError("Error: ...")`` for them, which becomes the one-line error. Blender's
own report lines ("Info: ...") go to stderr with our progress, so stdout carries only the results.

Entry points: :func:`main` (argv → exit code), used by ``python -m cli`` (``cli/__main__.py``) and, registered
with ``bpy.utils.register_cli_command('orthoface', ...)`` by :func:`register`, by ``blender -c orthoface ...``.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

import bpy
import numpy as np

from .. import schema
from ..core import comparison, edit_spec, planning
from ..core import report as core_report
from ..core.propagate import METHODS
from ..operators import blend_data, playback
from ..operators import control_curves as curves_ops
from ..operators import model as model_ops
from ..operators.base import OrthoFaceError, find_model_object
from . import parser as cli_parser

COMMAND_ID = "orthoface"
PROG_BLENDER = f"blender -c {COMMAND_ID}"


class CommandError(Exception):
    """A reason to stop, shown as one line."""


# ------------------------------------------------------------------------------------------------ output

def progress(message: str) -> None:
    print(f"orthoface: {message}", file=sys.stderr, flush=True)


def _flush_c_stdio() -> None:
    """Flush C's stdout buffer (Blender's report lines) before file descriptors move."""
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):    # no C library handle (Windows): Python's flush must do
        pass


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send everything written to stdout (Python's and Blender's C prints) to stderr while a command runs."""
    sys.stdout.flush()
    _flush_c_stdio()
    python_stdout = sys.stdout
    sys.stdout = sys.stderr
    try:
        saved = os.dup(1)
    except OSError:                # no real stdout (an embedding without file descriptors)
        saved = None
    else:
        os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stderr.flush()
        _flush_c_stdio()
        sys.stdout = python_stdout
        if saved is not None:
            os.dup2(saved, 1)
            os.close(saved)


@contextlib.contextmanager
def _blender_reports():
    """Capture what Blender prints during a call (its report lines, written through Python's sys.stdout or C's
    stdout), then pass it on to stderr, all but the ERROR lines: those come back as the RuntimeError and become
    the command's one error line."""
    sys.stdout.flush()
    _flush_c_stdio()
    python_stdout, captured = sys.stdout, io.StringIO()
    sys.stdout = captured
    try:
        saved = os.dup(1)
    except OSError:
        saved = None
    with tempfile.TemporaryFile() as capture:
        if saved is not None:
            os.dup2(capture.fileno(), 1)
        try:
            yield
        finally:
            _flush_c_stdio()
            sys.stdout = python_stdout
            if saved is not None:
                os.dup2(saved, 1)
                os.close(saved)
            capture.seek(0)
            text = capture.read().decode("utf-8", errors="replace") + captured.getvalue()
            for line in text.splitlines():
                if not line.startswith("Error: "):
                    print(line, file=sys.stderr)
            sys.stderr.flush()


def blender(operator, **props):
    """Call a bpy.ops operator with its report lines handled (see :func:`_blender_reports`)."""
    with _blender_reports():
        return operator(**props)


class Step:
    """Progress of one long step: a line when it starts and one with its time when it ends."""

    def __init__(self, number: int, total: int, what: str):
        self.label = f"[{number}/{total}] {what}" if total else what

    def __enter__(self):
        self.start = time.perf_counter()
        progress(f"{self.label} ...")
        return self

    def __exit__(self, kind, error, tb):
        if kind is None:
            progress(f"{self.label}: done in {time.perf_counter() - self.start:.1f} s")
        return False


# ------------------------------------------------------------------------------------------------ operators

def operator_available(idname: str) -> bool:
    module, name = idname.split(".")
    try:
        getattr(getattr(bpy.ops, module), name).get_rna_type()
    except KeyError:
        return False
    return True


def _poll_message(line: str) -> str | None:
    """The reason in "Operator bpy.ops.x.y.poll() <reason>" (what bpy.ops raises when poll fails), or None."""
    if not (line.startswith("Operator bpy.ops.") and ".poll()" in line):
        return None
    reason = line.split(".poll()", 1)[1].strip()
    return "it cannot run in this file" if not reason or reason.startswith("failed, context is incorrect") else reason


def _clean_error(text: str, what: str = "") -> str:
    """One line from what bpy.ops raised: 'Error: ' prefixes gone; a failed poll said plainly, after ``what``."""
    cleaned = []
    for line in (line.strip() for line in str(text).splitlines()):
        if not line:
            continue
        line = line.removeprefix("Error: ")
        reason = _poll_message(line)
        cleaned.append(line if reason is None else f"{what}: {reason}" if what else reason)
    return "; ".join(cleaned) or f"{what} failed"


def call(idname: str, what: str, **props) -> None:
    """Run operator ``idname`` (e.g. 'orthoface.build_model'); an ERROR report or a cancel is a CommandError
    (the operator's own message: it names the problem)."""
    if not operator_available(idname):
        raise CommandError(f"{what} is not available in this build of OrthoFace (no operator {idname})")
    module, name = idname.split(".")
    try:
        result = blender(getattr(getattr(bpy.ops, module), name), **props)
    except RuntimeError as error:
        raise CommandError(_clean_error(error, what)) from None
    if result != {'FINISHED'}:
        raise CommandError(f"{what} did not finish ({', '.join(sorted(result))})")


# ------------------------------------------------------------------------------------------------ files

def _existing(path: str, what: str, suffixes: tuple[str, ...]) -> Path:
    file = Path(path)
    if not file.is_file():
        raise CommandError(f"{what} {path} does not exist" if not file.exists() else f"{what} {path} is not a file")
    if file.suffix.lower() not in suffixes:
        raise CommandError(f"{what} {path} should end in {' or '.join(suffixes)}")
    return file


def new_file() -> None:
    blender(bpy.ops.wm.read_homefile, use_empty=True)


def open_blend(path: str) -> None:
    file = _existing(path, "the .blend", (".blend",))
    try:
        blender(bpy.ops.wm.open_mainfile, filepath=str(file.resolve()), load_ui=False)
    except RuntimeError as error:
        raise CommandError(f"cannot open {path}: {_clean_error(error)}") from None


def import_take(path: str, *, stabilize: bool = False, up_axis: str = "Y", scale: float = 1.0,
                keep_scene_rate: bool = False, reference_markers: str = "") -> str:
    """Import a take file into the current file; returns the new take collection's name."""
    file = _existing(path, "the take", cli_parser.TAKE_TYPES)
    call("import_anim.facial_mocap", f"import {file.name}", filepath=str(file.resolve()), up_axis=up_axis,
         scale=scale, set_scene_rate=not keep_scene_rate, stabilize=stabilize, reference_markers=reference_markers)
    return bpy.context.scene.orthoface.take


def open_input(args) -> None:
    if getattr(args, "blend", None):
        open_blend(args.blend)
    else:
        new_file()
        import_take(args.take_file)


def save(path) -> Path:
    out = Path(path)
    if out.suffix.lower() != ".blend":
        raise CommandError(f"--save {path} should end in .blend")
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        blender(bpy.ops.wm.save_as_mainfile, filepath=str(out.resolve()), check_existing=False)
    except RuntimeError as error:
        raise CommandError(f"cannot save {path}: {_clean_error(error)}") from None
    return out


# ------------------------------------------------------------------------------------------------ report

def model_object(name: str = ""):
    try:
        return find_model_object(bpy.context, name)
    except OrthoFaceError as error:
        raise CommandError(str(error)) from None


def write_report(directory, model_name: str = "") -> list[Path]:
    """Run the Write Quality Report operator into ``directory``; returns the files it wrote."""
    folder = Path(directory).resolve()
    call("orthoface.write_report", "report", model=model_name, directory=str(folder))
    names = [*core_report.PLOTS.values(), "report.json", "report.md"]
    return [folder / name for name in names if (folder / name).is_file()]


# ------------------------------------------------------------------------------------------------ commands

def _build_props(args) -> dict:
    return {"leaf_components": args.per_region, "mid_components": args.per_half, "root_components": args.whole_face,
                "skip_gaps": not args.refuse_gaps}


def bind_face(model: str = "", mesh: str = "", alignment: str = "AUTO", mapping: str = "",
              face: str = "SAMPLE_FACE") -> None:
    call("orthoface.bind_face_mesh", "bind", model=model, mesh=mesh, alignment=alignment, mapping_path=mapping,
         default_face=face)


def render_largest_motion(path: Path, model_name: str = "") -> int:
    """Render the face comparison to ``path`` at the frame where the projected take moves the markers furthest
    from the model's mean; returns that frame."""
    obj = model_object(model_name)
    snapshot = model_ops.load_stored(obj, schema.SNAPSHOT_KEY)
    if snapshot is None:
        raise CommandError(f"model '{obj.name}' has no projected take to preview")
    weights = np.where(snapshot["valid"].astype(bool)[:, None], snapshot["weights"], np.nan)
    frame = comparison.largest_motion_frame(snapshot["frames"], weights)
    call("orthoface.render_preview", "preview", model=obj.name, filepath=str(path.resolve()), frame_start=frame,
         display='FACE')
    return frame


def cmd_run(args, results: list) -> None:
    take_file = _existing(args.take_file, "the take", cli_parser.TAKE_TYPES)
    out = Path(args.out)
    curves = not args.no_curves and operator_available("orthoface.fit_curves")
    face = not args.no_face and operator_available("orthoface.render_preview")
    total = 6 + curves + 2 * face + bool(args.character)
    new_file()
    with Step(1, total, f"import {take_file.name}" + ("" if args.no_stabilize else " and remove head motion")):
        take = import_take(str(take_file), stabilize=not args.no_stabilize, up_axis=args.up_axis,
                           scale=args.scale, keep_scene_rate=args.keep_scene_rate,
                           reference_markers=args.reference_markers)
    with Step(2, total, "assign regions"):
        call("orthoface.auto_regions", "auto regions", take=take)
    with Step(3, total, "build the model"):
        call("orthoface.build_model", "build", take=take, **_build_props(args))
    model = bpy.context.scene.orthoface.model.name
    with Step(4, total, "project the take"):
        call("orthoface.project_take", "project", take=take, model=model)
    step = 5
    if curves:
        with Step(step, total, "fit curves"):
            call("orthoface.fit_curves", "fit curves", model=model, tolerance=args.curve_tolerance,
                 **_naturalness(args))
        step += 1
    elif not args.no_curves:
        progress("curve fit skipped: not available in this build")
    if face:
        with Step(step, total, "bind the sample face"):
            bind_face(model)
        out.mkdir(parents=True, exist_ok=True)
        with Step(step + 1, total, f"render {core_report.PREVIEW_IMAGE}"):
            frame = render_largest_motion(out / core_report.PREVIEW_IMAGE, model)
        progress(f"{core_report.PREVIEW_IMAGE}: frame {frame}, where the markers move furthest from the mean")
        results.append(f"wrote {out / core_report.PREVIEW_IMAGE}")
        step += 2
    if args.character:
        with Step(step, total, f"retarget onto {args.character}"):
            results.append(retarget(args, model))
        step += 1
    with Step(step, total, "save"):
        blend = save(out / f"{take_file.stem}.blend")
    results.append(f"wrote {blend}")
    with Step(step + 1, total, "quality report"):
        paths = write_report(out, model)
    results.extend(f"wrote {path}" for path in paths)


def cmd_import(args, results: list) -> None:
    if args.blend:
        open_blend(args.blend)
    else:
        new_file()
    for i, path in enumerate(args.files, 1):
        with Step(i, len(args.files), f"import {Path(path).name}"):
            import_take(path, stabilize=args.stabilize, up_axis=args.up_axis, scale=args.scale,
                        keep_scene_rate=args.keep_scene_rate, reference_markers=args.reference_markers)
    results.append(f"wrote {save(args.save)}")


def cmd_stabilize(args, results: list) -> None:
    open_input(args)
    with Step(0, 0, "remove head motion"):
        call("orthoface.stabilize_head", "stabilize", take=args.take, reference_markers=args.reference_markers,
             reference_frame=args.reference_frame)
    results.append(f"wrote {save(args.save)}")


def cmd_regions(args, results: list) -> None:
    open_input(args)
    call("orthoface.auto_regions", "auto regions", take=args.take, keep_existing=args.keep_existing)
    results.append(f"wrote {save(args.save)}")


def enum_choices(idname: str, prop: str) -> list[str]:
    module, name = idname.split(".")
    return list(getattr(getattr(bpy.ops, module), name).get_rna_type().properties[prop].enum_items.keys())


def cmd_fill_gaps(args, results: list) -> None:
    if not operator_available("orthoface.fill_gaps"):
        raise CommandError("fill-gaps is not available in this build of OrthoFace")
    methods = enum_choices("orthoface.fill_gaps", "method")
    if args.method not in methods:
        raise CommandError(f"unknown gap-fill method {args.method!r}: expected one of {', '.join(methods)}")
    open_input(args)
    with Step(0, 0, "restore the gaps" if args.restore else "fill the gaps"):
        call("orthoface.fill_gaps", "fill gaps", take=args.take, method=args.method, max_gap=args.max_gap,
             use_model=args.use_model, restore=args.restore)
    results.append(f"wrote {save(args.save)}")


def cmd_build(args, results: list) -> None:
    open_input(args)
    if args.auto_regions:
        call("orthoface.auto_regions", "auto regions", take=args.take)
    with Step(0, 0, "build the model"):
        call("orthoface.build_model", "build", take=args.take, name=args.name, **_build_props(args))
    results.append(f"wrote {save(args.save)}")


def cmd_project(args, results: list) -> None:
    open_input(args)
    with Step(0, 0, "project the take"):
        call("orthoface.project_take", "project", take=args.take, model=args.model)
    results.append(f"wrote {save(args.save)}")


def apply_edit(spec: edit_spec.EditSpec, model_name: str = "") -> str:
    """Write the edit's offsets on the model's shape-key curves, set its locks and method; returns the model
    object's name. Validates everything before changing anything."""
    if spec.model and model_name and spec.model != model_name:
        raise CommandError(f"the edit names model '{spec.model}' but --model says '{model_name}'")
    obj = model_object(spec.model or model_name)
    try:
        model = model_ops.get_model(obj)
        snapshot = model_ops.load_stored(obj, schema.SNAPSHOT_KEY) if model_ops.has_projection(obj) else None
    except OrthoFaceError as error:
        raise CommandError(str(error)) from None
    edit_spec.check_against(spec, model.region_names, model.names, model.region_components, METHODS)
    key = model_ops.model_key(obj)
    if snapshot is None or key is None:
        raise CommandError(f"model '{obj.name}' has no projected take to edit: run project first")
    try:
        playback.check_editable(obj, key, model.names)      # only what plays is edited (operators/playback.py)
    except OrthoFaceError as error:
        raise CommandError(str(error)) from None
    frames, valid = snapshot["frames"], snapshot["valid"].astype(bool)
    first, last = edit_spec.frame_span(spec)
    if last < frames[0] or first > frames[-1]:
        raise CommandError(f"the edit's frames {first:g}..{last:g} miss the take's frames "
                           f"{frames[0]:g}..{frames[-1]:g}")
    offsets = edit_spec.offsets_on_frames(spec, frames, model.names, model.region_components)
    columns = edit_spec.edited_components(spec, model.names, model.region_components)
    curves = {}
    for k in columns:
        fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(model.names[k]))
        if fcurve is None:
            raise CommandError(f"model '{obj.name}' has no curve for {model.names[k]}: run project again")
        curves[k] = fcurve
        touched = (offsets[:, k] != 0) & valid
        if not touched.any():
            continue
        edited = blend_data.sample_fcurve(fcurve, frames[touched]) + offsets[touched, k]
        try:
            planning.check_displayable(edited[:, None], [model.names[k]], frames[touched])
        except ValueError as error:
            raise CommandError(f"refused: {error}; nothing was changed") from None
    settings = obj.orthoface
    if spec.locks is not None:
        for region in model.region_names:
            setattr(settings, f"lock_{region}", region in spec.locks)
    if spec.method is not None:
        settings.method = spec.method
    if spec.strength is not None:
        settings.strength = spec.strength
    fitted = set(curves_ops.fitted_regions(obj))
    for region in dict.fromkeys(model_ops.component_region(model.names[k]) for k in curves):
        if region in fitted:
            _edit_control_curves(obj, model, region, frames, valid, offsets)
    for k, fcurve in curves.items():
        touched = (offsets[:, k] != 0) & valid
        if touched.any() and model_ops.component_region(model.names[k]) not in fitted:
            # The curve as the animator sees it, plus the offset, keyed on the take's frames the edit touches
            # (gap frames have no keys and get none); keys elsewhere stay as they are.
            current = blend_data.sample_fcurve(fcurve, frames[touched])
            blend_data.write_keys(fcurve, frames[touched], current + offsets[touched, k], replace=False)
    return obj.name


def _edit_control_curves(obj, model, region: str, frames, valid, offsets) -> None:
    """A region with Catmull-Rom control curves (Fit Curves) takes the edit as control keys, as an animator
    would move them: its curves plus the offsets, refitted over the edited span within the fit's tolerance."""
    comps = model.region_components[region]
    touched = (offsets[:, comps] != 0).any(axis=1) & valid
    if not touched.any():
        return
    key = model_ops.model_key(obj)
    current = np.stack([blend_data.sample_fcurve(blend_data.find_fcurve(
        key, blend_data.shape_key_data_path(model.names[c])), frames[valid]) for c in comps], axis=1)
    edited = current + offsets[valid][:, comps]
    span = frames[touched]
    curves_ops.write_control_keys(obj, region, frames[valid], edited, float(span[0]), float(span[-1]))


def cmd_propagate(args, results: list) -> None:
    spec = edit_spec.load_edit(args.edit)
    open_input(args)
    name = apply_edit(spec, args.model)
    # The edit file gives the edit's exact shape (its frames and ease): no Edit Falloff on top of it. The model
    # keeps the animator's falloff for the UI.
    settings = bpy.data.objects[name].orthoface
    falloff, settings.edit_falloff = settings.edit_falloff, 0
    try:
        with Step(0, 0, "propagate the edit"):
            call("orthoface.propagate_edits", "propagate", model=name)
    finally:
        settings.edit_falloff = falloff
    results.append(f"wrote {save(args.save)}")


def _naturalness(args) -> dict:
    """Fit Curves' naturalness bound if the command line gave one (else the operator's default)."""
    bound = getattr(args, "naturalness_bound", None)
    return {} if bound is None else {"naturalness": bound}


def cmd_fit_curves(args, results: list) -> None:
    if not operator_available("orthoface.fit_curves"):
        raise CommandError("fit-curves is not available in this build of OrthoFace")
    open_input(args)
    with Step(0, 0, "fit curves"):
        call("orthoface.fit_curves", "fit curves", model=args.model, tolerance=args.curve_tolerance,
             **_naturalness(args))
    results.append(f"wrote {save(args.save)}")


def cmd_bake(args, results: list) -> None:
    open_input(args)
    with Step(0, 0, "bake the markers"):
        call("orthoface.bake_markers", "bake", model=args.model, name=args.name)
    results.append(f"wrote {save(args.save)}")


def cmd_export(args, results: list) -> None:
    output = Path(args.output)
    if output.suffix.lower() not in cli_parser.TAKE_TYPES:
        raise CommandError(f"{args.output} should end in {', '.join(cli_parser.TAKE_TYPES)} (the format)")
    open_input(args)
    output.parent.mkdir(parents=True, exist_ok=True)
    call("export_anim.facial_mocap", "export", filepath=str(output.resolve()), take=args.take,
         restore_head_motion=args.restore_head_motion)
    results.append(f"wrote {output}")


def character_name(args) -> str:
    """The character object's name in the open file: appended from ``--character-file``, or the sample face added
    for ``--character sample`` when the file has no object of that name."""
    name = args.character
    if args.character_file:
        file = _existing(args.character_file, "the character file", (".blend",))
        with bpy.data.libraries.load(str(file.resolve()), link=False) as (source, target):
            if name not in source.objects:
                raise CommandError(f"{args.character_file} has no object named '{name}'")
            target.objects = [name]
        obj = target.objects[0]
        bpy.context.scene.collection.objects.link(obj)
        return obj.name
    if name in bpy.data.objects:
        return name
    if name.lower() == "sample":
        before = set(bpy.data.objects)
        call("orthoface.add_sample_face", "add the sample face")
        return next(obj.name for obj in bpy.data.objects if obj not in before and obj.type == 'MESH')
    raise CommandError(f"the file has no object named '{name}' (give --character-file, or --character sample)")


def retarget(args, model: str = "") -> str:
    """Retarget onto the character; returns the operator's summary."""
    character = character_name(args)
    call("orthoface.retarget", "retarget", model=model, character=character, mapping_path=args.mapping,
         include_eyes=args.include_eyes, fit_curves=getattr(args, "fit_curves", False), rest=args.rest.upper())
    residual = bpy.context.scene.orthoface.retarget_residual
    return f"retargeted onto {character}: {residual}" if residual else f"retargeted onto {character}"


def cmd_retarget(args, results: list) -> None:
    open_input(args)
    with Step(0, 0, "retarget"):
        results.append(retarget(args, args.model))
    results.append(f"wrote {save(args.save)}")


def cmd_render(args, results: list) -> None:
    if not operator_available("orthoface.render_preview"):
        raise CommandError("render is not available in this build of OrthoFace")
    if args.frames and args.frame is not None:
        raise CommandError("give --frame or --frames, not both")
    first, last = args.frames if args.frames else (args.frame, args.frame) if args.frame is not None else (-1, -1)
    if last < first:
        raise CommandError(f"--frames: the last frame {last} is before the first {first}")
    out = Path(args.out).resolve()
    open_input(args)
    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.time() - 1.0           # file times have coarse resolution on some systems
    with Step(0, 0, "render the comparison"):
        call("orthoface.render_preview", "render", model=args.model, filepath=str(out), frame_start=first,
             frame_end=last, engine=args.engine, resolution_x=args.size[0], resolution_y=args.size[1],
             display=args.display)
    written = sorted(p for p in out.parent.glob(f"{out.stem}*")
                     if p.is_file() and p.suffix.lower() != ".blend" and p.stat().st_mtime >= started)
    results.extend(f"wrote {path}" for path in written)
    if args.save:
        results.append(f"wrote {save(args.save)}")


def cmd_bind(args, results: list) -> None:
    if not operator_available("orthoface.bind_face_mesh"):
        raise CommandError("bind is not available in this build of OrthoFace")
    open_input(args)
    with Step(0, 0, f"bind {args.mesh or 'the sample face'}"):
        bind_face(args.model, args.mesh, args.alignment, args.mapping, args.face)
    results.append(f"wrote {save(args.save)}")


def cmd_report(args, results: list) -> None:
    open_input(args)
    with Step(0, 0, "quality report"):
        paths = write_report(args.out, args.model)
    results.extend(f"wrote {path}" for path in paths)


COMMANDS = {
    "run": cmd_run, "import": cmd_import, "stabilize": cmd_stabilize, "regions": cmd_regions,
    "fill-gaps": cmd_fill_gaps, "build": cmd_build,
    "project": cmd_project, "propagate": cmd_propagate, "fit-curves": cmd_fit_curves, "bake": cmd_bake,
    "export": cmd_export, "bind": cmd_bind, "render": cmd_render, "report": cmd_report, "retarget": cmd_retarget,
}


# ------------------------------------------------------------------------------------------------ entry points

def run(args) -> int:
    """Run parsed ``args``; returns the exit code. Errors are one line on stderr."""
    results: list[str] = []
    try:
        with _stdout_to_stderr():
            COMMANDS[args.command](args, results)
    except (CommandError, edit_spec.EditSpecError, OrthoFaceError) as error:
        print(f"orthoface {args.command}: error: {error}", file=sys.stderr, flush=True)
        return 1
    except OSError as error:             # a folder that cannot be made, a disk that is full, ...
        where = f": {error.filename}" if error.filename else ""
        print(f"orthoface {args.command}: error: {error.strerror or error}{where}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print(f"orthoface {args.command}: interrupted", file=sys.stderr, flush=True)
        return 130
    except Exception as error:  # noqa: BLE001 -- a farm log needs one line, not a traceback
        if getattr(args, "traceback", False):
            traceback.print_exc()
        hint = "" if getattr(args, "traceback", False) else " (run with --traceback for details)"
        print(f"orthoface {args.command}: internal error: {type(error).__name__}: {error}{hint}",
              file=sys.stderr, flush=True)
        return 1
    for line in results:
        print(line, flush=True)
    return 0


def main(argv, prog: str = "python -m cli") -> int:
    """Parse ``argv`` and run it; ``--help`` and usage errors return argparse's codes (0 and 2)."""
    parser = cli_parser.build_parser(prog)
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as exit_:
        return int(exit_.code or 0)
    return run(args)


def blender_command(argv) -> int:
    """``blender -c orthoface ARGS``: Blender passes the arguments after the command id."""
    return main(argv, prog=PROG_BLENDER)


_handle = None


def register():
    global _handle
    register_command = getattr(bpy.utils, "register_cli_command", None)     # Blender 4.2+
    if register_command is not None and _handle is None:
        _handle = register_command(COMMAND_ID, blender_command)


def unregister():
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
