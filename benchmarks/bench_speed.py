"""Tracking speed (issue 18 item 6): CPU seconds per frame of every process, wall time and MPJPE, per stage.

HPF+LocalOpt with the tracking body mesh through the fast backend (``--renderer fast``), 3500
evaluations per frame over the 7 hierarchical layers plus the local optimisation's budget, 4
cameras, one render worker (the ``track`` default on two cores), on a synthetic take (the default
body mesh at ×1.05 the tracker's proportions walking then jumping, noisy silhouettes, rendered at
640×480 once and reused).  The tracker gets the first pose and the true bone lengths.

Per run (each in a fresh process, so that start-up is counted apart): CPU s/frame of this
process (llvmpipe's rasteriser threads included) plus the render worker, wall s/frame, and the
CPU by stage — exclusive CPU of the named functions, timed in the main process (the worker's
CPU is one stage).  MPJPE-12 (shoulders to ankles, mm) mean ± std / median against the ground
truth.  ``--before REF`` runs the same protocol on the code of a git revision (``git archive``
into a temporary folder) for the before/after table.

Run: nice .venv/bin/python benchmarks/bench_speed.py --frames 15 --take-frames 18 --seeds 0,1,2,3 --widths 320 --before a78f2c2
(and ``--widths 640 --seeds 0,1``; ``--layer-stride N`` runs the code after at another layer stride,
kept apart as ``after/N``).

Measured here (2 shared cores, load average 4–8, so CPU figures carry ±15 %; 15 frames): the
filter's layers counting the silhouette XOR on every 2nd pixel of every 2nd row (× 4; the local
optimisation and the estimate's fit on every pixel: ``FilterConfig.layer_stride`` = 2) against
a78f2c2 (every pixel everywhere): 320×240, seeds 0–3, 3.70 → 2.41 CPU-s/frame, wall 6.2 → 4.1
s/frame, MPJPE-12 37.9 ± 14.2 → 36.6 ± 16.3 mm (per seed 37.2/38.8/45.0/30.6 → 47.1/39.5/28.4/31.4:
the seeds differ by more than the stride does); 640×480, seeds 0–1, 7.29 → 3.93 CPU-s/frame, wall
14.0 → 6.8, 36.7 → 39.4 mm (35.7/37.7 → 39.2/39.6).  Stride 3 at 320 (``--layer-stride 3``, seeds
0–3, a quieter hour): 2.00 CPU-s/frame, 41.7 ± 14.7 mm (40.6/41.7/40.7/43.8: every seed above the
mean before, so not the default).  The issue's 2 CPU-s at 320 is missed by ≈ 0.4.  Where the
time goes now (the stage table; llvmpipe per pose and view, one thread, 960 triangles): at a
stride of 2 about 60 µs of vertex shading and triangle set-up, which the stride does not cut, 65
µs of rasterising and 10–15 µs of read-back and counting, against 80 + 115 µs at every pixel of
320×240; 300 local-optimisation evaluations at every pixel (≈ 0.3 CPU-s/frame over both
processes), and 0.2 CPU-s of forward kinematics, skinning and the collision term.  The 7 layers'
particles differ in every DOF (Alg. 4 keeps diffusing the earlier layers' DOFs at ν^(l−l')σ, and
the later layers' DOFs are each particle's own), so no part of the body is still across a layer's
particles and the "draw the still part once" idea does not apply to this filter.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LIMB_JOINTS = ("lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
               "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
# (stage, module, attribute path): functions timed in the main process, by exclusive CPU time;
# names missing from a tree (another revision) are skipped
STAGES = (
    ("filter: resample, diffuse, weights", "addon.tracking.filter", "LayeredParticleFilter.step"),
    ("local optimisation (own work)", "addon.tracking.filter", "LayeredParticleFilter.local_optimisation"),
    ("likelihood: crops, sums", "addon.tracking.likelihood", "SilhouetteLikelihood.cost_at_lengths"),
    ("forward kinematics", "addon.body.skeleton", "Skeleton.forward_kinematics"),
    ("collision", "addon.body.skeleton", "Skeleton.collision_depth"),
    ("skinning", "addon.tracking.render", "posed_vertices"),
    ("skinning", "addon.tracking.render", "skinned_vertices"),
    ("hand-off to the worker, waiting", "addon.tracking.render", "FastRenderer.xor_counts"),
    ("XOR counting", "addon.tracking.render", "FastRenderer._xor_counts"),
    ("draw + read back (GL)", "addon.tracking.render", "FastRenderer._mosaics"),
)


def make_take(folder, frames, seed=0):
    """The benchmark take at 640×480 (walk, then jump), rendered with the fast backend once."""
    if (folder / "ground_truth.npz").exists():
        return
    import numpy as np

    from addon.body.body_mesh import default_body_mesh
    from addon.body.cameras import default_ring
    from addon.body.procedural import sequence
    from addon.body.skeleton import default_skeleton
    from addon.tracking.render import FastRenderer
    from addon.tracking.synth import Noise, synthesise

    skeleton = default_skeleton()
    lengths = skeleton.default_lengths * 1.05
    walk = frames * 2 // 3
    poses, labels = sequence(skeleton, [("walk", walk), ("jump", frames - walk)], fps=30.0,
                             rng=np.random.default_rng(seed), bone_lengths=lengths)
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)
    renderer = FastRenderer()
    try:
        synthesise(folder, poses, skeleton, default_body_mesh(skeleton, lengths), rig, renderer, labels=labels,
                   bone_lengths=lengths, noise=Noise(erode=1, blobs=0.5, blob_radius=4.0, missing_limbs=0.03),
                   seed=seed)
    finally:
        renderer.release()


class StageTimer:
    """Exclusive CPU time (process_time) of wrapped functions and generators, by stage."""

    def __init__(self):
        self.totals, self.inclusive, self._stack = {}, {}, []

    def _enter(self):
        self._stack.append([time.process_time(), 0.0])  # start, time spent in timed callees

    def _leave(self, stage):
        start, inner = self._stack.pop()
        elapsed = time.process_time() - start
        self.totals[stage] = self.totals.get(stage, 0.0) + elapsed - inner
        self.inclusive[stage] = self.inclusive.get(stage, 0.0) + elapsed
        if self._stack:  # the caller's own time leaves this call out
            self._stack[-1][1] += elapsed

    def wrap(self, stage, module, path):
        import importlib
        import inspect

        owner = importlib.import_module(module)
        *parents, name = path.split(".")
        for parent in parents:
            owner = getattr(owner, parent, None)
        function = getattr(owner, name, None) if owner is not None else None
        if function is None:
            return
        timer = self

        if inspect.isgeneratorfunction(function):
            def wrapped(*args, **kwargs):
                inner = function(*args, **kwargs)
                while True:
                    timer._enter()
                    try:
                        item = next(inner)
                    except StopIteration:
                        timer._leave(stage)
                        return
                    timer._leave(stage)
                    yield item
        else:
            def wrapped(*args, **kwargs):
                timer._enter()
                try:
                    return function(*args, **kwargs)
                finally:
                    timer._leave(stage)
        setattr(owner, name, wrapped)


def children_cpu():
    """CPU seconds (user + system) of every child process alive now."""
    import psutil

    total = 0.0
    for child in psutil.Process().children(recursive=True):
        try:
            times = child.cpu_times()
            total += times.user + times.system
        except psutil.Error:
            pass
    return total


def measure(folder, width, frames, evaluations, workers, seed, layer_stride=0):
    """One tracking run in this process; a dict of its figures (``layer_stride`` > 0: the filter's
    coarse layers at that stride, where the tree has them; 0: the tree's default)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    started = time.process_time(), time.perf_counter()
    import numpy as np

    from addon.body.skeleton import default_skeleton
    from addon.tracking.observations import load_views
    from addon.tracking.presets import preset
    from addon.tracking.run import open_renderer, read_rig
    from addon.tracking.synth import read_ground_truth
    from addon.tracking.track import track

    timer = StageTimer()
    for stage, module, path in STAGES:
        timer.wrap(stage, module, path)
    skeleton = default_skeleton()
    truth = read_ground_truth(folder)
    rig = read_rig(synth=folder, width=width)
    silhouettes = load_views({n: folder / n / "silhouette" for n in rig.names}, rig)[:frames]
    config = preset("HPF+LocalOpt", skeleton, evaluations)
    if layer_stride and hasattr(config, "layer_stride"):
        config = replace(config, layer_stride=layer_stride)
    draw, _, release = open_renderer("fast", skeleton, rig, truth.bone_lengths, workers)
    try:
        draw.xor_counts(truth.poses[:2], truth.bone_lengths, None,
                        [np.zeros((c.height, c.width), np.uint8) for c in rig])  # start-up: contexts, shaders
        start_cpu, start_children, start_wall = time.process_time(), children_cpu(), time.perf_counter()
        timer.totals.clear()
        timer.inclusive.clear()
        result = track(silhouettes, skeleton, rig, draw, truth.poses[0], config, bone_lengths=truth.bone_lengths,
                       seed=seed)
        own, worker = time.process_time() - start_cpu, children_cpu() - start_children
        wall = time.perf_counter() - start_wall
    finally:
        release()
    joints = [skeleton.joint_index[j] for j in LIMB_JOINTS]
    error = 1000 * np.linalg.norm(result.joint_positions[:, joints] - truth.joint_positions[:frames, joints],
                                  axis=-1).mean(axis=1)
    stages = {name: seconds / frames for name, seconds in timer.totals.items()}
    stages["render worker process"] = worker / frames
    local = timer.inclusive.get("local optimisation (own work)", 0.0) / frames
    return {"width": width, "frames": frames, "evaluations": float(result.evaluations.mean()),
            "layer_stride": getattr(config, "layer_stride", 1),
            "cpu_s_per_frame": (own + worker) / frames, "main_cpu_s_per_frame": own / frames,
            "wall_s_per_frame": wall / frames, "startup_cpu_s": start_cpu - started[0],
            "stages": stages, "local_opt_main_cpu_s_per_frame": local, "error_mm": error.tolist()}


def run_in(tree, folder, width, frames, evaluations, workers, seed, layer_stride=0):
    """:func:`measure` in a fresh process on the code of ``tree``."""
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); sys.path.insert(1, sys.argv[2]); "
            "from bench_speed import measure; "
            "print('RESULT', json.dumps(measure(__import__('pathlib').Path(sys.argv[3]), *map(int, sys.argv[4:]))))")
    out = subprocess.run([sys.executable, "-c", code, str(tree), str(Path(__file__).parent), str(folder), str(width),
                          str(frames), str(evaluations), str(workers), str(seed), str(layer_stride)],
                         check=False, capture_output=True, text=True, cwd=tree)
    lines = [line for line in out.stdout.splitlines() if line.startswith("RESULT ")]
    if out.returncode or not lines:
        raise SystemExit(f"run in {tree} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def describe(label, r):
    import numpy as np

    e = np.array(r["error_mm"])
    print(f"{label:10s} {r['width']:4d}  CPU {r['cpu_s_per_frame']:5.2f} s/frame (main {r['main_cpu_s_per_frame']:5.2f}"
          f" + worker {r['stages']['render worker process']:5.2f}), wall {r['wall_s_per_frame']:5.2f} s/frame, "
          f"{r['evaluations']:.0f} evaluations, layer stride {r.get('layer_stride', 1)}, "
          f"start-up {r['startup_cpu_s']:.1f} CPU-s; "
          f"MPJPE-12 {e.mean():5.1f} ± {e.std():5.1f} / {np.median(e):5.1f} mm (worst {e.max():.0f})", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_speed_out"))
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--take-frames", type=int, default=30, help="frames of the synthetic take (made once)")
    parser.add_argument("--widths", default="320,640")
    parser.add_argument("--evaluations", type=int, default=3500)
    parser.add_argument("--workers", type=int, default=1, help="render worker processes (track's default here: 1)")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--before", help="a git revision to run the same protocol on, for the before/after table")
    parser.add_argument("--no-after", action="store_true", help="run only --before (the table keeps earlier runs)")
    parser.add_argument("--layer-stride", type=int, default=0,
                        help="the filter layers' pixel stride for the runs after (0: the code's default)")
    args = parser.parse_args()
    folder = (args.out / "take").resolve()
    make_take(folder, max(args.take_frames, args.frames))
    after = "after" if not args.layer_stride else f"after/{args.layer_stride}"  # stride runs kept apart
    trees = [] if args.no_after else [(after, ROOT)]
    scratch = None
    if args.before:
        scratch = tempfile.TemporaryDirectory(prefix="articula-before-")
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before, "addon"], capture_output=True,
                                 check=True).stdout
        subprocess.run(["tar", "-x", "-C", scratch.name], input=archive, check=True)
        trees.insert(0, ("before", Path(scratch.name)))
    store = args.out / "results.json"
    kept = json.loads(store.read_text()) if store.exists() else []
    results = []
    print(f"HPF+LocalOpt, fast backend, {args.evaluations} evaluations, 4 cameras, {args.workers} worker(s), "
          f"{args.frames} frames, seeds {args.seeds}", flush=True)
    for width in (int(w) for w in args.widths.split(",")):
        for seed in (int(s) for s in args.seeds.split(",")):
            for label, tree in trees:
                r = run_in(tree, folder, width, args.frames, args.evaluations, args.workers, seed,
                           args.layer_stride if label == after else 0)
                r.update(label=label, seed=seed)
                results.append(r)
                describe(f"{label} s{seed}", r)
    done = {(r["label"], r["width"], r["seed"]) for r in results}
    kept = [r for r in kept if (r["label"], r["width"], r["seed"]) not in done and r["frames"] == args.frames]
    results = sorted(kept + results, key=lambda r: (r["width"], r["seed"], r["label"] != "before"))
    print("\nbefore/after (mean over the seeds run)")
    import numpy as np

    for width in sorted({r["width"] for r in results}):
        for label in sorted({r["label"] for r in results}, key=lambda name: (name != "before", name)):
            runs = [r for r in results if r["width"] == width and r["label"] == label]
            if runs:
                errors = np.concatenate([r["error_mm"] for r in runs])
                print(f"{label:9s} {width:4d}  CPU {np.mean([r['cpu_s_per_frame'] for r in runs]):5.2f} s/frame, wall "
                      f"{np.mean([r['wall_s_per_frame'] for r in runs]):5.2f} s/frame, MPJPE-12 {errors.mean():5.1f} ± "
                      f"{errors.std():5.1f} / {np.median(errors):5.1f} mm over seeds "
                      f"{', '.join(str(r['seed']) for r in runs)}")
    print("\nCPU s/frame by stage (exclusive; main process unless named)")
    columns = [f"{r['label']} {r['width']} s{r['seed']}" for r in results]
    names = sorted({n for r in results for n in r["stages"]}, key=lambda n: -max(r["stages"].get(n, 0) for r in results))
    print(f"{'stage':38s}" + "".join(f"{c:>17s}" for c in columns))
    for name in names:
        print(f"{name:38s}" + "".join(f"{r['stages'].get(name, 0.0):17.3f}" for r in results))
    print(f"{'local optimisation, all its stages':38s}" + "".join(
        f"{r.get('local_opt_main_cpu_s_per_frame', 0.0):17.3f}" for r in results))
    print(f"{'all processes':38s}" + "".join(f"{r['cpu_s_per_frame']:17.3f}" for r in results))
    args.out.mkdir(parents=True, exist_ok=True)
    store.write_text(json.dumps(results, indent=2))
    if scratch is not None:
        scratch.cleanup()


if __name__ == "__main__":
    main()
