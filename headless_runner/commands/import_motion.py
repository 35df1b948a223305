"""``import-motion``: a BVH or ASF/AMC motion onto a new armature in a .blend (addon.blender.commands)."""

from pathlib import Path

from headless_runner.arguments import OutputFile, asf_of
from headless_runner.cli import progress


def register(subparsers):
    motion = subparsers.add_parser("import-motion", help="BVH or ASF/AMC → a .blend with armature, body and action")
    motion.add_argument("motion", type=Path, help=".bvh or .amc file")
    motion.add_argument("--asf", type=Path, help="the ASF skeleton of an .amc motion (default: the one beside it)")
    motion.add_argument("--units", help="length unit of the file: m, cm, mm, inch (BVH default: detected)")
    motion.add_argument("--fps", type=float, help="frame rate of an AMC file (default 120)")
    motion.add_argument("--no-mesh", action="store_true", help="armature only, no default body mesh")
    motion.add_argument("--out", type=OutputFile, required=True, help="the .blend to write")
    motion.add_argument("--poses", type=OutputFile, help="also write pose vectors and joint positions (.npz)")
    motion.set_defaults(handler=run, command_parser=motion)


def run(args, parser):
    import numpy as np

    from addon.blender import commands
    from addon.body.fileio import atomic_path

    asf = asf_of(args.motion, args.asf, parser)
    scene = commands.current_scene(fresh_unless_open=True)
    progress(f"reading {args.motion}")
    obj, action, result = commands.import_motion(args.motion, skeleton_path=asf, units=args.units,
                                                 fps=args.fps, with_mesh=not args.no_mesh, scene=scene)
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
