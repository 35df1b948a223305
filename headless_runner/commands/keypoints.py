"""``keypoints``: calibrated RGB footage → MediaPipe Pose 2D joints per frame and view, and a contact sheet.

The output is a keypoint file (:mod:`addon.tracking.keypoint_io`; ``track --keypoints FILE`` reads
it): pixels and confidences T×C×J of :data:`addon.tracking.keypoints.JOINTS`, in each view's own
frame pixels (``image_sizes`` are the frames' sizes). It is written once, after the last frame, to a
temporary file renamed into place, so a cancelled run leaves no partial file (nor touches an older
one). Beside it, ``<out stem>_sheet.png`` (or ``--sheet``): a few frames × the cameras with the
joints drawn over the images (left blue, right orange, centre green; a hollow dot is below the
triangulation's confidence threshold). Needs the optional extra (``articula[keypoints]``,
docs/keypoints.md); without it the command stops with the install line.
"""

import time
from pathlib import Path

from headless_runner.arguments import OutputFile, add_calibration_arguments
from headless_runner.cli import progress

SHEET_ROWS = 6  # frames on the contact sheet (spread evenly over the run)
TILE_HEIGHT = 320  # pixels of each image on the contact sheet
CROP_MARGIN = 1.3  # --crop-from: the square crop's side over the longer side of the person's mask box
BONES = (("lshoulder", "rshoulder"), ("lhip", "rhip"), ("lshoulder", "lhip"), ("rshoulder", "rhip"),
         ("lshoulder", "lelbow"), ("lelbow", "lwrist"), ("rshoulder", "relbow"), ("relbow", "rwrist"),
         ("lhip", "lknee"), ("lknee", "lankle"), ("rhip", "rknee"), ("rknee", "rankle"))


def register(subparsers):
    from addon.tracking.footage import SIZE_POLICIES

    parser = subparsers.add_parser(
        "keypoints", help="calibrated RGB footage → MediaPipe Pose 2D joints per view (a keypoint file) and a "
                          "contact sheet",
        description="Run MediaPipe Pose (model_complexity 1, one image at a time) on every frame of every calibrated "
                    "camera and write the 2D joints with their confidences as a keypoint file for track --keypoints. "
                    "Footage: --footage DIR with one video (cam01.mp4) or image folder (cam01/) per camera, or --rgb "
                    "with one folder or video per camera in the calibration's order (e.g. a synth take's "
                    "<camera>/composite folders). Needs pip install \"articula[keypoints]\" (docs/keypoints.md).")
    add_calibration_arguments(parser, "calibration file (any supported format)", required=True)
    sources = parser.add_mutually_exclusive_group(required=True)
    sources.add_argument("--footage", type=Path, help="folder with one video or image folder per camera")
    sources.add_argument("--rgb", type=Path, nargs="+", metavar="SOURCE",
                         help="one image folder or video per camera, in the calibration's camera order")
    parser.add_argument("--out", type=OutputFile, required=True, help="keypoint file to write (.npz)")
    parser.add_argument("--sheet", type=OutputFile, help="contact sheet PNG (default: <out stem>_sheet.png)")
    parser.add_argument("--start", type=int, default=0, help="first frame (default 0)")
    parser.add_argument("--frames", type=int, help="number of frames (default: all)")
    parser.add_argument("--crop-from", type=Path, metavar="SILHOUETTES",
                        help="silhouettes of the same frames (a silhouettes or synth output: <dir>/<camera>/silhouette "
                             "or <dir>/<camera>): each view is cropped to a square around the largest blob of its "
                             "mask before MediaPipe, whose person detector often misses a small or untextured body "
                             "in the full frame (docs/keypoints.md)")
    parser.add_argument("--each-view", action="store_true",
                        help="detect each view on its own (whoever is most prominent there) instead of keeping every "
                             "view on one target person through the calibration — the person nearest where the "
                             "cameras look, followed frame to frame (the default without --crop-from; "
                             "docs/footage.md §2b)")
    parser.add_argument("--size-policy", choices=SIZE_POLICIES, default="stop",
                        help="frames of another size than calibrated: stop (default), scale or crop, as track "
                             "--footage (the pixels are stored in the frames' own size either way)")
    parser.set_defaults(handler=run, command_parser=parser)


def _footage(args, rig):
    """``{camera: Footage}`` of ``--footage`` or ``--rgb``."""
    from addon.body.errors import InputError
    from addon.tracking.footage import Footage, match_footage

    if args.footage is not None:
        return {name: Footage.open(path) for name, path in match_footage(args.footage, rig.names).items()}
    if len(args.rgb) != len(rig):
        raise InputError(f"{len(args.rgb)} --rgb sources for the {len(rig)} cameras {', '.join(rig.names)}",
                         source="keypoints")
    return {name: Footage.open(path) for name, path in zip(rig.names, args.rgb)}


def run(args, parser):
    import numpy as np

    from addon.body.calibration_io import read_calibration
    from addon.tracking.footage import check_footage
    from addon.tracking.keypoint_io import save_keypoints
    from addon.tracking.keypoints import (
        JOINTS,
        MediaPipeKeypoints,
        fix_swaps,
        triangulate,
    )
    from addon.tracking.person_views import TargetPerson

    if args.start < 0 or (args.frames is not None and args.frames < 1):
        parser.error("--start must be ≥ 0 and --frames ≥ 1")
    rig = read_calibration(args.calibration, units=args.calibration_units)
    current = [None]  # the frame being detected: the detector reads frame 0 of this one-frame sequence
    detector = MediaPipeKeypoints(current)  # stops here, with the install line, when MediaPipe is absent
    footage = _footage(args, rig)
    rig, count = check_footage(footage, rig, args.start, args.frames, args.size_policy)
    target = None if args.each_view or args.crop_from else TargetPerson(rig)
    names = rig.names
    streams = [footage[name].frames(args.start, count) for name in names]
    masks = _mask_streams(args.crop_from, names, args.start, count) if args.crop_from else None
    sheet_frames = set(np.linspace(0, count - 1, min(SHEET_ROWS, count)).round().astype(int).tolist())
    pixels = np.zeros((count, len(rig), len(JOINTS), 2), np.float32)
    confidences = np.zeros((count, len(rig), len(JOINTS)), np.float32)
    tiles, started = {}, time.perf_counter()
    for t in range(count):
        images = [next(stream) for stream in streams]
        boxes = [None] * len(images) if masks is None else \
            [_crop_box(next(stream), image.shape[1], image.shape[0]) for stream, image in zip(masks, images)]
        if target is not None:
            found = target.frame(images)
            pixels[t], confidences[t] = found.pixels, found.confidences
        else:
            current[0] = [image if b is None else image[b[1]:b[3], b[0]:b[2]] for image, b in zip(images, boxes)]
            pixels[t], confidences[t] = detector[0]
        for c, box in enumerate(boxes):
            if box is not None and confidences[t, c].max() > 0:
                pixels[t, c] += np.array(box[:2], np.float32)  # crop pixels → frame pixels
        if t in sheet_frames:
            tiles[t] = [_tile(image, p, c) for image, p, c in zip(images, pixels[t], confidences[t])]
        if t == 0 or (t + 1) % 10 == 0 or t + 1 == count:
            seen = int((confidences[t].max(axis=1) > 0).sum())
            progress(f"frame {args.start + t}: {t + 1}/{count} frames, a person in {seen}/{len(rig)} views, "
                     f"{1000 * (time.perf_counter() - started) / (t + 1):.0f} ms/frame")
    elapsed = time.perf_counter() - started
    import mediapipe

    sizes = [(footage[name].width, footage[name].height) for name in names]
    path = save_keypoints(args.out, pixels, confidences, names, sizes, detector=f"mediapipe-pose "
                          f"{mediapipe.__version__} complexity 1" + ("" if target is None else ", one target person"))
    sheet = _write_sheet(args.sheet or args.out.with_name(args.out.stem + "_sheet.png"), tiles, names, args.start)
    found = (confidences.max(axis=2) > 0).mean(axis=0)
    progress("a person found in " + ", ".join(f"{n} {100 * f:.0f} %" for n, f in zip(names, found)) +
             f" of {count} frames; MediaPipe {1000 * elapsed / (count * len(rig)):.0f} ms per image")
    triangulated, swaps = [], 0
    for t in range(count):
        fixed, weights, swapped = fix_swaps(pixels[t], confidences[t], rig, source=f"frame {args.start + t}")
        points = triangulate(fixed, weights, rig, source=f"frame {args.start + t}")[0]
        triangulated.append(np.isfinite(points).all(axis=1).sum())
        swaps += len(swapped)
    progress(f"joints seen by ≥ 2 agreeing views: {np.mean(triangulated):.1f} of {len(JOINTS)} per frame "
             f"(min {min(triangulated)}); left/right limb swaps undone: {swaps}")
    progress(f"wrote {path} ({count} frames × {len(rig)} cameras) and the contact sheet {sheet}")
    return 0


def _mask_streams(root, names, start, count):
    """Per camera, the masks (H×W bool) of frames ``start`` … of the silhouettes under ``root``."""
    from addon.tracking.footage import Footage
    from addon.tracking.observations import camera_silhouettes

    def masks(footage):
        for frame in footage.frames(start, count):
            yield frame.max(axis=2) > 127

    return [masks(Footage.open(camera_silhouettes(root, name))) for name in names]


def _crop_box(mask, width, height, margin=CROP_MARGIN):
    """``(x0, y0, x1, y1)``, frame pixels: a square ``margin`` times the longer side of the box of the
    mask's largest blob, centred on it and clipped to the frame (``width``×``height``); None when the
    mask is empty."""
    import cv2
    import numpy as np

    count, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if count < 2:
        return None
    x, y, w, h = stats[1 + np.argmax(stats[1:, cv2.CC_STAT_AREA]), :4]
    sx, sy = width / mask.shape[1], height / mask.shape[0]
    cx, cy, half = (x + w / 2) * sx, (y + h / 2) * sy, margin * max(w * sx, h * sy) / 2
    x0, y0 = max(int(cx - half), 0), max(int(cy - half), 0)
    return x0, y0, max(min(int(np.ceil(cx + half)), width), x0 + 1), max(min(int(np.ceil(cy + half)), height), y0 + 1)


def _tile(image, pixels, confidences):
    """The image scaled to :data:`TILE_HEIGHT` with the joints and bones drawn (BGR, for the sheet)."""
    import cv2
    import numpy as np

    from addon.tracking.keypoints import JOINT_INDEX, JOINTS, MIN_CONFIDENCE

    scale = TILE_HEIGHT / image.shape[0]
    tile = cv2.cvtColor(cv2.resize(image, (round(image.shape[1] * scale), TILE_HEIGHT), interpolation=cv2.INTER_AREA),
                        cv2.COLOR_RGB2BGR)
    points = (np.asarray(pixels, float) + 0.5) * scale - 0.5
    colours = {"l": (255, 128, 0), "r": (0, 128, 255), "h": (0, 200, 0)}  # BGR: left blue, right orange, head green
    for a, b in BONES:
        i, j = JOINT_INDEX[a], JOINT_INDEX[b]
        if min(confidences[i], confidences[j]) > MIN_CONFIDENCE:
            colour = colours[a[0]] if a[0] == b[0] else (200, 200, 200)
            cv2.line(tile, tuple(np.round(points[i]).astype(int)), tuple(np.round(points[j]).astype(int)), colour, 1,
                     cv2.LINE_AA)
    for j, name in enumerate(JOINTS):
        if confidences[j] > 0:
            centre = tuple(np.round(points[j]).astype(int))
            filled = -1 if confidences[j] > MIN_CONFIDENCE else 1
            cv2.circle(tile, centre, 3, colours[name[0]], filled, cv2.LINE_AA)
    return tile


def _write_sheet(path, tiles, names, start):
    """The contact sheet (frames × cameras, labelled) written atomically as a PNG; returns its path."""
    import cv2
    import numpy as np

    from addon.body.fileio import atomic_path

    widths = [max(row[c].shape[1] for row in tiles.values()) for c in range(len(names))]
    rows = []
    for t, row in sorted(tiles.items()):
        cells = []
        for c, tile in enumerate(row):
            cell = np.zeros((TILE_HEIGHT, widths[c], 3), np.uint8)
            cell[:, :tile.shape[1]] = tile
            cv2.putText(cell, f"{names[c]} frame {start + t}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255),
                        1, cv2.LINE_AA)
            cells.append(cell)
        rows.append(np.hstack(cells))
    ok, data = cv2.imencode(".png", np.vstack(rows))
    if not ok:
        raise OSError(f"cannot encode the contact sheet {path}")
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data.tobytes())
    return path
