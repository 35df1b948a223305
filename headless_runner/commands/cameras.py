"""``cameras``: a calibration file → Blender cameras, and the cameras → any calibration format."""

from pathlib import Path

from headless_runner.arguments import OutputFile
from headless_runner.cli import progress


def register(subparsers):
    from addon.body.calibration_io import FORMATS, UNITS

    cams = subparsers.add_parser("cameras", help="calibration file → Blender cameras, and export to any format")
    cams.add_argument("calibration", type=Path, nargs="?",
                      help="calibration file to import (omit to use the cameras of the open .blend)")
    cams.add_argument("--format", choices=FORMATS, help="format of the input (default: detected)")
    cams.add_argument("--calibration-units", "--units", dest="units", choices=UNITS, help="translation unit of the input file")
    cams.add_argument("--out", type=OutputFile, help="the .blend to write with the cameras")
    cams.add_argument("--export", type=OutputFile, help="write the cameras to this calibration file")
    cams.add_argument("--export-format", choices=FORMATS, help="format of --export")
    cams.add_argument("--export-units", choices=UNITS, help="translation unit of --export")
    cams.set_defaults(handler=run, command_parser=cams)


def run(args, parser):
    from addon.blender import commands

    if args.calibration is None and args.export is None:
        parser.error("give a calibration file to import, --export, or both")
    if args.export and not args.export_format:
        parser.error("--export needs --export-format")
    scene = commands.current_scene(fresh_unless_open=args.calibration is not None)
    names = None
    if args.calibration is not None:
        objects = commands.import_calibration(args.calibration, format=args.format, units=args.units, scene=scene)
        progress(f"created {len(objects)} cameras from {args.calibration}: {', '.join(o.name for o in objects)}")
        names = [o.name for o in objects]
    if args.export:
        rig = commands.export_calibration(args.export, args.export_format, names=names, units=args.export_units,
                                          scene=scene)
        progress(f"wrote {len(rig)} cameras to {args.export} ({args.export_format})")
    if args.out:
        progress(f"wrote {commands.save_blend(args.out)}")
    return 0
