"""Depth-only upper-body tracking figures (thesis App. B): one range sensor, fast arm actions.

A synthetic take (arm circles, rest, wave, punches, claps; addon.tracking.synth.UPPER_BODY_SEGMENTS)
of the default body (``--scale`` times its size) seen by one Kinect-like depth camera in front of
it with a room behind, sensor noise (1.5 mm·z², 2 % missing pixels, shadows at depth steps, holes).
The tracker uses the coarse upper-body mesh at the default proportions; by default it initialises
itself online (B.3) and estimates shoulders and arms.  Per variant — detector-driven (geodesic
hand detections as IK particles) and plain HPF layers — mean ± std over frames of the mean
error of the upper-body joints (neck, head top, shoulders, elbows, wrists, hands; mm), of the
hands, per action, frames/s (wall clock) and processor seconds per frame (all threads: what the
frame costs on a shared machine), and the load average while it ran.

Run: .venv/bin/python benchmarks/bench_depth.py --out /tmp/bench_depth
"""

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from addon.body.body_mesh import default_body_mesh
from addon.body.calibration_io import read_calibration
from addon.body.procedural import scaled_lengths
from addon.body.skeleton import default_skeleton
from addon.tracking.depth import depth_files, read_depth
from addon.tracking.render import FastRenderer
from addon.tracking.synth import (
    DepthNoise,
    read_ground_truth,
    synthesise_depth,
    upper_body_camera,
    upper_body_take,
)
from addon.tracking.presets import UPPER_BODY_PARTICLES
from addon.tracking.upper_body import (
    UPPER_BODY_JOINTS,
    DepthSequence,
    track_upper_body,
    upper_body_mesh,
)

HANDS = ("lhand", "rhand")


def make_take(folder, width, scale, seed, backend):
    """Render the benchmark take once (reused when present)."""
    if (folder / "ground_truth.npz").exists():
        return
    skeleton = default_skeleton()
    lengths = scaled_lengths(skeleton, scale)
    poses, labels = upper_body_take(skeleton, rng=np.random.default_rng(seed), bone_lengths=lengths)
    synthesise_depth(folder, poses, skeleton, default_body_mesh(skeleton, lengths),
                     upper_body_camera(width, width * 3 // 4), backend, labels=labels, bone_lengths=lengths,
                     noise=DepthNoise(), seed=seed)


def run_variant(name, folder, backend, particles, detector, online, seed):
    skeleton = default_skeleton()
    truth = read_ground_truth(folder)
    rig = read_calibration(folder / "calibration.yml")
    frames = DepthSequence(depth_files(folder / "depth"), rig[0])
    background = read_depth(folder / "background_depth.png", rig[0])
    load = os.getloadavg()[0]
    start = time.perf_counter()
    result = track_upper_body(frames, rig, skeleton, upper_body_mesh(skeleton), backend,
                              initial_pose=None if online else truth.poses[0], particles=particles, detector=detector,
                              estimate_lengths=online, background=background, seed=seed)
    wall = time.perf_counter() - start
    track, first = result.track, result.init_frame
    tracked = slice(first, track.frames)
    joints = [skeleton.joint_index[j] for j in UPPER_BODY_JOINTS]
    hands = [skeleton.joint_index[j] for j in HANDS]

    def error(index):
        return 1000 * np.linalg.norm(track.joint_positions[tracked][:, index] - truth.joint_positions[tracked][:, index],
                                     axis=-1).mean(axis=1)

    upper, hand = error(joints), error(hands)
    labels = truth.labels[tracked]
    return {"variant": name, "particles": list(particles), "init_frame": first, "init_cost": result.init_cost,
            "frames": int(track.frames - first), "error_mm": upper.tolist(), "mean_mm": float(upper.mean()),
            "std_mm": float(upper.std()), "hands_mean_mm": float(hand.mean()), "hands_std_mm": float(hand.std()),
            "per_action_mm": {a: float(upper[labels == a].mean()) for a in dict.fromkeys(labels)},
            "fps": float(1.0 / track.seconds[tracked].mean()), "cpu_s_per_frame": float(result.cpu_seconds[tracked].mean()),
            "wall_s": wall, "load_average": [round(load, 2), round(os.getloadavg()[0], 2)],
            "detected": result.summary()["detected"], "anthropometry": result.anthropometry}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_depth_out"))
    parser.add_argument("--width", type=int, default=160, help="depth image width (4:3), default 160×120")
    parser.add_argument("--particles", default=",".join(map(str, UPPER_BODY_PARTICLES)), help="torso,right,left (default %(default)s)")
    parser.add_argument("--scale", type=float, default=1.0, help="subject size vs the tracker's default body")
    parser.add_argument("--variants", default="detector,hpf", help="detector (IK particles), hpf (no detections)")
    parser.add_argument("--given-pose", action="store_true", help="start from the true first pose (no online init)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    particles = tuple(int(v) for v in args.particles.split(","))
    folder = args.out / f"take_{args.width}_x{args.scale:g}"
    backend = FastRenderer()
    try:
        make_take(folder, args.width, args.scale, args.seed, backend)
        results = [run_variant(name, folder, backend, particles, name == "detector", not args.given_pose, args.seed)
                   for name in args.variants.split(",")]
    finally:
        backend.release()
    info = json.loads((folder / "ground_truth.json").read_text())
    print(f"{info['frames']} frames at {args.width}×{args.width * 3 // 4}, one depth camera, subject ×{args.scale:g}, "
          f"particles {particles}, {'true first pose' if args.given_pose else 'online initialisation'}")
    print(f"{'variant':10s} {'upper body mm':>16s} {'hands mm':>16s} {'frames/s':>9s} {'cpu s/f':>8s} {'load':>10s}  init")
    for r in results:
        print(f"{r['variant']:10s} {r['mean_mm']:7.1f} ± {r['std_mm']:5.1f}  {r['hands_mean_mm']:7.1f} ± "
              f"{r['hands_std_mm']:5.1f} {r['fps']:9.2f} {r['cpu_s_per_frame']:8.2f} "
              f"{r['load_average'][0]:4.1f}–{r['load_average'][1]:4.1f}  frame {r['init_frame']}")
        print("           per action: " + ", ".join(f"{a} {e:.0f}" for a, e in r["per_action_mm"].items()))
    (args.out / "results.json").write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
