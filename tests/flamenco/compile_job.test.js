// compileJob of scripts/flamenco/orthoface_takes.js against a stand-in for Flamenco's `author` API
// (Task(name, type), Command(type, parameters), task.addCommand, job.addTask). Run: node tests/flamenco/compile_job.test.js
"use strict";
const assert = require("assert");
const fs = require("fs");
const path = require("path");
const vm = require("vm");

const source = fs.readFileSync(path.join(__dirname, "..", "..", "scripts", "flamenco", "orthoface_takes.js"), "utf8");

function compile(settings) {
    const author = {
        Task: (name, type) => ({ name, type, commands: [], addCommand(command) { this.commands.push(command); } }),
        Command: (type, parameters) => ({ type, parameters }),
    };
    const job = { settings, tasks: [], addTask(task) { this.tasks.push(task); } };
    const context = vm.createContext({ author });
    vm.runInContext(source + "\ncompileJob(job);", Object.assign(context, { job }));
    // Plain copies: arrays made inside the vm context have that context's prototypes.
    return JSON.parse(JSON.stringify({ job: { tasks: job.tasks }, jobType: vm.runInContext("JOB_TYPE", context) }));
}

let passed = 0;
function test(name, body) {
    body();
    passed += 1;
    console.log(`ok - ${name}`);
}

test("one task per take, in order, each one blender-render command", () => {
    const { job } = compile({ takes: "/data/Jaw.c3d; /data/Cheeks.trc ;;/data/Brows.csv", output_root: "/out",
                             starter_blend: "/farm/empty.blend" });
    assert.deepStrictEqual(job.tasks.map((t) => t.name), ["orthoface-Jaw", "orthoface-Cheeks", "orthoface-Brows"]);
    for (const task of job.tasks) {
        assert.strictEqual(task.type, "blender");
        assert.strictEqual(task.commands.length, 1);
        assert.strictEqual(task.commands[0].type, "blender-render");
        assert.strictEqual(task.commands[0].parameters.blendfile, "/farm/empty.blend");
        assert.strictEqual(task.commands[0].parameters.exe, "{blender}");
    }
    assert.deepStrictEqual(job.tasks[1].commands[0].parameters.args,
                           ["-c", "orthoface", "run", "/data/Cheeks.trc", "--out", "/out/Cheeks"]);
});

test("-c comes after every Blender option and the orthoface arguments follow it", () => {
    const { job } = compile({ takes: "/a/Jaw.c3d", output_root: "/out", starter_blend: "/e.blend" });
    const parameters = job.tasks[0].commands[0].parameters;
    assert.deepStrictEqual(parameters.argsBefore, []);
    assert.strictEqual(parameters.args[0], "-c");
    assert.strictEqual(parameters.args[1], "orthoface");
    assert.ok(!parameters.args.slice(2).includes("-c"));
});

test("paths with spaces stay one argument each", () => {
    const { job } = compile({ takes: "/mnt/shoot day 2/Jaw Take 01.c3d", output_root: "/mnt/farm out",
                             starter_blend: "/mnt/farm out/empty file.blend" });
    const parameters = job.tasks[0].commands[0].parameters;
    assert.strictEqual(job.tasks[0].name, "orthoface-Jaw Take 01");
    assert.deepStrictEqual(parameters.args, ["-c", "orthoface", "run", "/mnt/shoot day 2/Jaw Take 01.c3d", "--out",
                                             "/mnt/farm out/Jaw Take 01"]);
    assert.strictEqual(parameters.blendfile, "/mnt/farm out/empty file.blend");
});

test("Windows paths: the take name and the output folder keep backslashes", () => {
    const { job } = compile({ takes: "C:\\Shoot Day\\Jaw.c3d;D:\\takes\\Cheeks.c3d", output_root: "E:\\farm\\out\\",
                             starter_blend: "E:\\farm\\empty.blend" });
    assert.deepStrictEqual(job.tasks.map((t) => t.name), ["orthoface-Jaw", "orthoface-Cheeks"]);
    assert.deepStrictEqual(job.tasks[0].commands[0].parameters.args,
                           ["-c", "orthoface", "run", "C:\\Shoot Day\\Jaw.c3d", "--out", "E:\\farm\\out\\Jaw"]);
});

test("two takes of the same name write to two folders", () => {
    const { job } = compile({ takes: "/a/Jaw.c3d;/b/Jaw.c3d", output_root: "/out", starter_blend: "/e.blend" });
    assert.deepStrictEqual(job.tasks.map((t) => t.commands[0].parameters.args[5]), ["/out/Jaw", "/out/Jaw-2"]);
});

test("the preview option: on by default, --no-face when off", () => {
    const on = compile({ takes: "/a/Jaw.c3d", output_root: "/out", starter_blend: "/e.blend" });
    assert.ok(!on.job.tasks[0].commands[0].parameters.args.includes("--no-face"));
    const off = compile({ takes: "/a/Jaw.c3d", output_root: "/out", starter_blend: "/e.blend", preview: false });
    assert.deepStrictEqual(off.job.tasks[0].commands[0].parameters.args.slice(-1), ["--no-face"]);
    const setting = on.jobType.settings.find((s) => s.key === "preview");
    assert.strictEqual(setting.type, "bool");
    assert.strictEqual(setting.default, true);
});

test("no take is refused", () => {
    assert.throws(() => compile({ takes: " ; ", output_root: "/out", starter_blend: "/e.blend" }), /no take files/);
});

console.log(`${passed} passed`);
