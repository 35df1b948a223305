"""Options shared by the commands that track a take (``track``, ``track-depth``) and those that read motions."""

from pathlib import Path


def add_take_arguments(parser, synth_command, cameras="any supported format", first_pose="first pose",
                       out="output folder (a checkpoint there is resumed)"):
    """The output folder, the take (a ``synth_command`` folder or a calibration), the first pose file,
    the frames to track, the seed and the .blend switch."""
    parser.add_argument("--out", type=Path, required=True, help=out)
    parser.add_argument("--synth", type=Path, help=f"a folder written by the {synth_command} command")
    parser.add_argument("--calibration", type=Path, help=f"calibration file ({cameras})")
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
