"""Footage preparation speed: decode, resize to the tracking size, background subtraction (running
Gaussian with shadow suppression), clean-up — frames/s per camera, wall clock and processor time.

On ../shared/data/real_multiperson/videos (4 × 1088×1920 H.264 at 60 fps) when present, else on a
generated 1088×1920 MJPG clip. The plate is estimated first (its time is printed apart: it reads
``--samples`` frames once per camera).

Run: .venv/bin/python benchmarks/bench_footage.py [--widths 1088 544 272] [--frames 100]
"""

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from addon.body.cameras import Camera, CameraRig
from addon.tracking.footage import Footage, estimate_plate, footage_silhouettes

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "real_multiperson" / "videos"


def generated_clip(folder, frames):
    """A 1088×1920 MJPG clip: a textured wall and a walking block."""
    rng = np.random.default_rng(0)
    wall = cv2.GaussianBlur(rng.uniform(0, 255, (1920, 1088, 3)).astype(np.float32), (0, 0), 6)
    wall = cv2.normalize(wall, None, 40, 220, cv2.NORM_MINMAX).astype(np.uint8)
    path = folder / "cam01.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (1088, 1920))
    for t in range(frames):
        frame = wall.copy()
        frame[500:1500, 100 + 8 * t:400 + 8 * t] = (40, 60, 200)
        writer.write(frame)
    writer.release()
    return [path]


def camera(name, width, height):
    K = np.array([[1000.0 * width / 1088, 0, width / 2], [0, 1000.0 * width / 1088, height / 2], [0, 0, 1]])
    return Camera(name, width, height, K, np.zeros(5), np.eye(3), np.zeros(3))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--widths", type=int, nargs="+", default=[1088, 544, 272])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--samples", type=int, default=31, help="frames of the estimated plate")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        videos = sorted(SHARED.glob("*.mp4")) or generated_clip(Path(tmp), args.frames)
        print(f"footage: {', '.join(v.name for v in videos)} ({'real' if SHARED.is_dir() else 'generated'})")
        for path in videos:
            footage = Footage.open(path)
            count = min(args.frames, footage.frame_count)
            started = time.perf_counter(), time.process_time()
            plate = estimate_plate(footage, 0, count, args.samples)
            plate_wall, plate_cpu = time.perf_counter() - started[0], time.process_time() - started[1]
            line = [f"{path.stem} {footage.width}×{footage.height}: plate {plate_wall:.2f} s ({plate_cpu:.2f} CPU-s)"]
            for width in args.widths:
                height = round(footage.height * width / footage.width)
                rig = CameraRig([camera(path.stem, width, height)])
                started = time.perf_counter(), time.process_time()
                footage_silhouettes({path.stem: footage}, rig, {path.stem: plate}, count=count)
                wall, cpu = time.perf_counter() - started[0], time.process_time() - started[1]
                line.append(f"at {width}×{height}: {count / wall:.0f} frames/s ({count / cpu:.0f} per CPU-s)")
            print("; ".join(line), flush=True)


if __name__ == "__main__":
    main()
