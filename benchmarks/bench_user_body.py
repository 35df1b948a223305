"""The rigged character as the tracker's body (issue 17 item 5): a synthetic take rendered with
the MakeHuman-shaped subject (the rigged ../shared/data/meshes/makehuman_base.obj, its fitted
skeleton and lengths), tracked with that rigged mesh as the body (decimated, addon.body.tracker_body)
and with the default body (the default skeleton, its lengths and tracking body mesh), both through
the fast mesh backend at the same budget.  Prints the 3D joint error (mean over the standard joints,
mm) and CPU seconds per frame of each.

Run: nice .venv/bin/python benchmarks/bench_user_body.py --frames 12 --evaluations 600 --out bench_user_body_out
"""

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from addon.body import mesh_fit  # noqa: E402
from addon.body.body_mesh import tracking_body_mesh  # noqa: E402
from addon.body.cameras import CameraRig, default_ring  # noqa: E402
from addon.body.procedural import sequence  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.body.tracker_body import decimate, tracker_body  # noqa: E402
from addon.tracking.observations import load_views  # noqa: E402
from addon.tracking.presets import preset  # noqa: E402
from addon.tracking.render import FastRenderer, mesh_renderer  # noqa: E402
from addon.tracking.synth import Noise, read_ground_truth, synthesise  # noqa: E402
from addon.tracking.track import track  # noqa: E402

MAKEHUMAN = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes" / "makehuman_base.obj"
STANDARD_JOINTS = ("pelvis", "neck", "head_top", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
                   "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")


def cpu_seconds():
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_user_body_out"))
    parser.add_argument("--mesh", type=Path, default=MAKEHUMAN)
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--evaluations", type=int, default=600)
    parser.add_argument("--preset", default="HPF+LocalOpt")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    v, f, groups = mesh_fit.read_obj(args.mesh)
    fit = mesh_fit.rig_mesh_data(v, f, face_groups=groups, source=str(args.mesh))
    subject, lengths = fit.skeleton, fit.bone_lengths
    folder = args.out / "sequence"
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)
    if not (folder / "ground_truth.npz").exists():
        poses, labels = sequence(subject, [("walk", args.frames)], fps=30.0, rng=np.random.default_rng(args.seed),
                                 bone_lengths=lengths)
        renderer = FastRenderer()
        try:
            synthesise(folder, poses, subject, decimate(fit.body_mesh, 12000), rig, renderer, labels=labels,
                       bone_lengths=lengths, noise=Noise(erode=1), seed=args.seed)
        finally:
            renderer.release()
    truth = read_ground_truth(folder)
    small = CameraRig([c.scaled(args.width, args.width * 3 // 4) for c in rig])
    silhouettes = load_views({n: folder / n / "silhouette" for n in small.names}, small)[:args.frames]
    default = default_skeleton()
    bodies = {"default body": (default, default.default_lengths, tracking_body_mesh(default)),
              "rigged MakeHuman": (subject, lengths, tracker_body(fit))}
    results = {}
    for name, (skeleton, bone_lengths, mesh) in bodies.items():
        backend = FastRenderer()
        draw = mesh_renderer(mesh, skeleton, small, backend)
        first = truth.poses[0].copy()
        cpu = cpu_seconds()
        try:
            result = track(silhouettes, skeleton, small, draw, first, preset(args.preset, skeleton, args.evaluations),
                           bone_lengths=bone_lengths, seed=args.seed)
        finally:
            backend.release()
        cpu = (cpu_seconds() - cpu) / args.frames
        joints = [skeleton.joint_index[j] for j in STANDARD_JOINTS]
        error = 1000 * np.linalg.norm(result.joint_positions[:, joints] - truth.joint_positions[:args.frames, joints],
                                      axis=-1).mean(axis=1)
        results[name] = {"mpjpe_mm": float(error.mean()), "std_mm": float(error.std()), "cpu_s_per_frame": cpu,
                         "triangles": int(len(mesh.triangles))}
    print(f"{args.frames} frames of a walk rendered with the rigged MakeHuman ({np.ptp(v[:, 1]) / 10:.2f} m), "
          f"4 cameras at {args.width}×{args.width * 3 // 4}, {args.preset} with {args.evaluations} evaluations/frame")
    for name, r in results.items():
        print(f"{name:18s} MPJPE {r['mpjpe_mm']:6.1f} ± {r['std_mm']:5.1f} mm   CPU {r['cpu_s_per_frame']:.2f} s/frame"
              f"   ({r['triangles']} triangles)")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
