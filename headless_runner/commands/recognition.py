"""Runner commands ``train-actions`` and ``recognize`` (thesis ch. 4 action recognition).

``train-actions`` reads labelled motions (motion files, silhouette folders or mask videos, or
generic feature archives, each with a label file; or the mocap6 MAT file), cuts the labelled
segments and trains one recogniser into a safe model file;
``recognize`` labels an unsegmented motion with intervals (JSON), and — with ``--blend`` —
imports it on an armature with the intervals as timeline markers and NLA strips.
"""

import argparse
import json
import time
from pathlib import Path

from headless_runner.arguments import OutputFile

INPUTS = """inputs:
  .bvh, .amc (with --asf)   motion capture, retargeted onto the body model; features from --features
  .npz with 'poses'         an Articula pose archive (import-motion --poses, track's track.npz)
  .npz with 'features'      any T×Ξ time series: 'features' (T×Ξ floats), optional 'names' (Ξ strings)
                            and 'fps' (default 30)
  a folder of mask images   single-view silhouettes (foreground > 127, name order = frame order), or a
  or a mask video           mask video (.mp4/.avi/.mov/.mkv/.webm): the 11 shape features of thesis
                            §4.6.2 (quadrant widths and heights around the centroid, width, height,
                            medial height) and where the silhouette reaches (extremities, per height
                            and sideways band; each upper quadrant's farthest sideways point);
                            --fps gives their frame rate (default 25)
"""
TRAIN_HELP = INPUTS + """
label files (--labels, one per input, frames counted from 0 at the input's own rate):
  .json   [{"label": "walk", "start": 0, "end": 40}, ...]   end exclusive; frames outside every
          interval are unlabelled; a synth take's ground_truth.json (its "segments") also works
  other   plain text, one label per frame, whitespace-separated (as many as the input has frames)
Every run of one label is one training example; unlabelled frames are skipped.
"""
RECOGNIZE_HELP = INPUTS + """
The input must give the model's channels (a silhouette model needs silhouettes, a pose model poses).
"""


def register(subparsers):
    from addon.recognition.features import KINDS
    from addon.recognition.methods import METHODS

    train = subparsers.add_parser(
        "train-actions", help="labelled motions → an action recogniser model (.npz)", description=TRAIN_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    train.add_argument("motions", type=Path, nargs="+",
                       help="inputs, each with a --labels file: .bvh/.amc/.npz motions, silhouette folders (mask "
                            "images) or mask videos, feature .npz archives; or one mocap6-style .mat")
    train.add_argument("--labels", type=Path, nargs="*", default=[],
                       help="per input, in order: a JSON interval list [{label,start,end}], a synth "
                            "ground_truth.json, or a text file of frame labels (see below)")
    train.add_argument("--asf", type=Path, help="the ASF skeleton of .amc motions")
    train.add_argument("--fps", type=float, help="frame rate of .amc motions (default 120) and of silhouette "
                                                 "folders and videos (default 25)")
    train.add_argument("--method", choices=METHODS, default="forest")
    train.add_argument("--features", default="angles,tilt,height", help=f"comma list of {', '.join(KINDS)}")
    train.add_argument("--joints", help="comma list of joints (default: all)")
    train.add_argument("--m", type=int, help="embedding dimension (default: minimum common, §4.4.2)")
    train.add_argument("--max-delay", type=int, default=10, help="largest embedding delay tried (frames)")
    train.add_argument("--trees", type=int, default=10)
    train.add_argument("--depth", type=int, default=10)
    train.add_argument("--patch", type=int, default=15, help="forest patch length L (frames)")
    train.add_argument("--words", type=int, default=16, help="BoDV words per variable")
    train.add_argument("--delta", type=int, default=10, help="trajectory-matching look-ahead δ")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", type=OutputFile, required=True, help="the model file to write (.npz)")
    train.set_defaults(handler=_train, command_parser=train)

    rec = subparsers.add_parser("recognize", help="label an unsegmented motion with a trained recogniser",
                                description=RECOGNIZE_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    rec.add_argument("model", type=Path)
    rec.add_argument("motion", type=Path, help=".bvh/.amc/.npz motion, silhouette folder or mask video, or "
                                               "feature .npz (the kind the model was trained on)")
    rec.add_argument("--asf", type=Path, help="the ASF skeleton of an .amc motion")
    rec.add_argument("--fps", type=float, help="frame rate of an .amc motion (default 120) or of a silhouette "
                                               "folder or video (default 25)")
    rec.add_argument("--min-seconds", type=float, default=0.5, help="shortest interval kept (default 0.5 s)")
    rec.add_argument("--out", type=OutputFile, required=True, help="intervals as JSON")
    rec.add_argument("--frames", type=OutputFile, help="also write per-frame class probabilities (.csv)")
    rec.add_argument("--blend", type=OutputFile, help="also write a .blend: armature + markers + NLA strips (bpy)")
    rec.set_defaults(handler=_recognize, command_parser=rec)


def _spec(args, parser):
    from addon.body.errors import InputError
    from addon.recognition.features import FeatureSpec

    try:
        return FeatureSpec(tuple(k.strip() for k in args.features.split(",") if k.strip()),
                           None if not args.joints else tuple(j.strip() for j in args.joints.split(",")))
    except InputError as error:
        parser.error(str(error))


def _train(args, parser):
    import numpy as np

    from addon.recognition import pipeline
    from addon.recognition.datasets import load_mocap6, mocap6_segments
    from addon.recognition.models import save_recogniser
    from headless_runner.cli import progress

    spec = _spec(args, parser)
    if len(args.motions) == 1 and args.motions[0].suffix.lower() == ".mat":
        segments, labels, _ = mocap6_segments(args.motions[0])
        names = load_mocap6(args.motions[0])["channels"]
        groups, fps, spec, sources = [1] * len(names), 10.0, None, None
        progress(f"read {len(segments)} labelled segments of {len(set(labels))} actions from {args.motions[0]}")
    else:
        if len(args.labels) != len(args.motions):
            parser.error(f"give one --labels file per motion ({len(args.motions)} motions, {len(args.labels)} labels)")
        takes, names, groups, fps = [], None, None, None
        silhouettes = [pipeline.is_silhouette_input(motion) for motion in args.motions]
        if any(silhouettes) and not all(silhouettes):
            parser.error("give either silhouette folders/videos or motions, not both")
        if all(silhouettes):
            spec = None
        for motion, label_path in zip(args.motions, args.labels):
            progress(f"reading {motion}")
            values, take_names, take_groups, take_fps = pipeline.motion_features(motion, args.asf, spec, args.fps)
            if names is None:
                names, groups, fps = take_names, take_groups, take_fps
            elif take_names != names:
                parser.error(f"{motion} has other feature channels than {args.motions[0]}")
            else:
                values = pipeline.resample(values, take_fps, fps)
            takes.append((values, pipeline.read_frame_labels(label_path, len(values))))
        segments, labels, sources = pipeline.training_segments(takes, names=[str(m) for m in args.motions])
        progress(f"{len(segments)} labelled segments of {len(set(labels))} actions, {len(names)} channels at {fps:g} fps")
    start = time.perf_counter()
    progress(f"training {args.method}")
    classifier, settings = pipeline.train(segments, labels, names, groups, args.method, spec, fps, m=args.m,
                                          max_delay=args.max_delay, trees=args.trees, depth=args.depth,
                                          patch_length=args.patch, words=args.words, delta=args.delta,
                                          seed=args.seed, sources=sources)
    seconds = time.perf_counter() - start
    dropped = sorted(set(names) - set(settings["names"]))
    if dropped:
        progress(f"dropped constant channels: {', '.join(dropped)}")
    save_recogniser(args.out, classifier, settings)
    embedder = getattr(classifier, "embedder_", None)
    detail = f", m={embedder.m_}, delays {np.unique(embedder.delays_).tolist()}" if embedder is not None else ""
    progress(f"wrote {args.out}: {len(classifier.classes_)} actions ({', '.join(map(str, classifier.classes_))})"
             f"{detail}; trained in {seconds:.1f} s")
    return 0


def _recognize(args, parser):
    import numpy as np

    from addon.body.fileio import write_text_atomic
    from addon.body.intervals import intervals_to_dicts
    from addon.recognition import pipeline
    from addon.recognition.features import FeatureSpec
    from addon.recognition.models import load_recogniser
    from addon.recognition.timeline import recognise
    from headless_runner.cli import progress

    if args.blend and pipeline.is_silhouette_input(args.motion):
        parser.error("--blend shows a motion on an armature; silhouettes have none")
    classifier, settings = load_recogniser(args.model)
    spec = FeatureSpec.from_dict(settings["spec"]) if settings.get("spec") else FeatureSpec()
    progress(f"reading {args.motion}")
    values, names, _, fps = pipeline.motion_features(args.motion, args.asf, spec, args.fps)
    values = pipeline.resample(pipeline.select(values, names, settings, str(args.motion)), fps, settings["fps"])
    intervals, proba = recognise(classifier, values, window=settings.get("window"),
                                 min_frames=args.min_seconds * settings["fps"])
    scale = fps / settings["fps"]  # back to the motion's own frames
    intervals = _rescaled(intervals, scale, int(round(len(values) * scale)))
    write_text_atomic(args.out, json.dumps({"intervals": intervals_to_dicts(intervals), "fps": fps,
                                            "classes": [str(c) for c in classifier.classes_]}, indent=2))
    for iv in intervals:
        progress(f"{iv.start:6d}–{iv.end:6d}  {iv.label}  ({iv.confidence:.2f})")
    progress(f"wrote {args.out}: {len(intervals)} intervals")
    if args.frames:
        header = "frame," + ",".join(str(c) for c in classifier.classes_)
        rows = np.column_stack([np.arange(len(proba)), proba])
        write_text_atomic(args.frames, header + "\n" + "\n".join(
            ",".join([str(int(r[0]))] + [f"{v:.4f}" for v in r[1:]]) for r in rows) + "\n")
        progress(f"wrote {args.frames}")
    if args.blend:
        from addon.blender.recognition import import_and_label

        blend = import_and_label(args.motion, intervals, args.blend, skeleton_path=args.asf, fps=args.fps)
        progress(f"wrote {blend} with {len(intervals)} markers and NLA strips")
    return 0


def _rescaled(intervals, scale, length):
    from addon.body.intervals import Interval

    out = []
    for iv in intervals:
        start, end = int(round(iv.start * scale)), min(length, int(round(iv.end * scale)))
        if end > start:
            out.append(Interval(iv.label, start, end, iv.confidence))
    return out
