// OrthoFace job type for Flamenco (https://flamenco.blender.org): one task per take, each running Blender with
// OrthoFace's `run` command (import, stabilise, regions, build, project, fit curves, report, and by default the
// sample face bound and preview.png rendered beside the report).
//
// Install: copy this file into the `scripts/` folder next to the `flamenco-manager` executable and restart the
// Manager. Each worker's Blender needs the extension (see docs/cli.md). Tested by tests/flamenco/compile_job.test.js.

const JOB_TYPE = {
    label: "OrthoFace Takes",
    description: "OrthoFace 'run' on each take: import, stabilise, regions, build, project, fit curves, report, preview",
    settings: [
        // Paths as the workers see them (use Flamenco's two-way variables on mixed-platform farms).
        { key: "takes", type: "string", required: true,
          description: "Take files (.c3d, .trc or .csv), separated by semicolons" },
        { key: "output_root", type: "string", subtype: "dir_path", required: true,
          description: "One folder per take is written here" },
        { key: "starter_blend", type: "string", subtype: "file_path", required: true,
          description: "Any small .blend (an empty one): Blender opens it before the command starts a new file" },
        { key: "preview", type: "bool", default: true,
          description: "Bind the sample face and render preview.png at the frame of largest motion" },
    ],
};

// The take's file name without its folder (either separator) and its extension.
function takeName(path) {
    return path.split(/[\\/]/).pop().replace(/\.[^.]*$/, "");
}

// `root` joined with `name` by the separator `root` already uses (a Windows path keeps its backslashes).
function joinPath(root, name) {
    const separator = root.includes("\\") && !root.includes("/") ? "\\" : "/";
    return root.replace(/[\\/]+$/, "") + separator + name;
}

function orthofaceArgs(take, out, preview) {
    const args = ["run", take, "--out", out];
    if (!preview) {
        args.push("--no-face");
    }
    // -c consumes every argument after it: Blender's own options come before it, so it goes last.
    return ["-c", "orthoface"].concat(args);
}

function compileJob(job) {
    const settings = job.settings;
    const takes = settings.takes.split(";").map((take) => take.trim()).filter((take) => take);
    if (takes.length === 0) {
        throw "OrthoFace Takes: no take files given";
    }
    const preview = settings.preview === undefined ? true : Boolean(settings.preview);
    const seen = new Set();
    for (const take of takes) {
        let name = takeName(take);
        for (let n = 2; seen.has(name); n++) {
            name = `${takeName(take)}-${n}`;           // two takes of the same name get two folders
        }
        seen.add(name);
        const task = author.Task(`orthoface-${name}`, "blender");
        task.addCommand(author.Command("blender-render", {
            exe: "{blender}",
            exeArgs: "{blenderArgs}",
            argsBefore: [],
            blendfile: settings.starter_blend,
            args: orthofaceArgs(take, joinPath(settings.output_root, name), preview),
        }));
        job.addTask(task);
    }
}
