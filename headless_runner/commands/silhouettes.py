"""``silhouettes``: calibrated footage → silhouette folders, the plates used, a contact sheet to check them.

The output folder is what ``track --silhouettes OUT --calibration OUT/calibration.toml`` reads:
``OUT/<camera>/silhouette/<frame>.png`` (0/255 masks), ``OUT/<camera>/background.png`` (the plate,
given or estimated), ``OUT/calibration.toml`` (the cameras the masks are seen through, after the
size policy and ``--width``), ``OUT/contact_sheet.png`` (every ``--sheet-every``-th frame × cameras,
silhouette over the image) and ``OUT/silhouettes.json`` (per camera: footage, sizes, plate, the
foreground ratio per frame, flags).
"""

from pathlib import Path

from headless_runner.arguments import OutputFolder, add_calibration_arguments
from headless_runner.cli import progress


def register(subparsers):
    from addon.tracking.footage import SIZE_POLICIES
    from addon.tracking.observations import METHODS

    parser = subparsers.add_parser(
        "silhouettes", help="footage (videos or image folders per camera) → silhouette folders and a contact sheet",
        description="Background subtraction of calibrated footage: one video (cam01.mp4) or image folder (cam01/) "
                    "per calibrated camera in --footage. Without --backgrounds, each camera's plate is estimated from "
                    "the clip: per pixel the mode of the frames where nothing moves there (someone standing truly "
                    "still stays in the plate). Frame sizes are checked against the calibration first; see --size-policy.")
    add_calibration_arguments(parser, "calibration file (any supported format)", required=True)
    parser.add_argument("--footage", type=Path, required=True, help="folder with one video or image folder per camera")
    parser.add_argument("--out", type=OutputFolder, required=True, help="output folder")
    parser.add_argument("--backgrounds", type=Path, help="folder of background plates <camera>.png (default: estimated)")
    parser.add_argument("--subtraction", choices=METHODS, default="auto",
                        help="gaussian: running Gaussian average with shadow suppression; mog2/knn: OpenCV's; "
                             "person: learned masks of one target person, no plate (MediaPipe Pose, the optional "
                             "extra articula[keypoints]; the person nearest where the cameras look; also writes "
                             "the person's 2D joints to keypoints.npz); auto (default): person where that extra is "
                             "installed, else gaussian")
    parser.add_argument("--width", type=int, help="silhouette width (cameras scaled alike; default: the footage's)")
    parser.add_argument("--start", type=int, default=0, help="first frame (default 0)")
    parser.add_argument("--frames", type=int, help="number of frames (default: all)")
    parser.add_argument("--size-policy", choices=SIZE_POLICIES, default="stop",
                        help="frames of another size than calibrated: stop (default), scale the cameras (same aspect), "
                             "or crop (centred crop/pad: the principal point moves)")
    parser.add_argument("--sheet-every", type=int, default=10, help="contact sheet: every N-th frame (default 10)")
    parser.set_defaults(handler=run, command_parser=parser)


def run(args, parser):
    from addon.body.calibration_io import read_calibration
    from addon.tracking.footage import prepare_silhouettes

    if args.start < 0 or (args.frames is not None and args.frames < 1) or args.sheet_every < 1:
        parser.error("--start must be ≥ 0, --frames and --sheet-every ≥ 1")
    if args.width is not None and args.width < 16:
        parser.error("--width must be at least 16 pixels")
    rig = read_calibration(args.calibration, units=args.calibration_units)
    summary = prepare_silhouettes(rig, args.footage, args.out, backgrounds=args.backgrounds, method=args.subtraction,
                                  width=args.width, start=args.start, count=args.frames,
                                  size_policy=args.size_policy, sheet_every=args.sheet_every,
                                  progress=lambda camera, done, total: progress(f"{camera}: {done}/{total} frames"))
    for name, camera in summary["cameras"].items():
        note = f"; FLAGGED: {camera['flag']}" if camera.get("flag") else ""
        if "target_found" in camera:
            note += f"; the target person found in {camera['target_found']:.0%} of the frames"
            if camera.get("filled_from_other_views"):
                note += f" (filled from the other views in {camera['filled_from_other_views']:.0%})"
        progress(f"{name}: foreground {camera['foreground_mean']:.1%} of the image on average "
                 f"({camera['foreground_min']:.1%}–{camera['foreground_max']:.1%}), plate {camera['plate']}{note}")
    progress(f"wrote {summary['frames']} frames × {len(summary['cameras'])} cameras to {args.out} "
             f"(contact sheet: {Path(summary['contact_sheet']).name})")
    return 0
