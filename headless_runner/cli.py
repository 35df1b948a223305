"""The runner's commands and their one argument parser.

Foundation commands live here; each later capability adds a module to
``headless_runner/commands/`` with ``register(subparsers)`` (adding its sub-parser and setting
``handler=function(args, parser) -> int`` and ``command_parser=<its sub-parser>`` through
``set_defaults``, so usage errors show the command's own usage).  Modules are discovered
in name order, so adding a command never touches this file.
"""

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path

from . import commands as command_modules

PROG = "articula"


def _parser():
    from addon.body.calibration_io import FORMATS, UNITS
    from addon.tracking.presets import preset_names

    parser = argparse.ArgumentParser(
        prog=PROG, description="Articula: human motion analysis with articulated models, headless.",
        epilog="Inside Blender: blender -b [file.blend] --python headless_runner/run.py -- CMD ...")
    commands = parser.add_subparsers(dest="command", metavar="CMD", required=True)

    demo = commands.add_parser("demo", help="the whole pipeline on the embedded default body: synthesise a "
                                            "multi-action take, track it, recognise actions, segment behaviours; "
                                            "an annotated .blend and an HTML report")
    demo.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default: demo_out)")
    demo.add_argument("--frames", type=int, default=150, help="frames of the synthetic take (default: 150, at least 60)")
    demo.add_argument("--cameras", type=int, default=4, help="cameras in the ring (default: 4)")
    demo.add_argument("--width", type=int, default=640, help="camera image width (default: 640)")
    demo.add_argument("--height", type=int, default=480, help="camera image height (default: 480)")
    demo.add_argument("--preset", choices=preset_names(), help="tracking filter (default: the quick HPF)")
    demo.add_argument("--evaluations", type=int,
                      help="likelihood evaluations per tracked frame (default: 600, small to keep the demo short)")
    demo.add_argument("--no-previews", action="store_true", help="skip the Workbench preview renders")
    demo.add_argument("--seed", type=int, default=0)

    motion = commands.add_parser("import-motion", help="BVH or ASF/AMC → a .blend with armature, body and action")
    motion.add_argument("motion", type=Path, help=".bvh or .amc file")
    motion.add_argument("--asf", type=Path, help="the ASF skeleton of an .amc motion")
    motion.add_argument("--units", help="length unit of the file: m, cm, mm, inch (BVH default: detected)")
    motion.add_argument("--fps", type=float, help="frame rate of an AMC file (default 120)")
    motion.add_argument("--no-mesh", action="store_true", help="armature only, no default body mesh")
    motion.add_argument("--out", type=Path, required=True, help="the .blend to write")
    motion.add_argument("--poses", type=Path, help="also write pose vectors and joint positions (.npz)")

    cams = commands.add_parser("cameras", help="calibration file → Blender cameras, and export to any format")
    cams.add_argument("calibration", type=Path, nargs="?",
                      help="calibration file to import (omit to use the cameras of the open .blend)")
    cams.add_argument("--format", choices=FORMATS, help="format of the input (default: detected)")
    cams.add_argument("--units", choices=UNITS, help="translation unit of the input file")
    cams.add_argument("--out", type=Path, help="the .blend to write with the cameras")
    cams.add_argument("--export", type=Path, help="write the cameras to this calibration file")
    cams.add_argument("--export-format", choices=FORMATS, help="format of --export")
    cams.add_argument("--export-units", choices=UNITS, help="translation unit of --export")

    demo.set_defaults(handler=_demo, command_parser=demo)
    motion.set_defaults(handler=_import_motion, command_parser=motion)
    cams.set_defaults(handler=_cameras, command_parser=cams)
    for info in sorted(pkgutil.iter_modules(command_modules.__path__), key=lambda m: m.name):
        importlib.import_module(f"{command_modules.__name__}.{info.name}").register(commands)
    return parser


def main(argv=None):
    """Run one command; returns the exit status (0 ok, 2 bad input)."""
    parser = _parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    from addon.body.errors import InputError

    try:
        return args.handler(args, getattr(args, "command_parser", parser))
    except InputError as error:
        print(f"{PROG} {args.command}: error: {error}", file=sys.stderr)
        return 2


def _fresh_scene_unless_file_open():
    """Start from an empty scene when no .blend was opened (bpy wheel), not the default cube."""
    import bpy

    if not bpy.data.filepath:
        bpy.ops.wm.read_factory_settings(use_empty=True)


def progress(message):
    """One progress line on stdout, the same for every command."""
    print(f"[{PROG}] {message}", flush=True)


def _demo(args, parser):
    from addon.blender.demo import run_demo

    if args.frames < 1 or args.cameras < 1 or args.width < 16 or args.height < 16 \
            or (args.evaluations is not None and args.evaluations < 10):
        parser.error("--frames and --cameras must be at least 1, --width and --height at least 16, "
                     "--evaluations at least 10")
    tracking = {k: v for k, v in (("preset_name", args.preset), ("evaluations", args.evaluations)) if v is not None}
    summary = run_demo(args.out, frames=args.frames, n_cameras=args.cameras, width=args.width, height=args.height,
                       seed=args.seed, previews=not args.no_previews, progress=progress, **tracking)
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


def _import_motion(args, parser):
    import bpy
    import numpy as np

    from addon.blender import commands
    from addon.body.fileio import atomic_path

    if args.motion.suffix.lower() == ".amc" and args.asf is None:
        parser.error("an .amc motion needs --asf SKELETON.asf")
    _fresh_scene_unless_file_open()
    progress(f"reading {args.motion}")
    obj, action, result = commands.import_motion(args.motion, skeleton_path=args.asf, units=args.units,
                                                 fps=args.fps, with_mesh=not args.no_mesh, scene=bpy.context.scene)
    progress(f"{len(result.poses)} frames at {result.fps:g} fps; mean joint fit "
              f"{1000 * result.fit_error.mean():.1f} mm; baked on {obj.name!r} as {action.name!r}")
    blend = commands.save_blend(args.out)
    progress(f"wrote {blend}")
    if args.poses:
        with atomic_path(args.poses) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, poses=result.poses, joint_positions=result.joint_positions,
                                    bone_lengths=result.bone_lengths, fps=result.fps,
                                    dof_names=np.array(result.skeleton.dof_names),
                                    joint_names=np.array(result.skeleton.joint_names))
        progress(f"wrote {args.poses}")
    return 0


def _cameras(args, parser):
    import bpy

    from addon.blender import commands

    if args.calibration is None and args.export is None:
        parser.error("give a calibration file to import, --export, or both")
    if args.export and not args.export_format:
        parser.error("--export needs --export-format")
    if args.calibration is not None:
        _fresh_scene_unless_file_open()
    scene = bpy.context.scene
    if args.calibration is not None:
        objects = commands.import_calibration(args.calibration, format=args.format, units=args.units, scene=scene)
        progress(f"created {len(objects)} cameras from {args.calibration}: {', '.join(o.name for o in objects)}")
        names = [o.name for o in objects]
    else:
        names = None
    if args.export:
        rig = commands.export_calibration(args.export, args.export_format, names=names, units=args.export_units,
                                          scene=scene)
        progress(f"wrote {len(rig)} cameras to {args.export} ({args.export_format})")
    if args.out:
        progress(f"wrote {commands.save_blend(args.out)}")
    return 0
