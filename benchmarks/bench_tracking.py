"""Tracking figures (thesis Table 3.1 on synthetic data): every preset at the same budget.

A synthetic 4-view sequence with model mismatch — the subject is rendered with the body *mesh*
at other proportions (``--scale``) while the tracker uses limb capsules at the default
proportions and estimates the bone lengths on the first frame — and noisy silhouettes
(erosion, false-positive blobs, a limb missing in one view now and then).  Per preset: mean ±
std of the 3D joint error (mm, over the standard joints, per frame), s/frame, mean survival
rate, left/right swap frames; error over time per preset in ``error_over_time.png``.

Run: .venv/bin/python benchmarks/bench_tracking.py --frames 30 --out bench_tracking_out
"""

import argparse
import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from addon.body.body_mesh import default_body_mesh  # noqa: E402
from addon.body.calibration_io import read_calibration  # noqa: E402
from addon.body.cameras import CameraRig, default_ring  # noqa: E402
from addon.body.procedural import sequence  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.tracking.render import CapsuleRenderer  # noqa: E402
from addon.tracking.observations import load_views  # noqa: E402
from addon.tracking.presets import preset, preset_names  # noqa: E402
from addon.tracking.synth import Noise, read_ground_truth, synthesise  # noqa: E402
from addon.tracking.track import track  # noqa: E402

STANDARD_JOINTS = ("pelvis", "neck", "head_top", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
                   "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
LIMB_PAIRS = ((("lelbow", "lwrist"), ("relbow", "rwrist")), (("lknee", "lankle"), ("rknee", "rankle")))
COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def make_sequence(out, frames, width, scale, seed):
    """Render the benchmark sequence with the fast mesh backend (once; reused when present)."""
    if (out / "ground_truth.npz").exists():
        return
    from addon.tracking.render import FastRenderer

    skeleton = default_skeleton()
    lengths = skeleton.default_lengths * scale
    walk_frames = frames * 2 // 3
    poses, labels = sequence(skeleton, [("walk", walk_frames), ("wave", frames - walk_frames)], fps=30.0,
                             rng=np.random.default_rng(seed), bone_lengths=lengths)
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=width, height_px=width * 3 // 4)
    noise = Noise(erode=1, blobs=0.5, blob_radius=4.0, missing_limbs=0.03)
    renderer = FastRenderer()
    try:
        synthesise(out, poses, skeleton, default_body_mesh(skeleton, lengths), rig, renderer, labels=labels,
                   bone_lengths=lengths, noise=noise, seed=seed)
    finally:
        renderer.release()


def swapped_frames(skeleton, estimate, truth):
    """Frames where some arm or leg is closer to the ground truth of the opposite limb."""
    swapped = np.zeros(len(estimate), dtype=bool)
    for left, right in LIMB_PAIRS:
        li = [skeleton.joint_index[j] for j in left]
        ri = [skeleton.joint_index[j] for j in right]
        straight = np.linalg.norm(estimate[:, li] - truth[:, li], axis=-1).sum(1) + \
            np.linalg.norm(estimate[:, ri] - truth[:, ri], axis=-1).sum(1)
        crossed = np.linalg.norm(estimate[:, li] - truth[:, ri], axis=-1).sum(1) + \
            np.linalg.norm(estimate[:, ri] - truth[:, li], axis=-1).sum(1)
        swapped |= crossed < straight
    return swapped


def make_renderer(kind, skeleton, rig, workers):
    """(likelihood renderer, release) for ``capsule``, the ``fast`` mesh backend or ``blender``."""
    if kind == "capsule":
        return CapsuleRenderer(skeleton, rig), lambda: None
    from addon.body.body_mesh import tracking_body_mesh
    from addon.tracking.render import mesh_renderer
    from addon.tracking.render import FastRenderer

    if kind == "fast":
        backend = FastRenderer(workers=workers)
        return mesh_renderer(tracking_body_mesh(skeleton), skeleton, rig, backend), backend.release
    from addon.blender.render_backend import BlenderRenderer  # the Workbench backend, in this process

    backend = BlenderRenderer(workers=workers)
    return mesh_renderer(tracking_body_mesh(skeleton), skeleton, rig, backend, crop_here=True), backend.close


def run_preset(name, folder, width, evaluations, frames, seed, renderer="capsule", workers=0):
    skeleton = default_skeleton()
    truth = read_ground_truth(folder)
    info = json.loads((folder / "ground_truth.json").read_text())
    rig = read_calibration(folder / info["calibration"]["file"])
    rig = CameraRig([c.scaled(width, width * 3 // 4) for c in rig])
    silhouettes = load_views({n: folder / n / "silhouette" for n in rig.names}, rig)[:frames]
    config = preset(name, skeleton, evaluations)
    draw, release = make_renderer(renderer, skeleton, rig, workers)
    cpu = time.process_time()
    try:
        result = track(silhouettes, skeleton, rig, draw, truth.poses[0], config, estimate_lengths=True, seed=seed)
    finally:
        release()
    cpu = (time.process_time() - cpu) / frames
    joints = [skeleton.joint_index[j] for j in STANDARD_JOINTS]
    gt = truth.joint_positions[:frames]
    error = 1000 * np.linalg.norm(result.joint_positions[:, joints] - gt[:, joints], axis=-1).mean(axis=1)
    return {"preset": name, "error_mm": error.tolist(), "mean_mm": float(error.mean()), "std_mm": float(error.std()),
            "s_per_frame": float(result.seconds.mean()), "cpu_s_per_frame": cpu,
            "evaluations": float(result.evaluations.mean()),
            "survival": float(result.survival.mean()), "survival_range": [float(result.survival.min()),
                                                                           float(result.survival.max())],
            "swap_frames": int(swapped_frames(skeleton, result.joint_positions, gt).sum()),
            "spread_mm": float(result.spread_mm.mean()), "unobserved": int((~result.observed).sum())}


def plot(results, path, frames):
    """Error over time per preset as a PNG (OpenCV drawing; no plotting library needed)."""
    W, H, margin = 900, 500, 60
    image = np.full((H, W, 3), 255, np.uint8)
    top = max(max(r["error_mm"]) for r in results) * 1.1
    def xy(t, e):
        return int(margin + t * (W - 2 * margin) / max(frames - 1, 1)), int(H - margin - e * (H - 2 * margin) / top)
    cv2.rectangle(image, (margin, margin), (W - margin, H - margin), (0, 0, 0), 1)
    for tick in np.linspace(0, top, 6):
        cv2.putText(image, f"{tick:.0f}", (5, xy(0, tick)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(image, "3D joint error (mm) per frame", (margin, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1)
    for i, r in enumerate(results):
        colour = COLOURS[i % len(COLOURS)][::-1]
        points = np.array([xy(t, e) for t, e in enumerate(r["error_mm"])], np.int32)
        cv2.polylines(image, [points], False, colour, 2, cv2.LINE_AA)
        cv2.putText(image, r["preset"], (W - margin - 170, margin + 18 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    colour, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), image)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_tracking_out"))
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--width", type=int, default=320, help="tracking width (4:3), default 320×240")
    parser.add_argument("--evaluations", type=int, default=3500)
    parser.add_argument("--presets", default=",".join(preset_names()))
    parser.add_argument("--scale", type=float, default=1.05, help="subject size vs the tracker's default body")
    parser.add_argument("--jobs", type=int, default=1, help="presets tracked in parallel processes")
    parser.add_argument("--renderer", choices=("capsule", "fast", "blender"), default="capsule",
                        help="likelihood model: limb capsules, or the tracking body mesh through the fast backend "
                             "or Blender's Workbench (needs the bpy wheel)")
    parser.add_argument("--workers", type=int, default=0, help="extra processes of the mesh backend (per job)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    folder = args.out / "sequence"
    make_sequence(folder, args.frames, 640, args.scale, args.seed)
    names = [n.strip() for n in args.presets.split(",") if n.strip()]
    start = time.perf_counter()
    # spawned, not forked: the sequence was rendered here, and an OpenGL context does not survive a fork
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_preset, n, folder, args.width, args.evaluations, args.frames, args.seed,
                               args.renderer, args.workers) for n in names]
        results = [f.result() for f in futures]
    print(f"{args.frames} frames, 4 cameras at {args.width}×{args.width * 3 // 4}, {args.evaluations} evaluations "
          f"per frame, {args.renderer} model (workers {args.workers}) vs mesh subject ×{args.scale}, noisy silhouettes "
          f"({args.jobs} jobs)")
    print(f"{'preset':18s} {'error mm':>16s} {'s/frame':>8s} {'cpu s':>6s} {'survival':>9s} {'swaps':>6s} {'spread':>7s}")
    for r in results:
        print(f"{r['preset']:18s} {r['mean_mm']:7.1f} ± {r['std_mm']:5.1f}   {r['s_per_frame']:8.2f} "
              f"{r['cpu_s_per_frame']:6.2f} {r['survival']:9.2f} {r['swap_frames']:6d} {r['spread_mm']:7.1f}")
    (args.out / "results.json").write_text(json.dumps(results, indent=2))
    plot(results, args.out / "error_over_time.png", args.frames)
    print(f"wrote {args.out / 'results.json'} and {args.out / 'error_over_time.png'} "
          f"in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
