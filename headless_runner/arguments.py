"""Options shared by the commands: output paths, the take options of ``track``/``track-depth``, motions.

An option whose ``type`` is :class:`OutputFile` or :class:`OutputFolder` is checked before its
command starts (:func:`check_outputs`), so an unwritable output stops the run at once.
"""

from pathlib import Path


class OutputFile(type(Path())):
    """A file a command writes (a ``Path``): it must be absent or a regular file in a writable folder."""


class OutputFolder(type(Path())):
    """A folder a command writes into (a ``Path``): it must be a folder, or creatable, and writable."""


def check_outputs(args):
    """Refuse, with an InputError naming the path, any output of the parsed ``args`` that cannot be written."""
    from addon.body.fileio import check_output_path

    for value in vars(args).values():
        if isinstance(value, (OutputFile, OutputFolder)):
            check_output_path(value, folder=isinstance(value, OutputFolder))


def add_calibration_arguments(parser, help, required=False):
    """``--calibration FILE`` and ``--calibration-units`` (the file's translation unit where its format's
    default is wrong: a rig read in the wrong unit is refused with this hint)."""
    from addon.body.calibration_io import UNITS

    parser.add_argument("--calibration", type=Path, required=required, help=help)
    parser.add_argument("--calibration-units", choices=UNITS,
                        help="translation unit of --calibration (default: the format's, checked for plausibility)")


def add_take_arguments(parser, synth_command, cameras="any supported format", first_pose="first pose",
                       out="output folder (a checkpoint there is resumed)"):
    """The output folder, the take (a ``synth_command`` folder or a calibration), the first pose file,
    the frames to track, the seed and the .blend switch."""
    parser.add_argument("--out", type=OutputFolder, required=True, help=out)
    parser.add_argument("--synth", type=Path, help=f"a folder written by the {synth_command} command")
    add_calibration_arguments(parser, f"calibration file ({cameras})")
    parser.add_argument("--init-pose", type=Path,
                        help=f"{first_pose}: .npy/.json pose vector or .npz with 'poses'")
    parser.add_argument("--init-frame", type=int, default=0, help="frame of the first pose file (default 0)")
    parser.add_argument("--frames", type=int, help="track only the first N frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-blend", action="store_true", help="skip track.blend")


def asf_of(motion, asf, parser):
    """The ASF skeleton of an ``.amc`` motion: ``asf``, else the one beside it; a usage error when none
    is found.  ``None`` for other motions."""
    from addon.body.motion_io import find_asf

    if Path(motion).suffix.lower() != ".amc":
        return asf
    asf = asf or find_asf(motion)
    if asf is None:
        parser.error("an .amc motion needs --asf SKELETON.asf (none found beside it)")
    return asf
