"""Recovery when lost (addon/tracking/recovery.py) on synthetic walks (4 cameras; by default real-like
takes, as bench_first_pose.py makes them: lens distortion, a second body walking past, silhouettes
subtracted against an estimated plate, lighting drift, sensor noise, one camera off its size, the
tracked person followed and the other masked out; ``--clean``: the plain synth take): one limb cut out of
every view for 10 frames (the pixels its capsules, 1.6 × as thick, cover at the true pose), tracked
with and without recovery (HPF, the floor at z = 0 unless --no-floor, the true first pose and lengths) — MPJPE (mm)
before, during and after the loss, frames after the loss until the error is under the clean
run's mean over the same frames, the frames judged lost and re-initialised; the clean take too.
``--keypoints simulated``: every run fuses 2D keypoints simulated from the truth with MediaPipe's
measured errors (as bench_first_pose.py), and the cut limb's keypoints are missed (confidence 0)
in every view through the loss too, so that neither cue sees it; printed per take, each frame's
silhouette weights (the mean over the views) from the views' agreement with the keypoints
(``likelihood.keypoint_view_weights``, docs/keypoints.md §8).

Run: .venv/bin/python benchmarks/bench_recovery.py [--limb lleg] [--seeds 3 4] [--evaluations 1000] [--no-floor] [--clean]
[--keypoints simulated]
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
from bench_first_pose import make_take, print_agreement

from addon.body.skeleton import default_skeleton
from addon.tracking.hull import follow_person
from addon.tracking.keypoint_io import KeypointFrames
from addon.tracking.keypoints import JOINT_INDEX, simulate_keypoints, skeleton_keypoints
from addon.tracking.likelihood import KEYPOINT_WEIGHT
from addon.tracking.presets import preset
from addon.tracking.recovery import Recovery
from addon.tracking.render import DEFAULT_CAPSULES, CapsuleRenderer
from addon.tracking.track import track

LIMBS = {"lleg": ("lhip", "lknee", "lankle", "ltoe"), "rarm": ("rshoulder", "relbow", "rwrist", "rhand")}
START, LENGTH, FRAMES = 10, 10, 30


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limb", choices=LIMBS, default="lleg")
    parser.add_argument("--seeds", type=int, nargs="+", default=[3])
    parser.add_argument("--evaluations", type=int, default=1000)
    parser.add_argument("--no-floor", action="store_true", help="no floor term in the likelihood (track --floor none)")
    parser.add_argument("--clean", action="store_true", help="the plain synth take instead of a real-like one")
    parser.add_argument("--keypoints", choices=("none", "simulated"), default="none",
                        help="simulated: fuse keypoints simulated from the truth (the cut limb's missed in the loss)")
    args = parser.parse_args()
    skeleton = default_skeleton()
    loss = np.arange(START, START + LENGTH)
    for seed in args.seeds:
        with tempfile.TemporaryDirectory() as tmp:
            rig, truth, views = make_take(Path(tmp) / "take", "walk", FRAMES, 320, seed - 5, args.clean)
        views, joints = np.array(views[:FRAMES]), truth.joint_positions[:FRAMES]
        if not args.clean:
            views, _ = follow_person(views, rig, joints[0, 0, :2])
        limb = LIMBS[args.limb]
        eraser = CapsuleRenderer(skeleton, rig, tuple((a, b, 1.6 * r) for a, b, r in DEFAULT_CAPSULES
                                                      if a in limb and b in limb))
        cut = views.copy()
        cut[loss] &= ~eraser.draw_joints(joints[loss])
        config = preset("HPF", skeleton, evaluations=args.evaluations)
        cues = {"clean": {}, f"{args.limb} cut": {}}
        if args.keypoints == "simulated":
            simulated = simulate_keypoints(skeleton_keypoints(skeleton, joints), rig, seed=seed)
            hidden = simulated.confidences.copy()
            hidden[START:START + LENGTH, :, [k for name, k in JOINT_INDEX.items() if name in limb]] = 0.0
            cues = {"clean": {"keypoints": KeypointFrames(simulated.pixels, simulated.confidences, "simulated")},
                    f"{args.limb} cut": {"keypoints": KeypointFrames(simulated.pixels, hidden, "simulated")}}
            for fused in cues.values():
                fused["keypoint_weight"] = KEYPOINT_WEIGHT
        clean_after = None
        for take, silhouettes in (("clean", views), (f"{args.limb} cut", cut)):
            if "keypoints" in cues[take]:
                print_agreement(take, silhouettes, cues[take]["keypoints"], rig)
            for recovery in (None, Recovery()):
                result = track(silhouettes, skeleton, rig, CapsuleRenderer(skeleton, rig), truth.poses[0], config,
                               bone_lengths=truth.bone_lengths, seed=1, recovery=recovery,
                               likelihood_options=None if args.no_floor else {"floor": 0.0}, **cues[take])
                error = 1000 * np.linalg.norm(result.joint_positions - joints, axis=-1).mean(axis=1)
                after = error[loss[-1] + 1:]
                if clean_after is None:
                    clean_after = float(after.mean())
                back = np.flatnonzero(after <= clean_after)
                line = (f"seed {seed} {take:>9} recovery {'on ' if recovery else 'off'}: MPJPE before "
                        f"{error[:START].mean():5.0f}, during {error[loss].mean():5.0f}, after {after.mean():5.0f} "
                        f"(last 5: {error[-5:].mean():4.0f}) mm; under {clean_after:.0f} mm "
                        f"{back[0] if len(back) else 'never'} frames after the loss")
                if recovery:
                    line += (f"; lost {np.flatnonzero(result.lost).tolist()}, re-initialisation tried "
                             f"{np.flatnonzero(result.attempted).tolist()}, kept {np.flatnonzero(result.recovered).tolist()}")
                print(line + "\n  per frame: " + " ".join(f"{e:.0f}" for e in error), flush=True)


if __name__ == "__main__":
    main()
