// SPDX-License-Identifier: GPL-3.0-or-later
//
// Flamenco 3 job type "articula-batch": one Blender task per take of an Articula batch.
// Each task runs  blender -b [take.blend] --python <articula_dir>/headless_runner/run.py -- CMD ARGS...
// The takes come from  articula batch FILE.toml --flamenco-job job.json  (see flamenco/README.md).

const JOB_TYPE = {
    label: "Articula Batch",
    description: "Run Articula headless-runner takes, one Blender task per take",
    settings: [
        {
            key: "takes",
            type: "string",
            required: true,
            description: "JSON list of takes [{name, blend, args}] from 'articula batch FILE.toml --flamenco-job'",
        },
        {
            key: "articula_dir",
            type: "string",
            subtype: "dir_path",
            required: true,
            description: "The Articula checkout as the Workers see it (holds headless_runner/run.py)",
        },
    ],
};

function compileJob(job) {
    const settings = job.settings;
    const runScript = path.join(settings.articula_dir, "headless_runner", "run.py");
    const takes = parseTakes(settings.takes);
    for (const take of takes) {
        const task = author.Task(`take ${take.name}`, "blender");
        task.addCommand(takeCommand(take, runScript));
        job.addTask(task);
    }
    print(`articula-batch: ${takes.length} takes`);
}

// The take's Blender invocation: blender-render when it opens a .blend (that command needs one),
// a plain exec of {blender} otherwise.
function takeCommand(take, runScript) {
    const runnerArgs = ["--python", runScript, "--"].concat(take.args);
    if (take.blend) {
        return author.Command("blender-render", {
            exe: "{blender}",
            exeArgs: "{blenderArgs}",
            argsBefore: [],
            blendfile: take.blend,
            args: runnerArgs,
        });
    }
    return author.Command("exec", {
        exe: "{blender}",
        args: ["-b"].concat(runnerArgs),
    });
}

function parseTakes(text) {
    let takes;
    try {
        takes = JSON.parse(text);
    } catch (error) {
        throw `articula-batch: the "takes" setting is not JSON: ${error}`;
    }
    if (!Array.isArray(takes) || takes.length === 0) {
        throw `articula-batch: the "takes" setting must be a non-empty JSON list`;
    }
    takes.forEach((take, index) => {
        const validArgs = Array.isArray(take.args) && take.args.length > 0
            && take.args.every((arg) => typeof arg === "string");
        if (typeof take.name !== "string" || !take.name || !validArgs) {
            throw `articula-batch: take ${index} needs a "name" and "args" (a non-empty list of strings)`;
        }
    });
    return takes;
}
