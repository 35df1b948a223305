"""``synth``: render a synthetic multi-view sequence with ground truth (addon.tracking.synth)."""

import time
import warnings
from pathlib import Path

from headless_runner.arguments import (
    OutputFile,
    OutputFolder,
    add_calibration_arguments,
    asf_of,
)
from headless_runner.cli import progress


def register(subparsers):
    from addon.body.calibration_io import FORMATS
    from addon.body.procedural import ACTIONS

    parser = subparsers.add_parser(
        "synth", help="synthetic multi-view silhouettes, depth, RGB and ground truth from a motion",
        description="Render a procedural action sequence (or a BVH/AMC motion) of the body through a camera "
                    "ring (or a calibration file) and write per-camera silhouette, depth, RGB and composite "
                    "PNGs, the calibration and the ground truth (layout: addon/tracking/synth.py).")
    parser.add_argument("--out", type=OutputFolder, required=True, help="output folder")
    parser.add_argument("--actions", default="walk:60,wave:45,jump:45,punch:45,sit:60",
                        help=f"comma-separated ACTION:FRAMES of {', '.join(ACTIONS)} (default: %(default)s)")
    parser.add_argument("--motion", type=Path, help="a .bvh or .amc motion instead of --actions")
    parser.add_argument("--asf", type=Path, help="the ASF skeleton of an .amc motion")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate of the procedural actions (default 30)")
    parser.add_argument("--speed", type=float, default=1.0, help="tempo multiplier of the actions (default 1)")
    parser.add_argument("--amplitude", type=float, default=1.0, help="joint excursion multiplier (default 1)")
    parser.add_argument("--scale", type=float, default=1.0, help="subject size relative to 1.75 m (default 1)")
    parser.add_argument("--mesh", type=Path, help="a BodyMesh .npz (default: the generated body)")
    add_calibration_arguments(parser, "camera rig file (default: a ring, see --cameras)")
    parser.add_argument("--cameras", type=int, default=4, help="cameras in the default ring (default 4)")
    parser.add_argument("--radius", type=float, default=3.5, help="ring radius in metres (default 3.5)")
    parser.add_argument("--camera-height", type=float, default=1.4, help="ring height in metres (default 1.4)")
    parser.add_argument("--width", type=int, default=640, help="image width of the ring cameras (default 640)")
    parser.add_argument("--height", type=int, default=480, help="image height of the ring cameras (default 480)")
    parser.add_argument("--calibration-format", choices=FORMATS, default="opencv-yaml",
                        help="format of the written calibration (default opencv-yaml)")
    parser.add_argument("--backend", choices=("fast", "blender"), default="fast", help="renderer (default fast)")
    parser.add_argument("--workers", type=int, default=0, help="Blender backend worker processes (default 0)")
    parser.add_argument("--erode", type=int, default=0, help="silhouette erosion in pixels")
    parser.add_argument("--dilate", type=int, default=0, help="silhouette dilation in pixels")
    parser.add_argument("--blobs", type=float, default=0.0, help="mean false-positive blobs per silhouette")
    parser.add_argument("--blob-radius", type=float, default=6.0, help="blob radius in pixels (default 6)")
    parser.add_argument("--missing-limbs", type=float, default=0.0,
                        help="probability that a limb is cut out of a silhouette")
    parser.add_argument("--jitter-degrees", type=float, default=0.0, help="calibration rotation error σ (degrees)")
    parser.add_argument("--jitter-metres", type=float, default=0.0, help="calibration translation error σ (m)")
    parser.add_argument("--drop-frames", type=float, default=0.0, help="probability that a camera frame is dropped")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--blend", type=OutputFile, help="also write a .blend: armature with the motion, cameras, footage")
    parser.set_defaults(handler=run, command_parser=parser)


def _segments(text, parser):
    segments = []
    for item in text.split(","):
        name, _, frames = item.strip().partition(":")
        if not frames.isdigit() or int(frames) < 1:
            parser.error(f"--actions: expected ACTION:FRAMES, got {item!r}")
        segments.append((name, int(frames)))
    return segments


def _motion(args, parser):
    """(skeleton, poses, labels, bone lengths, fps) of the requested motion."""
    import numpy as np

    from addon.body.procedural import scaled_lengths, sequence
    from addon.body.skeleton import default_skeleton

    if args.motion is not None:
        from addon.body.motion_io import read_motion
        from addon.body.retarget import retarget

        asf = asf_of(args.motion, args.asf, parser)
        result = retarget(read_motion(args.motion, skeleton_path=asf), default_skeleton())
        return result.skeleton, result.poses, np.array([args.motion.stem] * len(result.poses)), \
            result.bone_lengths, result.fps
    skeleton = default_skeleton()
    lengths = scaled_lengths(skeleton, args.scale)
    poses, labels = sequence(skeleton, _segments(args.actions, parser), fps=args.fps,
                             rng=np.random.default_rng(args.seed), speed=args.speed, amplitude=args.amplitude,
                             bone_lengths=lengths)
    return skeleton, poses, labels, lengths, args.fps


def run(args, parser):
    from addon.body.body_mesh import default_body_mesh
    from addon.body.calibration_io import read_calibration
    from addon.body.cameras import default_ring
    from addon.body.skinning import BodyMesh
    from addon.tracking.synth import Noise, synthesise

    start = time.perf_counter()
    if args.cameras < 1 or args.width < 1 or args.height < 1 or args.workers < 0:
        parser.error("--cameras, --width and --height must be at least 1, --workers at least 0")
    noise = Noise(erode=args.erode, dilate=args.dilate, blobs=args.blobs, blob_radius=args.blob_radius,
                  missing_limbs=args.missing_limbs, jitter_degrees=args.jitter_degrees,
                  jitter_metres=args.jitter_metres, drop_frames=args.drop_frames)
    skeleton, poses, labels, lengths, fps = _motion(args, parser)
    body_mesh = BodyMesh.load(args.mesh) if args.mesh else default_body_mesh(skeleton, lengths)
    rig = read_calibration(args.calibration, units=args.calibration_units) if args.calibration else default_ring(
        n=args.cameras, radius=args.radius, height=args.camera_height, target=(0, 0, 0.9), width=args.width,
        height_px=args.height)
    if args.backend == "blender":
        from addon.blender.render_backend import BlenderRenderer

        renderer = BlenderRenderer(workers=args.workers)
        release = renderer.close
    else:
        from addon.tracking.render import FastRenderer

        renderer = FastRenderer()
        release = renderer.release
    progress(f"rendering {len(poses)} frames through {len(rig)} cameras with the {args.backend} backend")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            summary = synthesise(args.out, poses, skeleton, body_mesh, rig, renderer, labels=labels,
                                 bone_lengths=lengths, fps=fps, noise=noise, seed=args.seed,
                                 calibration_format=args.calibration_format, progress=progress)
        finally:
            release()
    for warning in caught:
        progress(f"warning: {warning.message}")
    progress(f"wrote {args.out}: {summary['frames']} frames, {len(summary['cameras'])} cameras, "
             f"{len(summary['segments'])} action segments")
    if args.blend:
        _write_blend(args, skeleton, lengths, body_mesh, poses, labels, rig, fps)
    progress(f"done in {time.perf_counter() - start:.1f} s")
    return 0


def _write_blend(args, skeleton, lengths, body_mesh, poses, labels, rig, fps):
    from addon.blender import commands, footage

    footage.assemble_scene(commands.reset_scene(), args.out, skeleton, lengths, body_mesh, poses, labels, rig, fps)
    progress(f"wrote {commands.save_blend(args.blend)}")
