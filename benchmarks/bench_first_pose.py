"""The automatic first pose against the true one: synthetic takes (4 cameras), each tracked twice —
from the first pose estimated from the silhouettes (addon/tracking/first_pose.py, at its bone lengths)
and from the true first pose at the true lengths — MPJPE (mm) of the first frame and of the whole
track, the heading found, and processor seconds of the estimate.

Run: .venv/bin/python benchmarks/bench_first_pose.py [--frames 20] [--width 320] [--seeds 0 1]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from addon.body.calibration_io import read_calibration
from addon.body.skeleton import default_skeleton
from addon.tracking.first_pose import estimate_first_pose
from addon.tracking.observations import silhouette_views
from addon.tracking.presets import preset
from addon.tracking.render import CapsuleRenderer
from addon.tracking.synth import read_ground_truth
from addon.tracking.track import track
from headless_runner.cli import main as runner

TAKES = {"walk": "walk:{n}", "punch": "punch:{n}", "wave": "wave:{n}"}


def mpjpe(joints, truth):
    return np.linalg.norm(joints - truth, axis=-1).mean(axis=-1) * 1000


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--evaluations", type=int, default=1000, help="of the tracking runs (HPF)")
    args = parser.parse_args()
    skeleton = default_skeleton()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, actions in TAKES.items():
            for seed in args.seeds:
                take = Path(tmp) / f"{name}_{seed}"
                runner(["synth", "--out", str(take), "--actions", actions.format(n=args.frames), "--cameras", "4",
                        "--width", str(args.width), "--height", str(args.width * 3 // 4), "--seed", str(seed + 5),
                        "--scale", "1.05"])
                rig = read_calibration(next(take.glob("calibration.*")))
                truth, views = read_ground_truth(take), silhouette_views(take, rig)
                renderer = CapsuleRenderer(skeleton, rig)
                started = time.process_time()
                found = estimate_first_pose(views[0], rig, skeleton, renderer, preset("HPF", skeleton, evaluations=2500),
                                            seed=seed)
                seconds = time.process_time() - started
                config = preset("HPF", skeleton, evaluations=args.evaluations)
                runs = {}
                for start, pose, lengths in (("auto", found.pose, found.bone_lengths),
                                             ("true", truth.poses[0], truth.bone_lengths)):
                    result = track(views, skeleton, rig, renderer, pose, config, bone_lengths=lengths, seed=seed)
                    runs[start] = mpjpe(result.joint_positions, truth.joint_positions[:len(result.poses)])
                first = mpjpe(skeleton.joint_positions(found.pose[None], found.bone_lengths)[0], truth.joint_positions[0])
                rows.append((name, seed, first, runs["auto"].mean(), runs["true"].mean(), found.summary["heading_deg"],
                             seconds))
                print(f"{name} seed {seed}: first pose {first:.0f} mm (heading {found.summary['heading_deg']:.0f}°, "
                      f"{seconds:.1f} CPU-s); track from it {runs['auto'].mean():.1f} mm, from the true pose "
                      f"{runs['true'].mean():.1f} mm", flush=True)
    gaps = np.array([r[3] - r[4] for r in rows])
    print(f"auto − true MPJPE over {len(rows)} takes: {gaps.mean():.1f} ± {gaps.std():.1f} mm "
          f"(median {np.median(gaps):.1f}); within 10 mm: {np.mean(gaps <= 10):.0%}")


if __name__ == "__main__":
    main()
