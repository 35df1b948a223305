"""Real footage end to end (../shared/data/real_multiperson: 4 portrait videos, Qualisys calibration, two
people): ``track --footage`` with no first pose, then the figures of issue 16's acceptance that can be
computed without ground truth — the model's silhouette IoU per view against the subtracted
silhouettes and against the man's alone (person masks are his already; with subtraction, his hull
component followed from the first pose, the other foreground masked out), the share of frames at IoU ≥ 0.6, the share of the model's pixels on
foreground, the lowest joint, how far joints lie outside the man's hull, the frames judged lost and
re-initialised — and the report with the
model-over-footage contact sheet to look at.

Run: .venv/bin/python benchmarks/bench_real_footage.py --out /tmp/bench_real [--frames 100] [--width 272]
[--subtraction person]  (learned masks: needs the keypoints extra); ``--defaults``: ``track`` with the
calibration, the footage and ``--out`` only, as the acceptance asks (person masks where the extra is
installed, the default tracking width, HPF+LocalOpt at its budget)
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from addon.body.calibration_io import read_calibration
from addon.body.skeleton import default_skeleton
from addon.tracking.hull import carve, follow_person
from addon.tracking.observations import footage_views, load_views, resolved_method
from addon.tracking.render import CapsuleRenderer
from addon.tracking.run import default_tracking_width

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real_multiperson"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_out/real_footage"))
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--width", type=int, default=272)
    parser.add_argument("--preset", default="HPF")
    parser.add_argument("--evaluations", type=int, default=1000)
    parser.add_argument("--subtraction", default="gaussian",
                        help="silhouettes: gaussian (estimated plates) or person (learned masks, the keypoints extra)")
    parser.add_argument("--defaults", action="store_true",
                        help="run track as issue 16's acceptance does: the calibration, the footage and --out, "
                             "nothing else (the default width, preset, budget and subtraction; --frames still "
                             "applies when below the clip's)")
    parser.add_argument("--reuse", action="store_true", help="measure OUT/track and OUT/report.html of an earlier run")
    parser.add_argument("--silhouettes", type=Path,
                        help="the measured silhouettes from this folder (a `silhouettes` command's output for the "
                             "same frames and width) instead of subtracting again")
    parser.add_argument("--fit-body", action="store_true",
                        help="track with the body mesh fitted to the man (track --renderer fast --estimate-shape) "
                             "and measure with it (OUT/track/body.npz)")
    args = parser.parse_args()
    if not DATA.is_dir():
        sys.exit(f"{DATA} is absent")
    calibration, videos = DATA / "calibration" / "Calib.qca.txt", DATA / "videos"
    track = args.out / "track"
    runner = [sys.executable, "-m", "headless_runner"]
    if args.defaults:
        args.width = default_tracking_width(read_calibration(calibration))
        args.subtraction = resolved_method("auto")
    if not args.reuse:
        chosen = [] if args.defaults else ["--width", str(args.width), "--preset", args.preset, "--evaluations",
                                           str(args.evaluations), "--subtraction", args.subtraction]
        frames = [] if args.defaults and args.frames >= 100 else ["--frames", str(args.frames)]
        fitted = ["--renderer", "fast", "--estimate-shape"] if args.fit_body else []
        subprocess.run([*runner, "track", "--calibration", str(calibration), "--footage", str(videos), *frames,
                        *chosen, *fitted, "--no-blend", "--out", str(track)], check=True)
        subprocess.run([*runner, "report", "--out", str(args.out / "report.html"), "--track", str(track), "--footage",
                        str(videos), "--calibration", str(calibration), "--every", "10"], check=True)
    if args.silhouettes:
        rig = read_calibration(args.silhouettes / "calibration.toml")
        silhouettes = load_views({n: args.silhouettes / n / "silhouette" for n in rig.names}, rig)[:args.frames]
    else:
        silhouettes, rig, _ = footage_views(videos, read_calibration(calibration), None,
                                            args.subtraction, count=args.frames, width=args.width)
    skeleton = default_skeleton()
    with np.load(track / "track.npz") as result:
        poses, lengths, joints = result["poses"], result["bone_lengths"], result["joint_positions"]
    model = np.asarray(model_silhouettes(track, skeleton, rig, poses, lengths[-1] if lengths.ndim > 1 else lengths),
                       dtype=bool)[:, :, :silhouettes.shape[2], :silhouettes.shape[3]]
    first = json.loads((track / "first_pose.json").read_text())
    followed, _ = follow_person(silhouettes[:len(poses)], rig, first["centre_m"])
    # person masks are the man's already; his hull component, followed, drops arms its 4 cm voxels miss
    man = silhouettes[:len(poses)] if args.subtraction == "person" else followed
    flat = (len(poses), len(rig), -1)

    def iou(views):
        return (model & views).reshape(flat).sum(-1) / np.maximum((model | views).reshape(flat).sum(-1), 1)

    everything, his, his_followed = iou(silhouettes[:len(poses)]), iou(man), iou(followed)
    on_foreground = (model & silhouettes[:len(poses)]).reshape(flat).sum(-1) / np.maximum(model.reshape(flat).sum(-1), 1)
    if "component" in first:
        print(f"first pose: person {first['component']} of {first['people_found']} at "
              f"({first['centre_m'][0]:.2f}, {first['centre_m'][1]:.2f}) m, {first['height_m']:.2f} m tall")
    else:
        print(f"first pose: {first['method']}; at ({first['centre_m'][0]:.2f}, {first['centre_m'][1]:.2f}) m, "
              f"{first['keypoint_error_mm']:.0f} mm from the triangulated joints")
    for c, camera in enumerate(rig):
        print(f"{camera.name}: IoU {everything[:, c].mean():.2f} against all foreground, {his[:, c].mean():.2f} "
              f"against the man's (frames ≥ 0.6: {np.mean(his[:, c] >= 0.6):.0%}), model pixels on foreground "
              f"{on_foreground[:, c].mean():.0%}; against his followed hull component {his_followed[:, c].mean():.2f} "
              f"(≥ 0.6: {np.mean(his_followed[:, c] >= 0.6):.0%})")
    recovery = json.loads((track / "summary.json").read_text()).get("recovery")
    if recovery:
        print(f"lost frames {recovery['lost_frames']} ({recovery['lost_reasons']}), re-initialised "
              f"{recovery['recovered_frames']} of those tried {recovery['attempted_frames']}")
    print(f"lowest joint {joints[..., 2].min() * 100:.1f} cm; frames with a joint below z = 0: "
          f"{int((joints[..., 2].min(-1) < 0).sum())}")
    outside = outside_hull(man, rig, joints)
    core = [j for j, name in enumerate(skeleton.joint_names) if not name[1:].startswith(("wrist", "hand", "toe"))]
    print(f"joints outside the man's hull (3 cm voxels, one view may miss): worst {100 * np.nanmax(outside):.1f} cm; "
          f"frames with a joint over 5 cm outside: {int(np.sum(np.nanmax(outside, axis=1) > 0.05))} of {len(joints)}, "
          f"{int(np.sum(np.nanmax(outside[:, core], axis=1) > 0.05))} without wrists, hands and toes; median per "
          f"joint over 2 cm: {_over(skeleton.joint_names, np.nanmedian(outside, axis=0), 0.02)}")
    print(f"report: {args.out / 'report.html'}")


def model_silhouettes(track, skeleton, rig, poses, lengths):
    """The tracked body's silhouettes (T×C×H×W): the fitted body of ``track/body.npz`` (track
    --estimate-shape with the mesh) through the fast renderer, else the limb capsules."""
    if not (track / "body.npz").exists():
        return CapsuleRenderer(skeleton, rig)(poses, lengths)
    from addon.body.tracker_body import load_tracker_body
    from addon.tracking.render import FastRenderer, mesh_renderer

    body_skeleton, body_lengths, mesh = load_tracker_body(track / "body.npz")
    backend = FastRenderer()
    try:
        return mesh_renderer(mesh, body_skeleton, rig, backend)(poses, body_lengths)
    finally:
        backend.release()


def _over(names, values, limit):
    """``name: value cm`` of the values over ``limit`` (m), or ``none``."""
    return ", ".join(f"{n} {100 * v:.0f} cm" for n, v in zip(names, values) if v > limit) or "none"


def outside_hull(silhouettes, rig, joints, voxel=0.03):
    """Per frame and joint (T×J, m): the distance from the joint to the nearest voxel of the visual
    hull of that frame's silhouettes (one view may miss a voxel); NaN where the hull is empty."""
    out = np.full(joints.shape[:2], np.nan)
    for t, (views, points) in enumerate(zip(silhouettes, joints)):
        hull = carve(views, rig, voxel=voxel, tolerance=1)
        if len(hull.points):
            distance = cKDTree(hull.points).query(points)[0]
            out[t] = np.maximum(distance - voxel / 2, 0.0)
    return out


if __name__ == "__main__":
    main()
