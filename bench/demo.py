"""`make demo`: the main job on the embedded demo face, as an animator does it, in headless Blender through the
add-on's operators, with a line per step saying what happened.

Write the demo take (``core.synth.demo_take``) to C3D → import it with head stabilisation → auto-assign regions
→ build the model → project the take onto shape-key curves → fit Catmull-Rom control curves → with live
propagation on, raise the right eyebrow over 2 s, then open the jaw over 1 s with the upper face locked (control
keys keyed and moved, then a depsgraph update: what live mode sees when the animator reshapes a curve in the
Graph Editor; it makes the moved keys Catmull-Rom again and writes the propagation as control keys too) → bake
the markers and export them as C3D with the head motion restored → bind the default face mesh and render the
paper's Figure-10 comparison (original | edit only | edit + propagation) on a brow-raise frame and a jaw-open
frame → check the paper's Figure 6 on the brow raise (the left brow follows the right, the frames stay natural)
→ write the quality report → save the .blend.

Everything lands in ``build/demo/``. :func:`run` is the whole job (tests/blender/test_demo.py runs it on a short
take); ``python -m bench.demo`` runs it on the default 20 s take.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.common import REPO_ROOT

OUT = REPO_ROOT / "build" / "demo"
BROW_SECONDS = (2.0, 4.0)          # the right eyebrow rises and falls back over these 2 s
JAW_SECONDS = (6.0, 7.0)           # the jaw opens and closes over this second, the upper face locked
BROW_RAISE_MM = 3.5                # peak lift of the right eyebrow's markers (mean, upward)
JAW_OPEN_MM = 8.0                  # peak drop of the jaw's markers (mean, downward)
# The paper's Figure 6: "not only is the right eyebrow properly adjusted, but the left eyebrow is also
# automatically adjusted accordingly". The demo face's brows move together, so the left should follow by at least
# this share of the right's lift on every frame where the raise is past half its peak.
FIGURE_6_SHARE = 0.6
CURVE_TOLERANCE_MM = 0.5
KEY_GRID = 3                       # frames between a fitted curve's possible keys (operators/control_curves.py)
RENDER_SIZE = (1200, 400)          # three panels side by side; Workbench


class DemoError(RuntimeError):
    """A step of the demo failed: the operator's own message."""


@dataclass
class DemoResult:
    out: Path
    files: dict = field(default_factory=dict)        # what -> path
    steps: list = field(default_factory=list)        # (step, line, seconds)
    figures: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------------------
# Operators, with their reports

def _flush_c_stdio() -> None:
    with contextlib.suppress(OSError, AttributeError, TypeError):
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def _captured_output(lines: list):
    """Collect what Blender prints (its operator reports, "Info: ...", go through Python's ``sys.stdout``; C code
    prints to the file descriptors) instead of showing it."""
    sys.stdout.flush()
    sys.stderr.flush()
    _flush_c_stdio()
    python_streams = sys.stdout, sys.stderr
    text = io.StringIO()
    with tempfile.TemporaryFile(mode="w+b") as sink:
        saved = os.dup(1), os.dup(2)
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        sys.stdout = sys.stderr = text
        try:
            yield
        finally:
            sys.stdout, sys.stderr = python_streams
            _flush_c_stdio()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            lines += text.getvalue().splitlines() + sink.read().decode("utf-8", "replace").splitlines()


def _operator(op, what: str, **props) -> list[str]:
    """Run ``op``; returns its INFO/WARNING report messages. An ERROR or a cancel is a DemoError."""
    lines: list[str] = []
    try:
        with _captured_output(lines):
            result = op(**props)
    except RuntimeError as error:
        raise DemoError(f"{what}: {str(error).removeprefix('Error: ').strip()}") from None
    if result != {'FINISHED'}:
        raise DemoError(f"{what} did not finish: {sorted(result)} {' | '.join(lines)}")
    return [line.split(": ", 1)[1] for line in lines if line.startswith(("Info: ", "Warning: "))]


# ----------------------------------------------------------------------------------------------------------
# The animator's edits: control keys moved by a smooth bump, as dragging them in the Graph Editor does

def _bump(frames, start: float, end: float) -> np.ndarray:
    """0 outside [start, end], rising smoothly to 1 in the middle and back (raised cosine)."""
    phase = np.clip((np.asarray(frames, float) - start) / (end - start), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))


def _vertical_component(model, region: str) -> tuple[int, float]:
    """(column, mm of mean upward marker motion per slider unit) of the region's blendshape that moves its
    markers most vertically (Blender Z up; the sign of a PCA component is arbitrary)."""
    columns = np.asarray(model.region_components[region])
    rows = [model.model_labels.index(label) for label in model.regions[region]]
    up = model.basis[columns].reshape(columns.size, -1, 3)[:, rows, 2].mean(axis=1)
    up = up * model.standard_deviations[columns] * 1e3
    best = int(np.argmax(np.abs(up)))
    return int(columns[best]), float(up[best])


def _key_knots(fcurve, start: float, end: float, grid_origin: float) -> None:
    """Key the curve where it is at eight even steps over [start, end] (on the fit's 3-frame grid), as an
    animator keys a span before reshaping it; new keys get FREE handles (live mode makes them Catmull-Rom)."""
    frames = grid_origin + KEY_GRID * np.round((np.linspace(start, end, 9) - grid_origin) / KEY_GRID)
    existing = {round(point.co[0], 3) for point in fcurve.keyframe_points}
    for frame in frames:
        if round(float(frame), 3) in existing:
            continue
        existing.add(round(float(frame), 3))
        point = fcurve.keyframe_points.insert(float(frame), fcurve.evaluate(float(frame)), options={'FAST'})
        point.handle_left_type = point.handle_right_type = 'FREE'
    fcurve.update()


def _move_keys(fcurve, amount_of) -> int:
    """Add ``amount_of(frames)`` to the keys of ``fcurve`` (their handles move with them); returns how many moved."""
    moved = 0
    for point in fcurve.keyframe_points:
        delta = float(amount_of(point.co[0]))
        if delta == 0.0:
            continue
        for attribute in ("co", "handle_left", "handle_right"):
            x, y = getattr(point, attribute)
            setattr(point, attribute, (x, y + delta))
        moved += 1
    return moved


def _raise_region(bpy, blend_data, obj, model, region, frames, millimetres, live):
    """Move ``region``'s most vertical blendshape so its markers travel ``millimetres`` (positive: up) at the
    middle of ``frames`` (start, end); let live propagation see it. Returns (column, name, keys moved,
    slider change at the peak, live mode's message)."""
    column, up_per_unit = _vertical_component(model, region)
    amount = millimetres / up_per_unit                      # slider units (σ) for that travel
    name = model.names[column]
    fcurve = blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))
    _key_knots(fcurve, *frames, grid_origin=bpy.context.scene.frame_start)
    moved = _move_keys(fcurve, lambda frame: amount * _bump(frame, *frames))
    if moved < 3:
        raise DemoError(f"{name} has only {moved} control key(s) between frames {frames[0]:g} and {frames[1]:g}")
    bpy.context.view_layer.update()     # the depsgraph handler makes the moved keys Catmull-Rom and propagates
    said = live.status(obj)
    return column, name, moved, amount, ". ".join(m for m in (said["message"] or live.last_live_message,
                                                             said["warning"]) if m)


# ----------------------------------------------------------------------------------------------------------
# The job, step by step

class _Job:
    """One run of the demo: the add-on's modules, the scene's take and model, and what was written so far."""

    def __init__(self, out: Path, echo, n_steps: int):
        from cli.headless import addon_enabled, addon_module, bpy, enable_addon

        if not addon_enabled():
            enable_addon()
        self.bpy, self.module = bpy, addon_module
        self.core, self.schema = addon_module("core"), addon_module("schema")
        self.blend_data, self.model_ops, self.live = (addon_module(f"operators.{m}")
                                                      for m in ("blend_data", "model", "live"))
        self.result = DemoResult(out)
        self.echo, self.n_steps = echo, n_steps
        self.clock = time.perf_counter()
        bpy.ops.wm.read_homefile(use_empty=True)
        self.scene = bpy.context.scene

    def step(self, what: str, line: str) -> None:
        now = time.perf_counter()
        self.result.steps.append((what, line, now - self.clock))
        self.echo(f"[{len(self.result.steps):2d}/{self.n_steps}] {what:<14} {line}  ({now - self.clock:.1f} s)")
        self.clock = now

    @property
    def out(self) -> Path:
        return self.result.out

    def frames_of(self, seconds) -> tuple:
        """Blender frames of (start, end) seconds into the take (the import keys sample i on frame_start + i)."""
        if seconds[1] * self.take.rate >= self.take.n_frames:
            raise DemoError(f"an edit at {seconds[0]:g}-{seconds[1]:g} s does not fit the "
                            f"{self.take.n_frames / self.take.rate:g} s take")
        return tuple(self.scene.frame_start + np.asarray(seconds, float) * self.take.rate)

    def write_take(self, seconds: float, rate: float) -> None:
        self.take = self.core.synth.demo_take(seconds=seconds, rate=rate)
        self.source = self.out / "demo.c3d"
        self.core.mocap.write(self.take, self.source)
        self.result.files["take"] = self.source
        self.step("write take", f"{_rel(self.source)}: {self.take.n_frames} frames x {self.take.n_markers} markers "
                                f"at {self.take.rate:g} Hz, a procedural face with head motion")

    def import_take(self) -> None:
        imported = _operator(self.bpy.ops.import_anim.facial_mocap, "import", filepath=str(self.source),
                             up_axis='Y', stabilize=True, reference_markers=",".join(self.take.reference_labels))
        self.coll = next(c for c in self.bpy.data.collections if self.schema.is_take(c))
        head = self.module("operators.take_data").take_head(self.coll)
        self.step("import", f"{_last(imported, 'imported')}; head motion removed with "
                            f"{len(self.take.reference_labels)} rigid markers onto '{head.name if head else '?'}'")

    def auto_regions(self) -> None:
        assigned = _operator(self.bpy.ops.orthoface.auto_regions, "auto regions", take=self.coll.name)
        self.step("auto regions", _last(assigned, "assigned"))

    def build(self) -> None:
        _operator(self.bpy.ops.orthoface.build_model, "build", take=self.coll.name)
        self.obj = next(o for o in self.bpy.data.objects if self.schema.is_model_object(o))
        self.model = self.model_ops.get_model(self.obj)
        self.key = self.obj.data.shape_keys
        kept = min(self.model.variance_retained[r] for r in self.model.region_names)
        self.step("build", f"'{self.obj.name}': {len(self.model.names)} orthogonal blendshapes over "
                           f"{len(self.model.region_names)} regions, each region keeps >= {kept:.0%} of its variance")

    def project(self) -> None:
        projected = _operator(self.bpy.ops.orthoface.project_take, "project", take=self.coll.name,
                              model=self.obj.name)
        self.all_frames = np.arange(self.take.n_frames, dtype=float) + self.scene.frame_start
        self.captured = self.blend_data.read_shape_key_values(self.key, self.model.names, self.all_frames)
        self.edit_changes = {}             # region -> (F, K) slider values before its live edit, and the change
        self.step("project", _last(projected, "projected"))

    def fit_curves(self) -> None:
        fitted = _operator(self.bpy.ops.orthoface.fit_curves, "fit curves", model=self.obj.name,
                           tolerance=CURVE_TOLERANCE_MM)
        self.result.figures["curve_fit"] = _last([m for m in fitted if m.startswith("Fitted")] or fitted, "fitted")
        self.step("fit curves", self.result.figures["curve_fit"])

    def lock(self, locked) -> None:
        for name in self.model.region_names:
            setattr(self.obj.orthoface, f"lock_{name}", name in locked)
        self.bpy.context.view_layer.update()                # a lock toggled: nothing to propagate

    def live_edit(self, what: str, region: str, window, millimetres: float, locked_half: str) -> None:
        """With ``locked_half`` of the face locked, move ``region`` by ``millimetres`` over ``window`` (frames)
        while live mode is on, and say what propagated and that the locked half did not move."""
        halves = {"upper face": self.core.regions.UPPER_FACE, "lower face": self.core.regions.LOWER_FACE,
                  "nothing": ()}
        locked = [r for r in halves[locked_half] if r in self.model.region_components]
        self.lock(locked)
        frames = np.arange(self.take.n_frames, dtype=float) + self.scene.frame_start
        before = self.blend_data.read_shape_key_values(self.key, self.model.names, frames)
        column, name, moved, amount, message = _raise_region(self.bpy, self.blend_data, self.obj, self.model,
                                                             region, window, millimetres, self.live)
        after = self.blend_data.read_shape_key_values(self.key, self.model.names, frames)
        self.edit_changes[region] = (before, after - before)
        columns = np.concatenate([self.model.region_components[r] for r in locked] + [np.zeros(0, int)])
        locked_change = float(np.abs(after[:, columns] - before[:, columns]).max()) if columns.size else 0.0
        outside = (frames < window[0]) | (frames > window[1])
        self.result.figures[region] = {
            "live": message, "locked_change_sigma": locked_change,
            "frames_changed": int((np.abs(after - before) > 1e-6).any(axis=1).sum()),
            "outside_window_sigma": float(np.abs(after - before)[outside, column].max())}
        said = re.sub(r"; locked: [^)]*", "", message)      # the locks are said below
        locks = f"{locked_half} locked" if locked else "no region locked"
        held = f"; {locked_half} moved {locked_change:.1g} σ" if locked else ""
        self.step(what, f"{name} {amount:+.2f} σ over frames {window[0]:g}-{window[1]:g} ({moved} control keys), "
                        f"{locks}. Live: {said}{held}")

    def bake_and_export(self, shown: dict) -> None:
        baked = "demo edited"
        _operator(self.bpy.ops.orthoface.bake_markers, "bake", model=self.obj.name, name=baked)
        exported = self.out / "demo_edited.c3d"
        _operator(self.bpy.ops.export_anim.facial_mocap, "export", filepath=str(exported), take=baked,
                  restore_head_motion=True)
        self.result.files["edited take"] = exported
        back = self.core.mocap.read(exported)
        travel = _travel(self.take, back, self.brow_frames, self.jaw_frames, self.scene.frame_start)
        lift = {what: _lift(self.take, back, frame - self.scene.frame_start) for what, frame in shown.items()}
        self.result.figures.update(travel_mm=travel, lift_mm=lift)
        brow, jaw = lift["brow"], lift["jaw"]
        self.step("bake, export", f"{_rel(exported)}, head motion restored. Mean marker lift at frame "
                                  f"{shown['brow']}: right brow {brow['right_eyebrow']:+.1f} mm, left brow "
                                  f"{brow['left_eyebrow']:+.1f}, forehead {brow['forehead']:+.1f}, jaw "
                                  f"{brow['jaw']:+.1f}; at {shown['jaw']}: jaw {jaw['jaw']:+.1f} mm, lower lip "
                                  f"{jaw['lower_lip']:+.1f}, cheeks {jaw['left_cheek']:+.1f}, right brow "
                                  f"{jaw['right_eyebrow']:+.2f}. Away from the edits: within "
                                  f"{travel['elsewhere']:.2f} mm (the curve fit, and the refit of propagated spans)")

    def figure_six(self) -> None:
        """The paper's Figure 6 on the exported take: on every frame where the right brow's raise is past half its
        peak, how much of it the left brow followed, and the frame's naturalness against the model's threshold
        (the captured frames moved by the edit's change; the curves as they are now beside it). Says plainly when
        either falls short, and why."""
        back = self.core.mocap.read(self.result.files["edited take"])
        frames = np.arange(self.take.n_frames) + self.scene.frame_start
        rows = np.flatnonzero(_bump(frames, *self.brow_frames) >= 0.5)
        lift = {region: np.array([_lift(self.take, back, row)[region] for row in rows])
                for region in ("right_eyebrow", "left_eyebrow")}
        share = lift["left_eyebrow"] / lift["right_eyebrow"]

        def naturalness(values):
            return np.asarray(self.model.naturalness(self.model.values_to_weights(values)), float).reshape(-1)

        # Three views of the raised frames' naturalness. The propagation: the animator's right-brow change on the
        # captured frames, propagated by the model. As live mode wrote it: the captured frames plus every change
        # the edit made to the curves, where the propagated spans were refitted as control keys within the curve
        # tolerance. The curves now: that, plus the curve fit's own error. The Gaussian is tight where regions
        # move in lockstep (this face's upper lip follows its jaw), so the fit and the refit also bound how far
        # they move a frame's distance (core.catmull_rom.naturalness_metric).
        model, brow = self.model, self.model.region_components["right_eyebrow"]
        before, change = (values[rows] for values in self.edit_changes["right_eyebrow"])
        captured = model.values_to_weights(self.captured[rows])
        edit = captured.copy()
        edit[:, brow] += model.values_to_weights(change)[:, brow]
        propagation = model.weights_to_values(model.propagate(captured, edit))
        propagated = naturalness(propagation)
        written = naturalness(self.captured[rows] + change)
        now = naturalness(self.blend_data.read_shape_key_values(self.key, model.names, frames[rows]))
        fitted = naturalness(before)
        drift = float(np.abs(self.captured[rows] + change - propagation).max())         # σ, as the sliders
        threshold = model.naturalness_threshold
        peak = int(np.argmax(lift["right_eyebrow"]))
        self.result.figures["figure_6"] = {
            "frames": frames[rows].tolist(), "right_mm": lift["right_eyebrow"].tolist(),
            "left_mm": lift["left_eyebrow"].tolist(), "min_share": float(share.min()),
            "max_naturalness": float(propagated.max()), "max_naturalness_written": float(written.max()),
            "max_naturalness_curves": float(now.max()), "max_naturalness_curve_fit": float(fitted.max()),
            "threshold": threshold}
        limit = "" if threshold is None else f" (threshold {threshold:.1f})"
        line = (f"the left brow follows the right: {lift['left_eyebrow'][peak]:+.1f} mm for "
                f"{lift['right_eyebrow'][peak]:+.1f} mm at frame {frames[rows][peak]:g}, at least {share.min():.0%} "
                f"of it on the {rows.size} frames past half the raise. Naturalness there: the propagation at most "
                f"{propagated.max():.1f}{limit}")
        if threshold is not None and written.max() > threshold:
            line += (f"; as live mode wrote it {written.max():.1f}, over the threshold: its control-key refit of the "
                     f"propagated spans ({CURVE_TOLERANCE_MM:g} mm tolerance) moves free weights up to {drift:.1f} σ "
                     f"off the propagation")
        if threshold is not None and now.max() > threshold:
            line += (f"; the curves now {now.max():.1f}, over the threshold (the curve fit alone had these frames at "
                     f"up to {fitted.max():.1f})")
        shortfalls = []
        if share.min() < FIGURE_6_SHARE:
            column, _ = _vertical_component(model, "right_eyebrow")
            covariance = model.weight_change_covariance
            left = model.region_components["left_eyebrow"]
            tie = np.abs(covariance[column, left]) / np.sqrt(covariance[column, column] * np.diag(covariance)[left])
            shortfalls.append(f"the left brow follows by less than {FIGURE_6_SHARE:.0%}: in the training motion "
                              f"the right brow's changes correlate with the left's at most {tie.max():.2f}, so "
                              f"propagation does not tie them")
        if threshold is not None and propagated.max() > threshold:
            shortfalls.append(f"the propagation takes the captured frames to naturalness {propagated.max():.1f}, "
                              f"over the threshold {threshold:.1f}: outside the training motion")
        self.step("figure 6", line + (". NOT MET: " + "; ".join(shortfalls) if shortfalls else ""))

    def bind_face(self) -> None:
        # The demo head was made for the demo face: its jaw edit opens the mouth there (the sample face pouts).
        bound = _operator(self.bpy.ops.orthoface.bind_face_mesh, "bind face mesh", model=self.obj.name,
                          default_face='DEMO_HEAD')
        self.result.figures["binding"] = _last(bound, "bound")
        self.step("bind face", self.result.figures["binding"])

    def render(self, shown: dict, size) -> None:
        _operator(self.bpy.ops.orthoface.show_comparison, "show comparison", model=self.obj.name)
        for what, frame in shown.items():
            path = self.out / f"comparison_{what}_frame{frame}.png"
            _operator(self.bpy.ops.orthoface.render_preview, "render preview", model=self.obj.name,
                      frame_start=frame, filepath=str(path), resolution_x=size[0], resolution_y=size[1])
            self.result.files[f"{what} comparison"] = path
        self.step("render", f"original | edit only | edit + propagation at frame {shown['brow']} (brow) and "
                            f"{shown['jaw']} (jaw): "
                            + ", ".join(_rel(self.result.files[f"{w} comparison"]) for w in shown))

    def report(self) -> None:
        _operator(self.bpy.ops.orthoface.write_report, "report", model=self.obj.name, directory=str(self.out))
        files = self.result.files
        files["report"], files["report data"] = self.out / "report.md", self.out / "report.json"
        for plot in _report_plots(files["report"]):
            files[f"plot {plot.stem}"] = plot
        self.step("report", _report_line(files["report data"]))

    def save(self) -> None:
        blend = self.out / "demo.blend"
        for stale in (blend, blend.with_suffix(".blend1")):     # no Blender backup of an earlier run's file
            stale.unlink(missing_ok=True)
        _operator(self.bpy.ops.wm.save_as_mainfile, "save", filepath=str(blend))
        self.result.files["blend"] = blend
        self.step("save", _rel(blend))


def run(out: Path = OUT, *, seconds: float = 20.0, rate: float = 120.0, brow_seconds=BROW_SECONDS,
        jaw_seconds=JAW_SECONDS, render_size=RENDER_SIZE, echo=print) -> DemoResult:
    """The whole demo into ``out``; raises DemoError (an operator's own message) when a step fails."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    job = _Job(out, echo, n_steps=14)
    job.write_take(seconds, rate)
    job.import_take()
    job.auto_regions()
    job.build()
    job.project()
    job.fit_curves()
    job.brow_frames, job.jaw_frames = job.frames_of(brow_seconds), job.frames_of(jaw_seconds)
    _operator(job.bpy.ops.orthoface.live_propagation, "live propagation on")
    if not job.live.is_live(job.scene):
        raise DemoError("live propagation did not turn on")
    job.live_edit("raise brow", "right_eyebrow", job.brow_frames, BROW_RAISE_MM, "nothing")
    job.live_edit("open jaw", "jaw", job.jaw_frames, -JAW_OPEN_MM, "upper face")
    _operator(job.bpy.ops.orthoface.live_propagation, "live propagation off")
    shown = {"brow": int(round(np.mean(job.brow_frames))), "jaw": int(round(np.mean(job.jaw_frames)))}
    job.bake_and_export(shown)
    job.figure_six()
    job.bind_face()
    job.render(shown, render_size)
    job.report()
    job.save()
    return job.result


def _last(messages: list, default: str) -> str:
    return messages[-1] if messages else default


def _rel(path: Path) -> str:
    with contextlib.suppress(ValueError):
        return str(Path(path).relative_to(REPO_ROOT))
    return str(path)


def _travel(take, back, brow_frames, jaw_frames, frame_start) -> dict:
    """Largest marker motion (mm) of the exported take against the original: in each edited region over its
    window, and over every marker on frames away from both edits."""
    moved = np.linalg.norm(back.positions - take.positions, axis=-1) * 1e3
    rows = np.arange(take.n_frames) + frame_start

    def window(frames):
        return (rows >= frames[0]) & (rows <= frames[1])

    def columns(region):
        return [take.labels.index(label) for label in take.regions[region]]

    away = ~(window(brow_frames) | window(jaw_frames))
    return {"right_eyebrow": float(moved[window(brow_frames)][:, columns("right_eyebrow")].max()),
            "jaw": float(moved[window(jaw_frames)][:, columns("jaw")].max()),
            "elsewhere": float(np.nanmax(moved[away]))}


def _lift(take, back, row: int) -> dict:
    """Mean upward motion (mm; the demo take is Y up) of each region's markers on ``row``: exported - original."""
    change = (back.positions[row, :, 1] - take.positions[row, :, 1]) * 1e3
    return {region: float(change[[take.labels.index(label) for label in labels]].mean())
            for region, labels in take.regions.items()}


def _report_plots(markdown: Path) -> list[Path]:
    """The PNG plots report.md links to (``![...](name.png)``), in its order."""
    names = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", markdown.read_text())
    return [markdown.parent / name for name in dict.fromkeys(names)]


def _report_line(path: Path) -> str:
    import json

    figures = json.loads(path.read_text())
    parts = [f"{_rel(path.with_suffix('.md'))}, {_rel(path)} and plots"]
    held_out = figures.get("held_out") or {}
    for name in ("rmse_mm", "mean_error_mm"):
        if isinstance(held_out.get(name), (int, float)):
            parts.append(f"held-out error {held_out[name]:.2f} mm")
            break
    curves = figures.get("curve_fit")
    parts.append(f"curve fit: {curves['keys_before']:,} keys -> {curves['keys_after']:,} "
                 f"({curves['key_reduction']:.1%} fewer)" if curves and curves.get("key_reduction")
                 else "no curve-fit figures in the report")
    return "; ".join(parts)


def main() -> None:
    start = time.perf_counter()
    print(f"OrthoFace demo: the whole job on the embedded demo face, in headless Blender -> {_rel(OUT)}/")
    try:
        result = run(OUT)
    except DemoError as error:
        raise SystemExit(f"demo failed: {error}") from None
    print(f"done in {time.perf_counter() - start:.1f} s. Files:")
    for what, path in result.files.items():
        print(f"  {what:<16} {_rel(path)}")


if __name__ == "__main__":
    main()
