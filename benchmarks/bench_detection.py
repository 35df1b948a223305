"""Detector-driven tracking figures (thesis Table 3.3 on synthetic data): APF, HPF, DD-HPF, DD-HPF+, DD-HPF+5+1.

Synthetic 4-view sequences of fast arm actions (punch, wave, arm circles, clap at ``--speed``
times their natural tempo) rendered with the body mesh at other proportions (``--scale``), with
noisy silhouettes and RGB footage whose head and hands are skin-coloured (shading, camera noise,
coloured boxes in the background plates, some of them skin-like).  The skin colour model (Jones
& Rehg) is trained on a separate synthetic take of other actions.  Every filter spends the same likelihood evaluations
per frame (``--evaluations``), tracks with limb capsules at the default proportions and estimates
the bone lengths on the first frame.  Per filter: mean ± std of the 3D error of the standard
joints and of the end-effectors (head, hands) in mm, over all frames of all sequences; s/frame;
and for the detector-driven ones the precision and recall of the 3D hand/head candidates (a
candidate within ``--match`` metres of a true part is a hit) and the share of frames where some
layer fell back to plain HPF.

The procedural punch holds its guard with the forearms against the chest, inside the torso's
collision spheres (eq. 3.29): its ground truth costs 0.9–1.5 in collision penalty, so every filter
is pushed off the guard there, IK particles on the true hands included.

Run: .venv/bin/python benchmarks/bench_detection.py --frames 30 --jobs 2 --out /tmp/bench_detection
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

import numpy as np  # noqa: E402

from addon.body.body_mesh import default_body_mesh  # noqa: E402
from addon.body.calibration_io import read_calibration  # noqa: E402
from addon.body.cameras import CameraRig, default_ring  # noqa: E402
from addon.body.procedural import sequence  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.tracking.detection import FootageFrames, MultiViewPartDetector  # noqa: E402
from addon.tracking.ik import effector_chain, effector_positions  # noqa: E402
from addon.tracking.render import CapsuleRenderer  # noqa: E402
from addon.tracking.observations import load_views  # noqa: E402
from addon.tracking.presets import preset  # noqa: E402
from addon.tracking.skin_colour import SKIN_PARTS, SkinColourModel, train_from_synth  # noqa: E402
from addon.tracking.synth import Noise, read_ground_truth, synthesise  # noqa: E402
from addon.tracking.track import track  # noqa: E402

STANDARD_JOINTS = ("pelvis", "neck", "head_top", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
                   "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
ACTIONS = ("punch", "wave", "arm_circles", "clap")
TRAINING = (("walk", 20), ("jump", 20), ("kick", 20), ("crouch", 20))
FILTERS = ("APF", "HPF", "DD-HPF", "DD-HPF+", "DD-HPF+5+1")
NOISE = Noise(erode=1, blobs=0.5, blob_radius=4.0, shading=0.5, colour=6.0)


def render(out, segments, scale, seed, speed):
    """One synthetic take (mesh subject, 4 cameras at 640×480), unless already there."""
    if (out / "ground_truth.npz").exists():
        return
    from addon.tracking.render import FastRenderer

    skeleton = default_skeleton()
    lengths = skeleton.default_lengths * scale
    poses, labels = sequence(skeleton, segments, fps=30.0, rng=np.random.default_rng(seed), bone_lengths=lengths,
                             speed=speed)
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)
    renderer = FastRenderer()
    try:
        synthesise(out, poses, skeleton, default_body_mesh(skeleton, lengths), rig, renderer, labels=labels,
                   bone_lengths=lengths, noise=NOISE, seed=seed)
    finally:
        renderer.release()


def candidate_hits(candidates, parts, match):
    """Candidates of one frame that hit a true part, one to one (greedy, within ``match`` m)."""
    candidates = candidates[np.isfinite(candidates[:, 0])]
    if not len(candidates):
        return 0
    D = np.linalg.norm(candidates[:, None] - parts[None], axis=-1)
    hits = 0
    while np.isfinite(D).any() and D.min() <= match:
        i, j = np.unravel_index(np.argmin(D), D.shape)
        hits += 1
        D[i, :], D[:, j] = np.inf, np.inf
    return hits


def run_filter(name, folder, model_path, width, evaluations, frames, seed, match):
    skeleton = default_skeleton()
    truth = read_ground_truth(folder)
    info = json.loads((folder / "ground_truth.json").read_text())
    rig = read_calibration(folder / info["calibration"]["file"])
    rig = CameraRig([c.scaled(width, width * 3 // 4) for c in rig])
    silhouettes = load_views({n: folder / n / "silhouette" for n in rig.names}, rig)[:frames]
    config = preset(name, skeleton, evaluations)
    detector = None
    if config.detector_driven:
        footage = FootageFrames([folder / n / "composite" for n in rig.names], rig)
        detector = MultiViewPartDetector(rig, SkinColourModel.load(model_path), footage)
    result = track(silhouettes, skeleton, rig, CapsuleRenderer(skeleton, rig), truth.poses[0], config,
                   estimate_lengths=True, seed=seed, detector=detector)
    joints = [skeleton.joint_index[j] for j in STANDARD_JOINTS]
    gt = truth.joint_positions[:frames]
    error = 1000 * np.linalg.norm(result.joint_positions[:, joints] - gt[:, joints], axis=-1).mean(axis=1)
    chains = [effector_chain(skeleton, p) for p in SKIN_PARTS]
    ends_gt = effector_positions(skeleton, gt, chains)
    ends = effector_positions(skeleton, result.joint_positions, chains)
    end_error = 1000 * np.linalg.norm(ends - ends_gt, axis=-1).mean(axis=1)
    row = {"filter": name, "sequence": folder.name, "error_mm": error.tolist(), "end_error_mm": end_error.tolist(),
           "seconds": result.seconds.tolist(), "evaluations": float(result.evaluations.mean())}
    if result.candidates is not None:
        hits = sum(candidate_hits(result.candidates[t], ends_gt[t], match) for t in range(frames))
        row |= {"candidates": int(np.isfinite(result.candidates[:, :, 0]).sum()), "true_candidates": int(hits), "parts": int(frames * len(SKIN_PARTS)),
                "fallback_frames": int(sum("plain HPF" in note for note in result.notes)),
                "ik_share": float(np.nanmean(result.ik_share)) if np.isfinite(result.ik_share).any() else None}
    return row


def table(rows, names):
    print(f"{'filter':12s} {'joints mm':>15s} {'effectors mm':>15s} {'s/frame':>8s} {'precision':>9s} "
          f"{'recall':>7s} {'fallback':>8s}")
    summary = {}
    for name in names:
        mine = [r for r in rows if r["filter"] == name]
        error = np.concatenate([r["error_mm"] for r in mine])
        ends = np.concatenate([r["end_error_mm"] for r in mine])
        seconds = np.concatenate([r["seconds"] for r in mine])
        line = f"{name:12s} {error.mean():6.1f} ± {error.std():5.1f}  {ends.mean():6.1f} ± {ends.std():5.1f} " \
               f"{seconds.mean():8.2f}"
        entry = {"mean_mm": float(error.mean()), "std_mm": float(error.std()), "effector_mean_mm": float(ends.mean()),
                 "effector_std_mm": float(ends.std()), "s_per_frame": float(seconds.mean()),
                 "per_sequence_mm": {r["sequence"]: float(np.mean(r["error_mm"])) for r in mine}}
        if "candidates" in mine[0]:
            found = sum(r["true_candidates"] for r in mine)
            precision = found / max(sum(r["candidates"] for r in mine), 1)
            recall = found / max(sum(r["parts"] for r in mine), 1)
            fallback = sum(r["fallback_frames"] for r in mine) / sum(len(r["error_mm"]) for r in mine)
            line += f" {precision:9.2f} {recall:7.2f} {fallback:8.2f}"
            entry |= {"precision": precision, "recall": recall, "fallback_frame_share": fallback}
        print(line)
        summary[name] = entry
    return summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_detection_out"))
    parser.add_argument("--frames", type=int, default=30, help="frames per action sequence")
    parser.add_argument("--actions", default=",".join(ACTIONS))
    parser.add_argument("--filters", default=",".join(FILTERS))
    parser.add_argument("--width", type=int, default=320, help="tracking width (4:3), default 320×240")
    parser.add_argument("--evaluations", type=int, default=3500)
    parser.add_argument("--speed", type=float, default=2.0, help="tempo of the actions (fast arms: 2)")
    parser.add_argument("--scale", type=float, default=1.05, help="subject size vs the tracker's default body")
    parser.add_argument("--match", type=float, default=0.1, help="metres for a candidate to hit a part")
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel processes")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    actions = [a.strip() for a in args.actions.split(",") if a.strip()]
    names = [n.strip() for n in args.filters.split(",") if n.strip()]
    start = time.perf_counter()
    for k, action in enumerate(actions):
        render(args.out / action, [(action, args.frames)], args.scale, args.seed + k, args.speed)
    model_path = args.out / "skin_colour.npz"
    if not model_path.exists():
        render(args.out / "training", list(TRAINING), args.scale, args.seed + 100, 1.0)
        train_from_synth(args.out / "training", every=4).save(model_path)
    # spawned, not forked: an OpenGL context made here (rendering the take) does not survive a fork
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_filter, name, args.out / action, model_path, args.width, args.evaluations,
                               args.frames, args.seed, args.match) for action in actions for name in names]
        rows = [f.result() for f in futures]
    print(f"{len(actions)} sequences × {args.frames} frames ({', '.join(actions)}, speed ×{args.speed}), 4 cameras at "
          f"{args.width}×{args.width * 3 // 4}, {args.evaluations} evaluations per frame, capsule model vs mesh "
          f"subject ×{args.scale} ({args.jobs} jobs)")
    summary = table(rows, names)
    if "HPF" in summary and "DD-HPF+" in summary:
        gain = 1 - summary["DD-HPF+"]["mean_mm"] / summary["HPF"]["mean_mm"]
        print(f"DD-HPF+ vs HPF: {100 * gain:.1f} % lower mean joint error (target ≥ 20 %)")
    (args.out / "results.json").write_text(json.dumps({"rows": rows, "summary": summary}, indent=2))
    print(f"wrote {args.out / 'results.json'} in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
