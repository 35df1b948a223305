"""``track-depth`` and ``synth-depth``: upper-body tracking with one range sensor (thesis App. B).

``track-depth`` reads a calibration with exactly one camera and a folder of depth images —
16-bit PNGs in millimetres (0 = no reading) or ``.npy`` arrays in millimetres or metres (units
detected from the median reading, or ``--units``) — and writes what ``track`` writes:
joints.csv/json (mm), spread.csv, summary.json, track.npz, track.blend (the pose baked on an
armature, unless ``--no-blend``), plus depth.json (initialisation, detections, IK shares,
anthropometry, empty frames).  ``synth-depth`` renders a procedural upper-body sequence seen by
one depth camera, with sensor noise, in the layout ``track-depth --synth`` reads.
"""

import json
import time
import warnings
from pathlib import Path

from headless_runner.arguments import OutputFolder, add_take_arguments
from headless_runner.cli import progress


def register(subparsers):
    from addon.body.procedural import ACTIONS, UPPER_BODY_ACTIONS
    from addon.tracking.synth import UPPER_BODY_SEGMENTS
    from addon.tracking.presets import UPPER_BODY_PARTICLES as PARTICLES

    track = subparsers.add_parser(
        "track-depth", help="track the upper body in depth images from one range sensor (App. B)",
        description="Inputs: a synth-depth folder (--synth), or --calibration (one camera) and --depth (a folder "
                    "of 16-bit PNGs in mm or .npy in mm/m).  The subject is the readings nearer than the "
                    "--background plate (or than --max-depth).  Without --init-pose the pose and the arm and "
                    "shoulder sizes are initialised online while the subject faces the sensor (B.3).  Writes "
                    "joints.csv/json, spread.csv, summary.json, track.npz, depth.json and track.blend to --out.")
    add_take_arguments(track, "synth-depth", cameras="one camera, any supported format",
                       first_pose="first pose (default: online initialisation)", out="output folder")
    track.add_argument("--depth", type=Path, help="folder of depth images (.png 16-bit mm, .npy)")
    track.add_argument("--units", choices=("auto", "mm", "m"), default="auto",
                       help="units of .npy depth (default: detected from the median reading)")
    track.add_argument("--background", type=Path, help="depth image of the scene without the subject")
    track.add_argument("--max-depth", type=float, help="readings farther than this (metres) are background")
    track.add_argument("--particles", default=",".join(map(str, PARTICLES)),
                       help="particles of the torso, right-arm and left-arm layers (default %(default)s)")
    track.add_argument("--no-detector", action="store_true", help="no geodesic hand detections (plain HPF layers)")
    track.add_argument("--no-lengths", action="store_true", help="skip the anthropometric initialisation")
    track.add_argument("--truncation", type=float, default=0.1, help="depth residual cap τ in metres (default 0.1)")
    track.set_defaults(handler=run_track, command_parser=track)

    synth = subparsers.add_parser(
        "synth-depth", help="synthetic upper-body depth sequence from one range sensor, with sensor noise",
        description="Render procedural actions through one depth camera in front of the subject (a room behind "
                    "it) and write depth/NNNNNN.png (16-bit mm), mask/, background_depth.png, calibration.yml "
                    "and the ground truth (layout: addon/tracking/synth.py).")
    synth.add_argument("--out", type=OutputFolder, required=True, help="output folder")
    synth.add_argument("--actions", default=",".join(f"{a}:{n}" for a, n in UPPER_BODY_SEGMENTS),
                       help=f"comma-separated ACTION:FRAMES of {', '.join([*ACTIONS, *UPPER_BODY_ACTIONS])} "
                            "(default: %(default)s)")
    synth.add_argument("--fps", type=float, default=30.0)
    synth.add_argument("--scale", type=float, default=1.0, help="subject size relative to 1.75 m (default 1)")
    synth.add_argument("--width", type=int, default=160, help="depth image width (default 160)")
    synth.add_argument("--height", type=int, default=120, help="depth image height (default 120)")
    synth.add_argument("--distance", type=float, default=1.9, help="sensor distance in metres (default 1.9)")
    synth.add_argument("--sigma-mm", type=float, default=1.5, help="depth noise σ at 1 m, grows with z² (mm)")
    synth.add_argument("--dropout", type=float, default=0.02, help="probability of a missing pixel")
    synth.add_argument("--edge-dropout", type=float, default=0.5, help="probability of a missing pixel at a depth step")
    synth.add_argument("--holes", type=float, default=0.5, help="mean missing blobs per frame")
    synth.add_argument("--empty-frames", type=float, default=0.0, help="probability of a frame without readings")
    synth.add_argument("--no-room", action="store_true", help="no wall and floor behind the subject")
    synth.add_argument("--seed", type=int, default=0)
    synth.set_defaults(handler=run_synth, command_parser=synth)


def _particles(text, parser):
    try:
        counts = tuple(int(v) for v in text.split(","))
    except ValueError:
        counts = ()
    if len(counts) != 3 or min(counts) < 1:
        parser.error(f"--particles: expected three positive counts TORSO,RIGHT,LEFT, got {text!r}")
    return counts


def run_track(args, parser):
    import numpy as np

    from addon.body.calibration_io import read_calibration
    from addon.body.errors import InputError
    from addon.body.pose_files import read_pose_file
    from addon.body.skeleton import default_skeleton
    from addon.tracking.depth import depth_files, read_depth
    from addon.tracking.render import FastRenderer
    from addon.tracking.synth import read_ground_truth
    from addon.tracking.track import write_outputs
    from addon.tracking.upper_body import (
        UPPER_BODY_JOINTS,
        DepthSequence,
        track_upper_body,
        upper_body_mesh,
    )

    start = time.perf_counter()
    particles = _particles(args.particles, parser)
    truth, background = None, None
    if args.synth:
        calibration, folder = args.synth / "calibration.yml", args.synth / "depth"
        truth = read_ground_truth(args.synth)
        if args.background is None and (args.synth / "background_depth.png").exists():
            args.background = args.synth / "background_depth.png"
    elif args.calibration and args.depth:
        calibration, folder = args.calibration, args.depth
    else:
        parser.error("give --synth, or --calibration and --depth")
    rig = read_calibration(calibration, units=None if args.synth else args.calibration_units)
    if len(rig) != 1:
        raise InputError(f"the upper-body depth mode takes one depth camera; the calibration has {len(rig)} "
                         f"({', '.join(rig.names)})", source=calibration)
    camera = rig[0]
    files = depth_files(folder)
    if args.frames:
        files = files[:args.frames]
    frames = DepthSequence(files, camera, args.units)
    if args.background:
        background = read_depth(args.background, camera, args.units)
    progress(f"{len(frames)} depth frames from {folder} ({camera.width}×{camera.height}, camera {camera.name!r})")
    skeleton = default_skeleton()
    pose = read_pose_file(args.init_pose, args.init_frame) if args.init_pose else None
    joints = [skeleton.joint_index[j] for j in UPPER_BODY_JOINTS]

    def report(done, total, result):
        t = done - 1
        track = result.track
        if result.init_frame < 0:
            progress(f"frame {done}/{total}: waiting for the subject to face the sensor (initialisation)")
            return
        line = f"frame {done}/{total}: {track.seconds[t]:.2f} s, spread {track.spread_mm[t, joints].mean():.0f} mm"
        if truth is not None and t < len(truth.joint_positions):
            error = np.linalg.norm(track.joint_positions[t, joints] - truth.joint_positions[t, joints], axis=-1)
            line += f", error {1000 * error.mean():.0f} mm"
        if not track.observed[t]:
            line += " (no foreground: prediction kept)"
        progress(line)

    backend = FastRenderer()
    try:
        result = track_upper_body(frames, rig, skeleton, upper_body_mesh(skeleton), backend, initial_pose=pose,
                                  particles=particles, detector=not args.no_detector,
                                  estimate_lengths=not args.no_lengths, background=background,
                                  max_depth=args.max_depth, seed=args.seed, truncation=args.truncation,
                                  progress=report)
    finally:
        backend.release()
    fps = float(truth.fps) if truth is not None else 30.0
    paths = write_outputs(result.track, skeleton, args.out, fps=fps)
    from addon.body.fileio import write_text_atomic

    summary = result.summary()
    done = result.track.frames
    summary["detections"] = {name: [None if np.isnan(p[0]) else np.round(1000 * p, 1).tolist()
                                    for p in result.detections[:done, k]] for k, name in
                             enumerate(("head", "lhand", "rhand"))}
    if truth is not None:
        tracked = slice(result.init_frame, done)
        error = 1000 * np.linalg.norm(result.track.joint_positions[tracked][:, joints]
                                      - truth.joint_positions[tracked][:, joints], axis=-1).mean(axis=1)
        summary["upper_body_error_mm"] = {"mean": float(error.mean()), "std": float(error.std())}
        progress(f"mean upper-body joint error {error.mean():.1f} ± {error.std():.1f} mm over {len(error)} frames")
    paths["depth"] = args.out / "depth.json"
    write_text_atomic(paths["depth"], json.dumps(summary, indent=2))
    for path in paths.values():
        progress(f"wrote {path}")
    if not args.no_blend:
        from addon.blender import commands
        from addon.blender.tracking import save_track_blend

        commands.reset_scene()
        obj, blend = save_track_blend(args.out / "track.blend", result.track, skeleton, fps=fps,
                                      name="Articula Depth Track")
        progress(f"baked {done} frames on {obj.name!r}; wrote {blend}")
    tracked = result.track.seconds[result.init_frame:done]
    progress(f"done in {time.perf_counter() - start:.1f} s ({tracked.mean():.2f} s/frame, "
             f"{1 / tracked.mean():.1f} frames/s)")
    return 0


def _segments(text, parser):
    segments = []
    for item in text.split(","):
        name, _, frames = item.strip().partition(":")
        if not frames.isdigit() or int(frames) < 1:
            parser.error(f"--actions: expected ACTION:FRAMES, got {item!r}")
        segments.append((name, int(frames)))
    return segments


def run_synth(args, parser):
    import numpy as np

    from addon.body.body_mesh import default_body_mesh
    from addon.body.procedural import scaled_lengths
    from addon.body.skeleton import default_skeleton
    from addon.tracking.render import FastRenderer
    from addon.tracking.synth import (
        DepthNoise,
        synthesise_depth,
        upper_body_camera,
        upper_body_take,
    )

    start = time.perf_counter()
    if args.width < 16 or args.height < 16 or args.distance <= 0:
        parser.error("--width and --height must be at least 16, --distance positive")
    noise = DepthNoise(sigma_mm=args.sigma_mm, dropout=args.dropout, edge_dropout=args.edge_dropout,
                       holes=args.holes, empty_frames=args.empty_frames)
    skeleton = default_skeleton()
    lengths = scaled_lengths(skeleton, args.scale)
    poses, labels = upper_body_take(skeleton, _segments(args.actions, parser), fps=args.fps,
                                    rng=np.random.default_rng(args.seed), bone_lengths=lengths)
    camera = upper_body_camera(args.width, args.height, distance=args.distance)
    renderer = FastRenderer()
    progress(f"rendering {len(poses)} depth frames at {args.width}×{args.height}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            summary = synthesise_depth(args.out, poses, skeleton, default_body_mesh(skeleton, lengths), camera,
                                       renderer, labels=labels, bone_lengths=lengths, fps=args.fps, noise=noise,
                                       room=not args.no_room, seed=args.seed, progress=progress)
        finally:
            renderer.release()
    for warning in caught:
        progress(f"warning: {warning.message}")
    progress(f"wrote {args.out}: {summary['frames']} frames, {len(summary['segments'])} action segments, "
             f"{len(summary['empty_frames'])} empty frames; done in {time.perf_counter() - start:.1f} s")
    return 0
