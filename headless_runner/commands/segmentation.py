"""``segment``: behaviours of a motion on Blender's timeline plus CSV/JSON (thesis chapter 5);
``learn-segmentation-metric``: the ITML metric from labelled ASF/AMC captures."""

import csv
import io
import json
import time
from pathlib import Path

from headless_runner.arguments import OutputFile, asf_of
from headless_runner.cli import progress


def register(subparsers):
    seg = subparsers.add_parser("segment", help="cluster a motion into behaviours: timeline markers, NLA strips, "
                                                "colour strips, CSV/JSON")
    seg.add_argument("motion", type=Path, help=".bvh, .amc (with --asf) or a .blend with an animated armature")
    seg.add_argument("--asf", type=Path, help="the ASF skeleton of an .amc motion")
    seg.add_argument("--armature", help="armature object of a .blend (default: the first animated one)")
    seg.add_argument("--metric", type=Path, help="learned metric (.npz from learn-segmentation-metric); "
                                                 "default: Euclidean")
    seg.add_argument("--primitives", type=int, default=21, help="Ward primitives K (default 21)")
    seg.add_argument("--window", type=int, default=15, help="HDP window in 30-Hz frames (default 15)")
    seg.add_argument("--seeds", type=int, default=3, help="HDP seeds per concentration pair (default 3)")
    seg.add_argument("--seed", type=int, default=0, help="the first HDP seed: seeds --seed … --seed + --seeds − 1 "
                                                         "(default 0)")
    seg.add_argument("--min-behaviour", type=float, default=2.0, metavar="SECONDS",
                     help="shortest behaviour kept; shorter runs join a neighbour (default 2)")
    seg.add_argument("--out", type=OutputFile, help="the .blend to write")
    seg.add_argument("--csv", type=OutputFile, help="write the behaviour intervals as CSV")
    seg.add_argument("--json", type=OutputFile, help="write intervals, per-frame labels and settings as JSON")
    seg.set_defaults(handler=_segment, command_parser=seg)

    learn = subparsers.add_parser("learn-segmentation-metric",
                                  help="learn the ITML pose metric from labelled ASF/AMC captures")
    learn.add_argument("amc", type=Path, nargs="+", help="labelled .amc captures")
    learn.add_argument("--asf", type=Path, required=True, help="their ASF skeleton")
    learn.add_argument("--labels", type=Path, required=True,
                       help="folder of per-capture label files <capture>.txt (integers at --label-fps)")
    learn.add_argument("--label-fps", type=float, default=10.0, help="rate of the label files (default 10)")
    learn.add_argument("--mirror", action="store_true", help="symmetry unbiasing with mirrored poses")
    learn.add_argument("--align", action="store_true", help="DTW temporal-alignment constraints")
    learn.add_argument("--triplets", type=int, default=3000, help="random triplets (default 3000)")
    learn.add_argument("--seed", type=int, default=0)
    learn.add_argument("--out", type=OutputFile, required=True, help="the metric file (.npz) to write")
    learn.set_defaults(handler=_learn, command_parser=learn)


def _window_message(window, fps, feature_fps):
    """Why ``--window`` is too short, in seconds and in the frames of the user's motion."""
    def frames(count):
        count = count * fps / feature_fps
        return f"{count:g} frame{'' if count == 1 else 's'}"
    return (f"--window counts {feature_fps:g}-Hz feature frames whatever the motion's frame rate: {window} is "
            f"{window / feature_fps:.3f} s, {frames(window)} of this {fps:g}-fps motion; give at least 2 "
            f"({2 / feature_fps:.3f} s, {frames(2)})")


def _segment(args, parser):
    from addon.blender import commands
    from addon.blender.segmentation import segment_armature
    from addon.body.fileio import write_text_atomic
    from addon.body.intervals import intervals_to_dicts
    from addon.segmentation.pipeline import LearnedMetric, SegmentationSettings, settings_dict

    asf = asf_of(args.motion, args.asf, parser)
    if not (args.out or args.csv or args.json):
        parser.error("give at least one of --out, --csv, --json")
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    if args.primitives < 2:
        parser.error(f"--primitives must be at least 2 (got {args.primitives})")
    if args.min_behaviour < 0:
        parser.error(f"--min-behaviour must be at least 0 s (got {args.min_behaviour:g})")
    start = time.perf_counter()
    metric = LearnedMetric.load(args.metric) if args.metric else None
    space = {"features": metric.space.kind, "feature_fps": metric.space.fps} if metric and metric.space else {}
    source = None
    if args.motion.suffix.lower() == ".blend":
        scene = commands.open_blend(args.motion)
        obj = commands.find_armature(args.armature, animated=True)
    else:
        scene = commands.reset_scene()
        progress(f"reading {args.motion}")
        obj, _, source = commands.import_motion(args.motion, skeleton_path=asf, with_mesh=False, scene=scene)
    feature_fps = space.get("feature_fps", SegmentationSettings.feature_fps)
    if args.window < 2:
        parser.error(_window_message(args.window, commands.scene_fps(scene), feature_fps))
    settings = SegmentationSettings(n_primitives=args.primitives, window=args.window,
                                    seeds=tuple(range(args.seed, args.seed + args.seeds)),
                                    min_behaviour_s=args.min_behaviour, **space)
    labels, intervals, result = segment_armature(
        obj, metric=metric, settings=settings, scene=scene, source=source,
        progress=lambda fraction, message: progress(f"{100 * fraction:3.0f} % {message}"))
    seconds = round(time.perf_counter() - start, 2)
    progress(f"{result.n_behaviours} behaviours in {len(intervals)} intervals over {len(labels)} frames "
             f"({'learned' if metric else 'Euclidean'} metric, {seconds} s)")
    if args.out:
        progress(f"wrote {commands.save_blend(args.out)}")
    if args.csv:
        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(["label", "start", "end", "confidence"])
        writer.writerows([iv.label, iv.start, iv.end, iv.confidence] for iv in intervals)
        write_text_atomic(args.csv, text.getvalue())
        progress(f"wrote {args.csv}")
    if args.json:
        document = {"motion": str(args.motion), "armature": obj.name, "metric": str(args.metric or "euclidean"),
                    "n_behaviours": result.n_behaviours, "intervals": intervals_to_dicts(intervals),
                    "frame_labels": labels.tolist(), "settings": settings_dict(settings),
                    "hdp_runs": result.runs, "seconds": seconds}
        write_text_atomic(args.json, json.dumps(document, indent=1))
        progress(f"wrote {args.json}")
    return 0


def _learn(args, parser):
    from addon.segmentation.datasets import load_labelled_amc
    from addon.segmentation.pipeline import learn_metric

    if args.triplets < 10:
        parser.error("--triplets must be at least 10")
    motions = []
    for amc in args.amc:
        progress(f"reading {amc}")
        motions.append(load_labelled_amc(args.asf, amc, args.labels / f"{amc.stem}.txt", args.label_fps))
    sequences = [m.features() for m in motions]
    mirrored = [m.features(mirror=True) for m in motions] if args.mirror else []
    progress(f"learning the metric from {sum(len(s.labels) for s in sequences)} frames"
             f"{' + mirrored' if args.mirror else ''}{' with alignment' if args.align else ''}")
    metric = learn_metric(sequences, mirrored, alignment=args.align, n_triplets=args.triplets,
                          random_state=args.seed)
    metric.save(args.out)
    progress(f"λ = {metric.slack:g} (cross-validated impurity {metric.validation}); wrote {args.out}")
    return 0
