"""The command line's argparse tree, with no bpy: ``python -m cli --help`` answers before Blender loads."""

from __future__ import annotations

import argparse

TAKE_TYPES = (".c3d", ".trc", ".csv")
METHODS = ("hierarchical", "pinned", "conditional")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog):
        super().__init__(prog, max_help_position=32, width=110)


def _input(sub, *, required: bool = True):
    source = sub.add_mutually_exclusive_group(required=required)
    source.add_argument("--blend", metavar="IN", help="the .blend file to work on")
    source.add_argument("--take-file", metavar="FILE",
                        help="start from a new file with this take (.c3d/.trc/.csv) imported, Y up")


def _save(sub, *, required: bool = True):
    sub.add_argument("--save", metavar="OUT", required=required,
                     help="write the result to this .blend (may be IN: Blender keeps IN.blend1 as a backup); "
                          "nothing is written when a step fails")


def _take(sub):
    sub.add_argument("--take", default="", metavar="NAME", help="take collection (default: the file's take)")


def _model(sub):
    sub.add_argument("--model", default="", metavar="NAME", help="model object (default: the file's model)")


def _import_options(sub):
    sub.add_argument("--up-axis", choices=("Y", "Z"), default="Y", help="the file's up axis (default: Y, as AnimFace)")
    sub.add_argument("--scale", type=float, default=1.0, help="multiply positions (metres) by this (default: 1)")
    sub.add_argument("--keep-scene-rate", action="store_true",
                     help="keep the scene's frame rate and key samples at their time (default: set the scene's "
                          "rate and range to the take's)")
    sub.add_argument("--reference-markers", default="", metavar="A,B,...",
                     help="rigid skull markers for stabilisation (default: guessed from names)")


def _build_options(sub):
    sub.add_argument("--per-region", type=int, default=3, metavar="K", help="blendshapes per region (default: 3)")
    sub.add_argument("--per-half", type=int, default=10, metavar="K",
                     help="components of the upper/lower-face node PCAs (default: 10)")
    sub.add_argument("--whole-face", type=int, default=20, metavar="K",
                     help="components of the whole-face node PCA (default: 20)")
    sub.add_argument("--refuse-gaps", action="store_true",
                     help="refuse a take with gap frames (default: fit on the gap-free frames)")


def _curve_tolerance(sub, flag: str):
    sub.add_argument(flag, type=float, default=0.5, metavar="MM", dest="curve_tolerance",
                     help="largest marker displacement, in mm, the curve fit may cost on any frame (default: 0.5)")
    sub.add_argument("--naturalness-bound", type=float, default=None, metavar="D", dest="naturalness_bound",
                     help="the most the curve fit may change a frame's naturalness (Mahalanobis distance) through "
                          "one region's curves; 0: no bound, fewer keys (default: Fit Curves' own, 1.0)")


def _character(sub, *, required: bool):
    sub.add_argument("--character", required=required, default="", metavar="NAME",
                     help="mesh object with ARKit shape keys to retarget onto; 'sample' adds the shipped sample "
                          "face (ICT-FaceKit) when the file has no object of that name")
    sub.add_argument("--character-file", default="", metavar="CHAR.blend",
                     help="append the character object NAME from this .blend first")
    sub.add_argument("--mapping", default="", metavar="JSON",
                     help='{"shape key": "ARKit name"} for a character with its own names (default: ARKit, '
                          "Live Link and ICT-style names)")
    sub.add_argument("--include-eyes", action="store_true",
                     help="solve blink, gaze, squint and wide from the markers too (default: off)")
    sub.add_argument("--rest", choices=("take", "character"), default="take",
                     help="measure the markers' motion from the take's first complete sample (default) or from "
                          "the character's own neutral face (a take made from it, e.g. a Live Link import)")


def build_parser(prog: str = "python -m cli") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog, formatter_class=_Formatter,
        description="OrthoFace from the command line: the add-on's operators on .blend files and take files, "
                    "headless. Progress goes to stderr, results (files written) to stdout; exit code 0 on "
                    "success, 1 with a one-line error on bad input, 2 on a usage error.",
        epilog="Farm job, one take per task:  %(prog)s run TAKE.c3d --out DIR\n"
               "Every subcommand has --help.")
    parser.add_argument("--traceback", action="store_true",
                        help="on an unexpected error, print the Python traceback too (for bug reports)")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def command(name, summary, description=None):
        return commands.add_parser(name, help=summary, description=description or summary,
                                   formatter_class=_Formatter)

    run = command("run", "the whole job on one take: import, stabilise, regions, build, project, fit curves, "
                         "preview, report", "Import TAKE with head stabilisation, assign regions automatically, build "
                                            "the model, project the take, fit curves (when this build has them), bind "
                                            "the sample face and render DIR/preview.png at the frame of largest "
                                            "motion, save DIR/<take>.blend and write DIR/report.md (linking the "
                                            "preview), DIR/report.json and the plots.")
    run.add_argument("take_file", metavar="TAKE", help="a .c3d, .trc or .csv take")
    run.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    run.add_argument("--no-stabilize", action="store_true", help="keep the head motion in the markers")
    run.add_argument("--no-curves", action="store_true", help="skip the curve fit")
    run.add_argument("--no-face", action="store_true", help="bind no face and render no preview.png")
    _curve_tolerance(run, "--curve-tolerance")
    _import_options(run)
    _build_options(run)
    _character(run, required=False)

    imp = command("import", "import take files as animated marker empties")
    imp.add_argument("files", nargs="+", metavar="TAKE", help=".c3d, .trc or .csv take(s)")
    imp.add_argument("--blend", metavar="IN", help="import into this .blend (default: a new empty file)")
    _save(imp)
    imp.add_argument("--stabilize", action="store_true", help="remove head motion while importing")
    _import_options(imp)

    stab = command("stabilize", "remove rigid head motion from a take (a head empty keeps it)")
    _input(stab)
    _save(stab)
    _take(stab)
    stab.add_argument("--reference-markers", default="", metavar="A,B,...",
                      help="rigid skull markers (default: guessed from names)")
    stab.add_argument("--reference-frame", type=int, default=0, metavar="N",
                      help="sample whose head pose is kept (default: 0, the first)")

    regions = command("regions", "assign markers to the 10 face regions automatically (names, then geometry)")
    _input(regions)
    _save(regions)
    _take(regions)
    regions.add_argument("--keep-existing", action="store_true", help="keep markers already in a region")

    gaps = command("fill-gaps", "key a take's missing marker samples from the rest of the face",
                   "Fill the take's marker gaps; the filled keys are marked, so --restore puts back the keys as they "
                   "were before the first fill.")
    _input(gaps)
    _save(gaps)
    _take(gaps)
    gaps.add_argument("--method", default="conditional",
                      help="conditional (face statistics, the default), pattern or spline")
    gaps.add_argument("--max-gap", type=float, default=0.0, metavar="SECONDS",
                      help="leave gaps longer than this unfilled (default: 0, fill every gap)")
    gaps.add_argument("--use-model", action="store_true",
                      help="conditional method: learn how markers move together from the file's model")
    gaps.add_argument("--restore", action="store_true", help="remove the filled keys instead")

    build = command("build", "fit the orthogonal blendshape model and make the model object")
    _input(build)
    _save(build)
    _take(build)
    build.add_argument("--name", default="", help="model object name (default: '<take> Model')")
    build.add_argument("--auto-regions", action="store_true", help="assign regions automatically first")
    _build_options(build)

    project = command("project", "key the take's weights on the model's shape keys (the curves to edit)")
    _input(project)
    _save(project)
    _take(project)
    _model(project)

    propagate = command(
        "propagate", "apply an edit described in JSON and propagate it to the rest of the face",
        "Apply the weight changes of an edit file to the model's shape-key curves, as an animator would, then "
        "run Propagate Edits with the edit's locks and method.\n\n"
        "edit.json (see core/edit_spec.py for the full schema):\n"
        '  {"method": "conditional", "locks": ["forehead"],\n'
        '   "changes": [{"region": "jaw", "offset": [2.0, 0, 0], "frames": [300, 420], "ease": "smooth"},\n'
        '               {"blendshape": "right_eyebrow.1", "offset": 1.5,\n'
        '                "keys": [[100, 0], [160, 1], [220, 1], [260, 0]]}]}\n'
        "Offsets are in slider units (standard deviations); frames are Blender frames.")
    _input(propagate)
    _save(propagate)
    _model(propagate)
    propagate.add_argument("--edit", required=True, metavar="EDIT.json", help="the edit to apply")

    curves = command("fit-curves", "fit Catmull-Rom control curves to the model's weight curves",
                     "Replace the per-frame keys of the blendshape curves by a few Catmull-Rom control keys that "
                     "move no marker by more than the tolerance on any frame (the dense keys are kept in a backup "
                     "action).")
    _input(curves)
    _save(curves)
    _model(curves)
    _curve_tolerance(curves, "--tolerance")

    bake = command("bake", "bake the model's animation (edits included) into a new take of marker empties")
    _input(bake)
    _save(bake)
    _model(bake)
    bake.add_argument("--name", default="", help="name of the new take (default: '<take> Baked')")

    export = command("export", "write a take as .c3d, .trc or .csv (the extension picks the format)")
    export.add_argument("output", metavar="FILE", help="the file to write")
    _input(export)
    _take(export)
    export.add_argument("--restore-head-motion", action="store_true",
                        help="put the head motion back (a stabilised take)")

    retarget = command("retarget", "key a character's ARKit shape keys from the take as it is now (edits included)",
                       "Solve the model's take, edits and propagation included, for the character's own ARKit "
                       "shape keys and key them (an existing shape-key action is kept as a backup); prints the "
                       "marker residual per region in mm.")
    _input(retarget)
    _save(retarget)
    _model(retarget)
    _character(retarget, required=True)
    retarget.add_argument("--fit-curves", action="store_true",
                          help="key Catmull-Rom control keys instead of one key per frame")

    render = command("render", "render the comparison (original | edit only | edit + propagation) to PNG or video",
                     "Render the three-panel comparison with a camera framed on the face: a PNG for one frame; for a "
                     "range, a PNG sequence (OUT is the prefix) or a video when OUT ends in .mp4/.mkv/.avi/.mov.")
    _input(render)
    _model(render)
    render.add_argument("--out", required=True, metavar="OUT", help="the PNG, the sequence prefix, or the video")
    render.add_argument("--frames", nargs=2, type=int, metavar=("FIRST", "LAST"),
                        help="the frame range (default: the scene's current frame only)")
    render.add_argument("--frame", type=int, help="one frame (default: the scene's current frame)")
    render.add_argument("--engine", choices=("WORKBENCH", "CYCLES", "EEVEE"), default="WORKBENCH",
                        help="render engine (default: WORKBENCH, fast)")
    render.add_argument("--size", nargs=2, type=int, metavar=("WIDTH", "HEIGHT"), default=(1920, 640),
                        help="image size in pixels (default: 1920 640)")
    render.add_argument("--display", choices=("FACE", "POINTS", "CURRENT"), default="CURRENT",
                        help="show the bound face or the markers (default: as the file shows it)")
    render.add_argument("--save", metavar="OUT.blend",
                        help="also save the .blend (the comparison and its camera are made when missing)")

    bind = command("bind", "bind a face mesh to the model (default: the sample face), its shape keys driven by it",
                   "Bind a face mesh (--mesh, an object in the file) or the sample face to the model's markers: one "
                   "shape key per blendshape, driven by the model's weights. Then render shows faces.")
    _input(bind)
    _model(bind)
    _save(bind)
    bind.add_argument("--mesh", default="", metavar="NAME", help="the face mesh object (default: make the sample face)")
    bind.add_argument("--alignment", choices=("AUTO", "AS_PLACED", "VERTEX_GROUPS", "MAPPING"), default="AUTO",
                      help="how the markers go onto --mesh: AUTO (the mesh as placed, then PCA starts), AS_PLACED "
                           "(no fit), VERTEX_GROUPS (one group per marker label), MAPPING (--mapping)")
    bind.add_argument("--mapping", default="", metavar="FILE.json",
                      help='for --alignment MAPPING: {"label": vertex index, ...}')
    bind.add_argument("--face", choices=("SAMPLE_FACE", "DEMO_HEAD"), default="SAMPLE_FACE",
                      help="the face made when no --mesh is given (default: the ICT-FaceKit sample face)")

    report = command("report", "write the model's quality report: report.md, report.json and PNG plots")
    _input(report)
    _model(report)
    report.add_argument("--out", required=True, metavar="DIR", help="folder for the report (created if missing)")
    return parser


__all__ = ["build_parser"]
