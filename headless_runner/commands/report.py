"""``report``: one self-contained HTML page (plots embedded) from a run's tracking, recognition and
segmentation outputs."""

from pathlib import Path

from headless_runner.arguments import OutputFile, add_calibration_arguments
from headless_runner.cli import progress


def register(subparsers):
    parser = subparsers.add_parser(
        "report", help="a self-contained HTML report (embedded PNG plots) of tracking, recognition, segmentation",
        description="Sections appear for the inputs given: --track (tracking error with --truth, per-joint "
                    "uncertainty, survival rates, flagged frames), --recognition/--evaluation (interval timeline, "
                    "confusion matrix), --segmentation (behaviour timeline); --truth adds the ground truth.  With "
                    "--track and --footage (and --calibration, or a synth --truth) the page opens with a contact "
                    "sheet of the tracked body over the footage; --videos adds an overlay video per camera.")
    parser.add_argument("--out", type=OutputFile, required=True, help="the HTML file to write")
    parser.add_argument("--track", type=Path, help="a folder written by track --out")
    parser.add_argument("--truth", type=Path, help="the synth folder of the take: joint errors, true action labels")
    parser.add_argument("--recognition", type=Path, help="intervals JSON written by recognize --out")
    parser.add_argument("--evaluation", type=Path, help="evaluation JSON {classes, confusion[, overall, class_average]}")
    parser.add_argument("--segmentation", type=Path, help="JSON written by segment --json")
    parser.add_argument("--footage", type=Path,
                        help="pictures to draw the track over: a synth or silhouettes folder, or one video or image "
                             "folder per camera")
    add_calibration_arguments(parser, "the cameras of --footage (default: the synth --truth's)")
    parser.add_argument("--every", type=int, default=10, help="contact sheet: every N-th frame (default %(default)s)")
    parser.add_argument("--renderer", choices=("capsule", "fast"), default="capsule",
                        help="the tracked body's silhouette: limb capsules or the body mesh (default %(default)s)")
    parser.add_argument("--videos", type=Path, help="write an overlay video per camera (<camera>.mp4) here")
    parser.add_argument("--title", default="Articula report", help="page title (default: %(default)s)")
    parser.set_defaults(handler=run, command_parser=parser)


def run(args, parser):
    from addon.reports.html import write_report

    if not (args.track or args.recognition or args.evaluation or args.segmentation):
        parser.error("give at least one of --track, --recognition, --evaluation, --segmentation")
    overlay = None
    if args.footage or args.videos:
        if not (args.track and args.footage and (args.calibration or args.truth)):
            parser.error("overlays need --track, --footage and the cameras: --calibration or a synth --truth")
        from addon.tracking.run import read_rig

        overlay = {"footage_dir": args.footage, "rig": read_rig(args.calibration, None if args.calibration
                                                                 else args.truth, units=args.calibration_units),
                   "renderer": args.renderer, "every": args.every, "videos_dir": args.videos}
    write_report(args.out, args.title, track=args.track, truth=args.truth, recognition=args.recognition,
                 evaluation=args.evaluation, segmentation=args.segmentation, overlay=overlay)
    progress(f"wrote {args.out}")
    return 0
