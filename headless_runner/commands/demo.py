"""``demo``: the whole pipeline on the embedded default body (addon.blender.demo)."""

from pathlib import Path

from headless_runner.arguments import OutputFolder
from headless_runner.cli import progress


def register(subparsers):
    from addon.tracking.presets import preset_names

    demo = subparsers.add_parser("demo", help="the whole pipeline on the embedded default body: synthesise a "
                                              "multi-action take, track it, recognise actions, segment behaviours; "
                                              "an annotated .blend and an HTML report")
    demo.add_argument("--out", type=OutputFolder, default=Path("demo_out"), help="output folder (default: demo_out)")
    demo.add_argument("--frames", type=int, default=150, help="frames of the synthetic take (default: 150, at least 60)")
    demo.add_argument("--cameras", type=int, default=4, help="cameras in the ring (default: 4)")
    demo.add_argument("--width", type=int, default=640, help="camera image width (default: 640)")
    demo.add_argument("--height", type=int, default=480, help="camera image height (default: 480)")
    demo.add_argument("--preset", choices=preset_names(), help="tracking filter (default: HPF+LocalOpt)")
    demo.add_argument("--evaluations", type=int,
                      help="likelihood evaluations per tracked frame (default: 800, under the thesis' 3500 "
                           "to keep the demo under 3 minutes)")
    demo.add_argument("--no-keypoints", action="store_true",
                      help="track silhouettes alone (default: fused with 2D keypoints, simulated from the take's "
                           "ground truth with MediaPipe's measured errors, since no detector sees the plain renders)")
    demo.add_argument("--no-previews", action="store_true", help="skip the Workbench preview renders")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(handler=run, command_parser=demo)


def run(args, parser):
    from addon.blender.demo import run_demo

    if args.frames < 1 or args.cameras < 1 or args.width < 16 or args.height < 16 \
            or (args.evaluations is not None and args.evaluations < 10):
        parser.error("--frames and --cameras must be at least 1, --width and --height at least 16, "
                     "--evaluations at least 10")
    tracking = {k: v for k, v in (("preset_name", args.preset), ("evaluations", args.evaluations)) if v is not None}
    summary = run_demo(args.out, frames=args.frames, n_cameras=args.cameras, width=args.width, height=args.height,
                       seed=args.seed, previews=not args.no_previews, keypoints=not args.no_keypoints,
                       progress=progress, **tracking)
    tracking, recognition = summary["tracking"], summary["recognition"]
    progress(f"tracking: mean joint error {tracking['mean_joint_error_mm']} mm against the ground truth, mean spread "
             f"{tracking['mean_spread_mm']} mm, {sum(tracking['flagged_frames'].values())} frames flagged for review")
    progress(f"recognition: {recognition['frame_accuracy']:.1%} of the frames labelled right "
             f"(class average {recognition['class_average_accuracy']:.1%}); "
             f"segmentation: {summary['segmentation']['behaviours']} behaviours (adjusted Rand index "
             f"{summary['segmentation']['adjusted_rand_index']} against the true actions)")
    progress(f"wrote {args.out / 'demo_summary.json'}")
    progress(f"done in {summary['seconds']} s: {summary['bones']} bones, {summary['vertices']} vertices, "
             f"{len(summary['cameras'])} cameras")
    return 0
