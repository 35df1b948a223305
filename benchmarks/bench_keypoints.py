"""Keypoints against silhouettes on the model-mismatch takes (issue 23, item 5).

The takes are :mod:`bench_mismatch`'s (CMU 13_29 clips retargeted onto the body model, played by
a subject of other proportions and widths; 4 cameras at 640×480, noisy silhouettes), rendered here
once more with shaded composites (``--shading``: Lambertian light from the camera; ``--colour``:
camera noise), the RGB a keypoint model sees. Per take, MediaPipe Pose runs once (on the full
frames, or with ``--crop`` on each view cropped around its noisy silhouette) through the
``keypoints`` command in the keypoint environment (``--keypoint-python``, default
``.venv-keypoints/bin/python``: scripts/setup_keypoints.sh) and its file is kept in the take's
folder; everything else runs in this interpreter. Cases:

- ``a``: HPF+LocalOpt on the silhouettes (bench_mismatch's ``run_case``);
- ``b``: keypoints + DLT alone: per frame :func:`~addon.tracking.keypoints.fix_swaps` then
  :func:`~addon.tracking.keypoints.triangulate`; a joint no two views agree on keeps its last
  triangulated position (the share of such joint-frames is printed as ``held``);
- ``c``: ``track --preset DD-HPF --detector keypoints --keypoints FILE --keypoint-weight 0``;
- ``d``: the same with the default ``--keypoint-weight`` (the keypoint term beside the silhouettes);
- ``e``: ``track --preset HPF+LocalOpt --keypoints FILE``;
- ``f``: ``track --preset HPF+LocalOpt`` without keypoints: ``a`` through the same command and
  defaults as ``c``–``e`` (``a`` uses bench_mismatch's filter options), the baseline of ``e``.

``c``–``e`` need ``track --keypoints`` / ``--keypoint-weight``; where ``track --help`` lacks them the
case is reported as not available. Printed per case: MPJPE-12 mean ± std / median (mm), the worst
frame, the left/right swap rate (:func:`bench_tracking.swapped_frames`), CPU s/frame (this process
and its children; MediaPipe's time is printed on its own, per frame of 4 views). Per take, how well
MediaPipe sees the renders: per view the share of frames with a person found, the 2D error of the
confident MPJPE-12 joints to the projected ground truth (px at 640×480) and the 2D swap rate (frames
where a confident limb pair is nearer the opposite limb's projection).

``--source simulated``: instead of MediaPipe, the true joints projected with MediaPipe-like errors
(:class:`~addon.tracking.keypoints.KeypointNoise`: noise, a fixed offset per joint, whole-view
left/right swaps at 0–9 % per view, missed views and joints, outliers) — MediaPipe misses our plain
renders too often to stand for a keypoint model on real footage (docs/keypoints.md §4).

Run: .venv/bin/python benchmarks/bench_keypoints.py --quick          (1 take, 10 frames, cases a, b)
     .venv/bin/python benchmarks/bench_keypoints.py --clips "jumping jacks" --subjects small-slender --frames 30
     .venv/bin/python benchmarks/bench_keypoints.py       (every take, 45 frames, into bench_out/keypoints)
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import bench_mismatch as mismatch  # noqa: E402
from bench_tracking import swapped_frames  # noqa: E402

from addon.body.cameras import default_ring  # noqa: E402
from addon.tracking.keypoint_io import load_keypoints  # noqa: E402
from addon.tracking.keypoints import (JOINT_INDEX, MIN_CONFIDENCE, KeypointNoise, fix_swaps,  # noqa: E402
                                      triangulate, write_simulated_keypoints)
from addon.tracking.synth import synthesise  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CASES = {"a": "HPF+LocalOpt, silhouettes", "b": "keypoints + DLT", "c": "DD-HPF, keypoints (weight 0)",
         "d": "DD-HPF, keypoints + silhouettes", "e": "HPF+LocalOpt + keypoints",
         "f": "HPF+LocalOpt via track"}
LIMBS_2D = ((("lelbow", "lwrist"), ("relbow", "rwrist")), (("lknee", "lankle"), ("rknee", "rankle")))
OPTIONS = {"mirror_share": 0.0, "velocity_share": 0.0, "velocity_damping": 0.8, "widen_ratio": 0.0, "turn_share": 0.0}


def take_rig():
    """The takes' cameras (bench_mismatch's ring, 640×480)."""
    return default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)


def make_take(folder, clip, subject_name, frames, seed, shading, colour):
    """Render the clip's noisy take with shaded composites (once; reused when present):
    ``(truth joints T×J×3, body, poses)``."""
    poses, body = mismatch.subject_poses(clip, subject_name, frames)
    skeleton = body.skeleton
    if not (folder / "noisy" / "ground_truth.npz").exists():
        from addon.tracking.render import FastRenderer

        renderer = FastRenderer()
        try:
            synthesise(folder / "noisy", poses, skeleton, body.mesh, take_rig(), renderer,
                       bone_lengths=body.bone_lengths, noise=replace(mismatch.NOISE, shading=shading, colour=colour),
                       seed=seed)
        finally:
            renderer.release()
    return skeleton.joint_positions(poses, body.bone_lengths), body, poses


def detect_keypoints(folder, python, crop):
    """The take's keypoint file, made once by the ``keypoints`` command in ``python`` (``crop``: each
    view cropped around its noisy silhouette, ``--crop-from``): ``(path, ms per frame of 4 views)``,
    or ``(None, reason)`` when that environment is missing or the command fails."""
    stem = "keypoints_crop" if crop else "keypoints"
    path, timing = folder / f"{stem}.npz", folder / f"{stem}_timing.json"
    if path.exists() and timing.exists():
        return path, json.loads(timing.read_text())["ms_per_frame"]
    if not Path(python).exists():
        return None, f"no keypoint environment at {python} (run scripts/setup_keypoints.sh)"
    take = folder / "noisy"
    names = [c.name for c in take_rig()]
    started = time.perf_counter()
    command = [str(python), "-m", "headless_runner", "keypoints", "--calibration", str(take / "calibration.yml"),
               "--rgb", *[str(take / n / "composite") for n in names], "--out", str(path)]
    command += ["--crop-from", str(take)] if crop else []
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        return None, f"keypoints failed: {done.stderr.strip().splitlines()[-1:]}"
    frames = len(load_keypoints(path, take_rig()))
    per_image = re.search(r"MediaPipe (\d+) ms per image", done.stdout)
    ms = 4 * float(per_image[1]) if per_image else 1000 * (time.perf_counter() - started) / frames
    timing.write_text(json.dumps({"ms_per_frame": ms, "log": done.stdout.splitlines()}))
    return path, ms


def simulated_keypoints(folder, seed):
    """The take's simulated keypoint file (:func:`~addon.tracking.keypoints.simulate_keypoints`: the
    true joints projected with MediaPipe-like noise, swaps, misses and outliers), made once."""
    path = folder / f"keypoints_simulated-{seed}.npz"
    if not path.exists():
        write_simulated_keypoints(folder / "noisy", path, KeypointNoise(), seed=seed + 11)
    return path, 0.0


def seen_in_2d(frames, rig, truth, skeleton):
    """Per view: the share of frames with a person found, the median and mean 2D error (px) of the
    confident MPJPE-12 joints to the projected truth, and the share of frames with a 2D limb swap."""
    out = {}
    joints = [JOINT_INDEX[j] for j in mismatch.MPJPE_JOINTS]
    truth_joints = truth[:, [skeleton.joint_index[j] for j in mismatch.MPJPE_JOINTS]]
    for c, camera in enumerate(rig):
        found, errors, swapped = [], [], []
        for t in range(len(frames)):
            pixels, confidences = frames[t]
            found.append(confidences[c].max() > 0)
            projected = camera.project(truth_joints[t])
            confident = confidences[c, joints] > MIN_CONFIDENCE
            errors.extend(np.linalg.norm(pixels[c, joints] - projected, axis=1)[confident])
            truth_2d = dict(zip(mismatch.MPJPE_JOINTS, projected))
            swap = False
            for left, right in LIMBS_2D:
                names = (*left, *right)
                if all(confidences[c, JOINT_INDEX[n]] > MIN_CONFIDENCE for n in names):
                    seen = {n: pixels[c, JOINT_INDEX[n]] for n in names}
                    straight = sum(np.linalg.norm(seen[a] - truth_2d[a]) + np.linalg.norm(seen[b] - truth_2d[b])
                                   for a, b in zip(left, right))
                    crossed = sum(np.linalg.norm(seen[a] - truth_2d[b]) + np.linalg.norm(seen[b] - truth_2d[a])
                                  for a, b in zip(left, right))
                    swap |= crossed < straight
            swapped.append(swap)
        errors = np.array(errors)
        out[camera.name] = {"found": float(np.mean(found)), "joints": int(len(errors)),
                            "median_px": float(np.median(errors)) if len(errors) else float("nan"),
                            "mean_px": float(errors.mean()) if len(errors) else float("nan"),
                            "swap_rate": float(np.mean(swapped))}
    return out


def keypoints_dlt(frames, rig, skeleton, truth):
    """Case b: per frame swaps undone and DLT; returns the skeleton-shaped estimate (T×J×3; the
    joints keypoints lack are the truth's, so they add no error; NaN before a joint's first
    triangulation), the share of held joint-frames and the CPU seconds per frame."""
    cpu = mismatch.cpu_seconds()
    names = mismatch.MPJPE_JOINTS
    estimate = truth.copy()
    last = np.full((len(names), 3), np.nan)
    held = 0
    for t in range(len(frames)):
        pixels, confidences = frames[t]
        pixels, confidences, _ = fix_swaps(pixels, confidences, rig, source=f"frame {t}")
        points = triangulate(pixels, confidences, rig, source=f"frame {t}")[0][[JOINT_INDEX[n] for n in names]]
        missing = ~np.isfinite(points).all(axis=1)
        held += int(missing.sum())
        last = np.where(missing[:, None], last, points)
        estimate[t, [skeleton.joint_index[n] for n in names]] = last
    cpu = (mismatch.cpu_seconds() - cpu) / len(frames)
    return estimate, held / (len(frames) * len(names)), cpu


def figures(skeleton, estimate, truth, cpu):
    """MPJPE-12 figures of an estimate: per frame the mean over the joints it has (a joint not yet
    triangulated once is NaN there; frames with none are left out)."""
    joints = [skeleton.joint_index[j] for j in mismatch.MPJPE_JOINTS]
    per_joint = 1000 * np.linalg.norm(estimate[:, joints] - truth[:, joints], axis=-1)
    ok = np.isfinite(per_joint).any(axis=1)
    if not ok.any():
        return {"error": "no joint triangulated in any frame"}
    error = np.full(len(per_joint), np.nan)
    error[ok] = np.nanmean(per_joint[ok], axis=1)
    e = error[ok]
    return {"error_mm": np.round(error, 1).tolist(), "mean": float(e.mean()), "std": float(e.std()),
            "median": float(np.median(e)), "worst": float(e.max()), "worst_frame": int(np.flatnonzero(ok)[e.argmax()]),
            "swap_rate": float(swapped_frames(skeleton, np.where(np.isfinite(estimate), estimate, truth)[ok],
                                              truth[ok]).mean()),
            "frames_scored": int(ok.sum()),
            "joints_scored": float(np.isfinite(per_joint).mean()), "cpu_s_per_frame": cpu}


def track_options():
    """Which of ``--keypoints`` / ``--keypoint-weight`` the ``track`` command has."""
    done = subprocess.run([sys.executable, "-m", "headless_runner", "track", "--help"], cwd=ROOT,
                          capture_output=True, text=True)
    return {option for option in ("--keypoints", "--keypoint-weight") if option in done.stdout}


def track_case(folder, case, keypoints, frames, width, evaluations, renderer, seed, skeleton, truth):
    """Cases c–f through the ``track`` command on the noisy take from the frame-0 BVH."""
    out = folder / f"track_{case}"
    shutil.rmtree(out, ignore_errors=True)  # track resumes a checkpoint it finds there: always track anew
    preset_name = "HPF+LocalOpt" if case in "ef" else "DD-HPF"
    command = [sys.executable, "-m", "headless_runner", "track", "--synth", str(folder / "noisy"), "--out", str(out),
               "--init-motion", str(folder / "frame0.bvh"), "--frames", str(frames), "--width", str(width),
               "--preset", preset_name, "--renderer", renderer, "--seed", str(seed), "--no-blend"]
    if case != "f":
        command += ["--keypoints", str(keypoints)]
    if case in "cd":
        command += ["--detector", "keypoints"]
    if case == "c":
        command += ["--keypoint-weight", "0"]
    if evaluations:
        command += ["--evaluations", str(evaluations)]
    cpu = mismatch.cpu_seconds()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    cpu = (mismatch.cpu_seconds() - cpu) / frames
    if done.returncode != 0:
        return {"error": (done.stderr.strip().splitlines() or ["?"])[-1]}
    with np.load(out / "track.npz") as data:
        estimate = data["joint_positions"]
    return figures(skeleton, estimate, truth[:len(estimate)], cpu)


def row(label, r):
    if "error" in r:
        return f"  {label:34s} {r['error']}"
    return (f"  {label:34s} {r['mean']:6.1f} ± {r['std']:5.1f} / {r['median']:5.1f}  "
            f"{r['worst']:6.1f}@{r['worst_frame']:<3d} {100 * r['swap_rate']:5.1f} % {r['cpu_s_per_frame']:7.3f}" +
            (f"   held {100 * r['held']:.1f} %, scored {100 * r['joints_scored']:.0f} %" if "held" in r else ""))


def summary(results, cases):
    """One line per case over every take (the frames of all takes pooled), and MediaPipe's views."""
    lines = ["over every take:"]
    for case in cases:
        runs = [t["cases"][case] for t in results if "error" not in t["cases"].get(case, {"error": ""})]
        if not runs:
            lines.append(f"  {case} {CASES[case]:32s} no take scored")
            continue
        error = np.concatenate([r["error_mm"] for r in runs]).astype(float)
        error = error[np.isfinite(error)]
        swaps, cpu = np.mean([r["swap_rate"] for r in runs]), np.mean([r["cpu_s_per_frame"] for r in runs])
        lines.append(f"  {case} {CASES[case]:32s} {error.mean():6.1f} ± {error.std():5.1f} / {np.median(error):5.1f} "
                     f"mm, worst {error.max():.0f}, swaps {100 * swaps:.1f} %, {cpu:.3f} CPU s/frame, "
                     f"{len(runs)}/{len(results)} takes")
    views = [v for t in results for v in t.get("views", {}).values()]
    if views:
        ms = np.mean([t["mediapipe_ms_per_frame"] for t in results if "mediapipe_ms_per_frame" in t])
        lines.append(f"  2D keypoints: a person in {100 * np.mean([v['found'] for v in views]):.0f} % of the view-frames, "
                     f"2D swaps {100 * np.mean([v['swap_rate'] for v in views]):.1f} % of them, {ms:.0f} ms per frame "
                     "of 4 views")
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_out") / "keypoints")
    parser.add_argument("--quick", action="store_true", help="1 take (jumping jacks, small subject), 10 frames, a, b")
    parser.add_argument("--frames", type=int, default=45)
    parser.add_argument("--width", type=int, default=320, help="tracking width (4:3; the takes are 640×480)")
    parser.add_argument("--evaluations", type=int, help="per frame (default: the preset's)")
    parser.add_argument("--cases", default="a,b,c,d,e,f", help=", ".join(f"{k}: {v}" for k, v in CASES.items()))
    parser.add_argument("--clips", default="jumping jacks,arm circles,twist")
    parser.add_argument("--subjects", default=",".join(mismatch.SUBJECTS))
    parser.add_argument("--shading", type=float, default=0.7, help="composite shading 0..1 (default 0.7)")
    parser.add_argument("--colour", type=float, default=3.0, help="composite camera noise σ, 8-bit (default 3)")
    parser.add_argument("--crop", action="store_true",
                        help="MediaPipe on each view cropped around its (noisy) silhouette (keypoints --crop-from)")
    parser.add_argument("--keypoint-python", type=Path, default=ROOT / ".venv-keypoints" / "bin" / "python")
    parser.add_argument("--source", choices=("mediapipe", "simulated"), default="mediapipe",
                        help="the 2D keypoints: MediaPipe on the composites, or simulated from the ground truth with "
                             "MediaPipe-like errors (keypoints.KeypointNoise; needs no extra)")
    parser.add_argument("--renderer", choices=("capsule", "fast"), default="capsule")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if not (mismatch.CAPTURE.exists() and mismatch.ASF.exists()):
        print(f"skipped: the CMU capture {mismatch.CAPTURE} or its skeleton {mismatch.ASF} is absent")
        return 0
    if args.quick:
        args.frames, args.clips, args.subjects, args.cases = 10, "jumping jacks", next(iter(mismatch.SUBJECTS)), "a,b"
        args.out = args.out.with_name(args.out.name + "_quick")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    available = track_options()
    missing = {"--keypoints", "--keypoint-weight"} - available
    print(f"{args.frames} frames at 30 fps, 4 cameras rendered at 640×480 (composites shaded {args.shading:g}, "
          f"MediaPipe on {'views cropped to the silhouette' if args.crop else 'full frames'}, "
          f"noise σ {args.colour:g}), tracked at {args.width}×{args.width * 3 // 4}, {args.renderer} model, "
          f"seed {args.seed}; MPJPE-12 in mm")
    if missing and set(cases) & set("cde"):
        print(f"cases c–e need track {' and '.join(sorted(missing))}, which this checkout's track lacks: not run")
    results, start = [], time.perf_counter()
    for clip in [c.strip() for c in args.clips.split(",")]:
        for subject in [s.strip() for s in args.subjects.split(",")]:
            folder = args.out / f"{clip}-{subject}-{args.frames}".replace(" ", "_")
            truth, body, poses = make_take(folder, clip, subject, args.frames, args.seed, args.shading, args.colour)
            init = mismatch.first_frame_motion(folder, body, poses[0])
            skeleton = body.skeleton
            if not set(cases) - {"a", "f"}:
                path, ms = None, "not needed"
            elif args.source == "simulated":
                path, ms = simulated_keypoints(folder, args.seed)
            else:
                path, ms = detect_keypoints(folder, args.keypoint_python, args.crop)
            take = {"clip": clip, "subject": subject, "cases": {}}
            print(f"{clip} / {subject}:")
            if path is not None:
                frames = load_keypoints(path, take_rig())
                take["views"] = seen_in_2d(frames, take_rig(), truth, skeleton)
                take["mediapipe_ms_per_frame"] = ms
                print(f"  {args.source} keypoints: {ms:.0f} ms per frame of 4 views; per view: found / 2D error "
                      "median (mean) of confident joints / 2D swaps")
                for name, v in take["views"].items():
                    print(f"    {name}: {100 * v['found']:5.1f} % / {v['median_px']:5.1f} ({v['mean_px']:5.1f}) px "
                          f"over {v['joints']} joints / {100 * v['swap_rate']:4.1f} %")
            elif set(cases) - {"a", "f"}:
                print(f"  keypoints: {ms}")
            print(f"  {'case':34s} {'mean ± std / median':>22s}  {'worst@frame':>10s} {'swaps':>7s} {'cpu s':>7s}")
            for case in cases:
                label = f"{case} {CASES[case]}"
                if case == "a":
                    r = mismatch.run_case(folder, "noisy", truth, init, "HPF+LocalOpt", args.width, args.evaluations,
                                          args.renderer, args.seed, OPTIONS)
                    r = {k: r[k] for k in ("error_mm", "mean", "std", "median", "worst", "worst_frame", "swap_rate",
                                           "cpu_s_per_frame")}
                elif case == "f":
                    r = track_case(folder, case, None, args.frames, args.width, args.evaluations, args.renderer,
                                   args.seed, skeleton, truth)
                elif path is None:
                    r = {"error": "no keypoints"}
                elif case == "b":
                    estimate, held, cpu = keypoints_dlt(load_keypoints(path, take_rig()), take_rig(), skeleton, truth)
                    r = figures(skeleton, estimate, truth, cpu) | {"held": held}
                elif missing:
                    r = {"error": f"not available: track lacks {', '.join(sorted(missing))}"}
                else:
                    r = track_case(folder, case, path, args.frames, args.width, args.evaluations, args.renderer,
                                   args.seed, skeleton, truth)
                take["cases"][case] = r
                print(row(label, r), flush=True)
            results.append(take)
    for line in summary(results, cases):
        print(line)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / (f"results-{args.frames}-{'_'.join(cases)}{'-crop' if args.crop else ''}"
                       f"{'-simulated' if args.source == 'simulated' else ''}.json")
    path.write_text(json.dumps(results, indent=1))
    print(f"wrote {path} in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
