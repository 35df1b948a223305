"""Real footage end to end (../shared/data/real_multiperson: 4 portrait videos, Qualisys calibration, two
people): ``track --footage`` with no first pose, then the figures of issue 16's acceptance that can be
computed without ground truth — the model's silhouette IoU per view against the subtracted
silhouettes, the share of frames at IoU ≥ 0.6, the share of the model's pixels on foreground, the
lowest joint — and the report with the model-over-footage contact sheet to look at.

Run: .venv/bin/python benchmarks/bench_real_footage.py --out /tmp/bench_real [--frames 100] [--width 272]
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from addon.body.calibration_io import read_calibration
from addon.body.skeleton import default_skeleton
from addon.tracking.observations import footage_views
from addon.tracking.render import CapsuleRenderer

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real_multiperson"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_out/real_footage"))
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--width", type=int, default=272)
    parser.add_argument("--preset", default="HPF")
    parser.add_argument("--evaluations", type=int, default=1000)
    args = parser.parse_args()
    if not DATA.is_dir():
        sys.exit(f"{DATA} is absent")
    calibration, videos = DATA / "calibration" / "Calib.qca.txt", DATA / "videos"
    track = args.out / "track"
    runner = [sys.executable, "-m", "headless_runner"]
    subprocess.run([*runner, "track", "--calibration", str(calibration), "--footage", str(videos), "--width",
                    str(args.width), "--frames", str(args.frames), "--preset", args.preset, "--evaluations",
                    str(args.evaluations), "--no-blend", "--out", str(track)], check=True)
    subprocess.run([*runner, "report", "--out", str(args.out / "report.html"), "--track", str(track), "--footage",
                    str(videos), "--calibration", str(calibration), "--every", "10"], check=True)
    silhouettes, rig, _ = footage_views(videos, read_calibration(calibration), count=args.frames, width=args.width)
    skeleton = default_skeleton()
    with np.load(track / "track.npz") as result:
        poses, lengths, joints = result["poses"], result["bone_lengths"], result["joint_positions"]
    model = np.asarray(CapsuleRenderer(skeleton, rig)(poses, lengths[-1] if lengths.ndim > 1 else lengths),
                       dtype=bool)[:, :, :silhouettes.shape[2], :silhouettes.shape[3]]
    flat = (len(poses), len(rig), -1)
    inter = (model & silhouettes).reshape(flat).sum(-1)
    iou = inter / np.maximum((model | silhouettes).reshape(flat).sum(-1), 1)
    on_foreground = inter / np.maximum(model.reshape(flat).sum(-1), 1)
    first = json.loads((track / "first_pose.json").read_text())
    print(f"first pose: person {first['component']} of {first['people_found']} at "
          f"({first['centre_m'][0]:.2f}, {first['centre_m'][1]:.2f}) m, {first['height_m']:.2f} m tall")
    for c, camera in enumerate(rig):
        print(f"{camera.name}: IoU {iou[:, c].mean():.2f} (frames ≥ 0.6: {np.mean(iou[:, c] >= 0.6):.0%}), "
              f"model pixels on foreground {on_foreground[:, c].mean():.0%}")
    print(f"lowest joint {joints[..., 2].min() * 100:.1f} cm; frames with a joint below z = 0: "
          f"{int((joints[..., 2].min(-1) < 0).sum())}; report: {args.out / 'report.html'}")


if __name__ == "__main__":
    main()
