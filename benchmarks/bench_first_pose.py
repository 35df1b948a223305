"""The automatic first pose against the true one on real-like synthetic takes (4 cameras; by default
:func:`addon.tracking.synth.real_like_take`: lens distortion, a second body walking past the
tracked one, no plate — the silhouettes are subtracted from the footage against a plate estimated
over the whole clip, in which the tracked body does its action for ``--frames`` frames, then walks
straight away for three times as long (a body that never leaves its place stays in any estimated plate) —,
lighting drift, sensor noise, one camera 8 px narrower than calibrated; ``--clean``: the plain
synth take's silhouettes). The first ``--frames`` frames are tracked. Each take is tracked twice — from the first pose estimated from the
silhouettes (addon/tracking/first_pose.py, at its bone lengths) and from the true first pose at the
true lengths — on the same silhouettes (the person at the true start position followed, the other
masked out, as ``track --person`` does). Printed: MPJPE (mm) of the first frame and of the whole
track, and why the first pose is off — the root's distance, the error with the root put on the
truth's, the error against the left/right-swapped truth, the heading found against the true one,
the bone lengths' mean error — and processor seconds of the estimate.

With ``--keypoints simulated`` both runs also fuse 2D keypoints (the keypoint term at its default
weight), simulated from the truth through the calibrated cameras with MediaPipe's measured errors
(:class:`addon.tracking.keypoints.KeypointNoise`), and the first pose is fitted to frame 0's keypoints
(:func:`addon.tracking.first_pose.keypoint_first_pose`; the body scaled over the first 10 frames' keypoints,
``keypoint_frames_scale``), as ``track --footage`` does with the keypoints extra;
each frame's silhouette weights from the views' agreement with the keypoints are printed too (docs/keypoints.md §8).

Run: .venv/bin/python benchmarks/bench_first_pose.py [--frames 20] [--width 320] [--seeds 0 1] [--clean]
[--subtraction person] [--keypoints simulated]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from addon.body.body_mesh import default_body_mesh
from addon.body.calibration_io import read_calibration
from addon.body.cameras import default_ring
from addon.body.procedural import sequence, walk
from addon.body.skeleton import default_skeleton
from addon.tracking.first_pose import (
    KEYPOINT_LENGTH_FRAMES,
    estimate_first_pose,
    keypoint_first_pose,
)
from addon.tracking.hull import follow_person
from addon.tracking.keypoint_io import KeypointFrames
from addon.tracking.keypoints import simulate_keypoints, skeleton_keypoints
from addon.tracking.likelihood import KEYPOINT_WEIGHT, keypoint_view_weights
from addon.tracking.observations import footage_views, silhouette_views
from addon.tracking.presets import preset
from addon.tracking.render import CapsuleRenderer, FastRenderer
from addon.tracking.synth import read_ground_truth, real_like_take
from addon.tracking.track import track
from headless_runner.cli import main as runner

TAKES = ("walk", "punch", "wave")
SECOND_START = (1.2, 1.2)  # where the second body starts walking diagonally away (m), off the cameras' lines through the first


def mpjpe(joints, truth):
    return np.linalg.norm(joints - truth, axis=-1).mean(axis=-1) * 1000


def swapped(skeleton, joints):
    """Joints (…×J×3) with every left joint exchanged for its right one."""
    names = skeleton.joint_names
    other = [{"l": "r", "r": "l"}.get(n[0], "") + n[1:] for n in names]
    return joints[..., [names.index(o) if o in names else i for i, o in enumerate(other)], :]


def heading(skeleton, joints):
    """The facing about the vertical (degrees) of joints J×3: the hip line turned 90°."""
    line = joints[skeleton.joint_index["rhip"], :2] - joints[skeleton.joint_index["lhip"], :2]
    return float(np.rad2deg(np.arctan2(line[1], line[0]) + np.pi / 2)) % 360


def make_take(folder, name, frames, width, seed, clean, subtraction="gaussian"):
    """A take in ``folder``: its rig, ground truth and silhouettes (T×C×H×W)."""
    if clean:
        runner(["synth", "--out", str(folder), "--actions", f"{name}:{frames}", "--cameras", "4", "--width",
                str(width), "--height", str(width * 3 // 4), "--seed", str(seed + 5), "--scale", "1.05"])
        rig = read_calibration(next(folder.glob("calibration.*")))
        return rig, read_ground_truth(folder), silhouette_views(folder, rig)
    skeleton = default_skeleton()
    lengths = skeleton.default_lengths * 1.05
    rng = np.random.default_rng(seed + 5)
    action, _ = sequence(skeleton, [(name, frames)], rng=rng, bone_lengths=lengths)
    away = walk(skeleton, 3 * frames, heading=-np.pi / 4, bone_lengths=lengths, rng=rng)  # along −x −y: across every view
    away[:, :2] += action[-1, :2] - away[0, :2]
    poses = np.vstack([action, away])
    other = walk(skeleton, len(poses), heading=np.pi / 4, rng=rng)  # towards +x −y, away from the first body
    other[:, :2] += np.asarray(SECOND_START) - other[0, :2]
    rig = default_ring(n=4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=width, height_px=width * 3 // 4)
    renderer = FastRenderer()
    try:
        real_like_take(folder, poses, other, skeleton, default_body_mesh(skeleton, lengths), rig, renderer,
                       bone_lengths=lengths, seed=seed + 5)
    finally:
        renderer.release()
    calibrated = read_calibration(next(folder.glob("calibration.*")))
    views, seen, _ = footage_views(folder / "footage", calibrated, method=subtraction, count=frames, size_policy="crop")
    return seen, read_ground_truth(folder), views


def print_agreement(take, silhouettes, keypoints, rig):
    """Per frame, the mean over the views of the keypoints' share inside the silhouettes and of the
    silhouette weights the fusion gives them."""
    rows = np.array([keypoint_view_weights(views, *keypoints[t], rig) for t, views in enumerate(silhouettes)])
    shares, weights = np.nanmean(rows[:, 0], axis=1), rows[:, 2].mean(axis=1)  # T×(inside, near, weights)×C
    print(f"{take}: keypoints inside the silhouettes per frame (mean over the views): "
          + " ".join(f"{s:.2f}" for s in shares) + "\n  silhouette weight per frame (mean over the views): "
          + " ".join(f"{w:.2f}" for w in weights), flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--takes", nargs="+", default=list(TAKES), choices=TAKES)
    parser.add_argument("--evaluations", type=int, default=1000, help="of the tracking runs (HPF)")
    parser.add_argument("--clean", action="store_true", help="the plain synth takes instead of real-like ones")
    parser.add_argument("--subtraction", default="gaussian",
                        help="real-like takes: gaussian (estimated plate) or person (learned masks, the keypoints extra)")
    parser.add_argument("--keypoints", choices=("none", "simulated"), default="none",
                        help="simulated: fuse keypoints simulated from the truth, the first pose fitted to them")
    args = parser.parse_args()
    skeleton = default_skeleton()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.takes:
            for seed in args.seeds:
                rig, truth, views = make_take(Path(tmp) / f"{name}_{seed}", name, args.frames, args.width, seed,
                                              args.clean, args.subtraction)
                start = truth.joint_positions[0, 0, :2]
                if not args.clean:
                    views, _ = follow_person(views, rig, start)
                renderer = CapsuleRenderer(skeleton, rig)
                keypoints, fused = None, {}
                if args.keypoints == "simulated":
                    simulated = simulate_keypoints(skeleton_keypoints(skeleton, truth.joint_positions[:len(views)]),
                                                   rig, seed=seed)
                    keypoints = KeypointFrames(simulated.pixels, simulated.confidences, "simulated")
                    fused = {"keypoints": keypoints, "keypoint_weight": KEYPOINT_WEIGHT}
                    print_agreement(f"{name} seed {seed}", views, keypoints, rig)
                started = time.process_time()
                first_config = preset("HPF", skeleton, evaluations=2500)
                if keypoints is None:
                    found = estimate_first_pose(views[0], rig, skeleton, renderer, first_config, near=start, seed=seed)
                else:
                    found = keypoint_first_pose(*keypoints[0], views[0], rig, skeleton, renderer, first_config,
                                                seed=seed, floor=0.0, length_frames=[
                                                    keypoints[t] for t in range(min(KEYPOINT_LENGTH_FRAMES, len(views)))])
                seconds = time.process_time() - started
                config = preset("HPF", skeleton, evaluations=args.evaluations)
                runs = {}
                for kind, pose, lengths in (("auto", found.pose, found.bone_lengths),
                                            ("true", truth.poses[0], truth.bone_lengths)):
                    result = track(views, skeleton, rig, renderer, pose, config, bone_lengths=lengths, seed=seed,
                                   likelihood_options={"floor": 0.0}, **fused)
                    runs[kind] = mpjpe(result.joint_positions, truth.joint_positions[:len(result.poses)])
                joints = skeleton.joint_positions(found.pose[None], found.bone_lengths)[0]
                real = truth.joint_positions[0]
                first = mpjpe(joints, real)
                rooted = mpjpe(joints - joints[0] + real[0], real)
                mirror = mpjpe(joints, swapped(skeleton, real))
                turn = (heading(skeleton, joints) - heading(skeleton, real) + 180) % 360 - 180
                bones = 1000 * np.abs(found.bone_lengths - truth.bone_lengths)[1:].mean()
                rows.append((name, seed, first, runs["auto"].mean(), runs["true"].mean()))
                print(f"{name} seed {seed}: first pose {first:.0f} mm (root {1000 * np.linalg.norm(joints[0] - real[0]):.0f}"
                      f" mm off, {rooted:.0f} mm with the root on the truth's, {mirror:.0f} mm against the left/right-"
                      f"swapped truth, heading {turn:+.0f}° off, bone lengths {bones:.0f} mm off; {seconds:.1f} CPU-s); "
                      f"track from it {runs['auto'].mean():.1f} mm, from the true pose {runs['true'].mean():.1f} mm",
                      flush=True)
    gaps = np.array([r[3] - r[4] for r in rows])
    print(f"auto − true MPJPE over {len(rows)} {'clean' if args.clean else 'real-like'} takes: {gaps.mean():.1f} ± "
          f"{gaps.std():.1f} mm (median {np.median(gaps):.1f}); within 10 mm: {np.mean(gaps <= 10):.0%}")


if __name__ == "__main__":
    main()
