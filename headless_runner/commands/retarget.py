"""``retarget``: a motion (track.npz, BVH, ASF/AMC) baked onto an armature of a .blend (addon.blender.bake_armature)."""

import argparse
from pathlib import Path

from headless_runner.arguments import OutputFile
from headless_runner.cli import progress


def register(subparsers):
    command = subparsers.add_parser(
        "retarget", help="bake a motion onto the character's own armature (Rigify, Mixamo, MakeHuman, CMU names)")
    command.add_argument("motion", type=Path, help="track.npz, .bvh or .amc file")
    command.add_argument("--blend", type=Path, required=True, help="the .blend holding the character")
    command.add_argument("--armature", required=True, help="the armature object to bake onto")
    command.add_argument("--out", type=OutputFile, required=True, help="the .blend to write")
    command.add_argument("--map", type=Path, help='a bone map (JSON {"role": "bone" or ["bone", …]}) over the '
                                                  "built-in one; default: the one saved with the scene, if any")
    command.add_argument("--asf", type=Path, help="the ASF skeleton of an .amc motion (default: the one beside it)")
    command.add_argument("--fps", type=float, help="the motion's frame rate where the file does not say it")
    command.add_argument("--frames", type=int, help="bake only the first FRAMES frames")
    command.add_argument("--arm-ik", action=argparse.BooleanOptionalAction, default=True,
                         help="put the wrists where the scaled source's are (--no-arm-ik: the arms point where "
                              "the source's do)")
    command.add_argument("--rigify-target", choices=("controls", "def"),
                         help="on a Rigify rig, key its FK controls (the deform bones follow through its "
                              "constraints; the default on a generated rig) or its DEF bones (constraints muted)")
    command.add_argument("--no-foot-lock", action="store_true", help="do not hold the feet where the source's rest")
    command.set_defaults(handler=run, command_parser=command)


def run(args, parser):
    from addon.blender import bake_armature, commands
    from addon.body.rig_retarget import RetargetSettings, joint_error

    if args.frames is not None and args.frames < 1:
        parser.error("--frames must be at least 1")
    commands.open_blend(args.blend)
    obj = commands.find_armature(args.armature)
    progress(f"reading {args.motion}")
    bone_map = bake_armature.bone_map_of(obj, args.map)
    action, motion, bone_map, muted = bake_armature.bake_file(
        obj, args.motion, bone_map, skeleton_path=args.asf, fps=args.fps, frames=args.frames,
        settings=RetargetSettings(foot_lock=not args.no_foot_lock, arm_ik=args.arm_ik), rigify_target=args.rigify_target)
    errors = joint_error(motion)
    progress(f"{len(motion.basis)} frames baked on {obj.name!r} as {action.name!r} through the {bone_map.name} map "
             f"({len(bone_map.bones())} bones, scale {motion.scale:.3f}); joints from the scaled source: "
             + ", ".join(f"{r} {1000 * e / motion.scale:.0f} mm" for r, e in errors.items()))
    if motion.driven:
        worst = max(residual for _, residual in motion.driven.values())
        progress(f"keyed {len(motion.driven)} Rigify controls (limbs in FK, constraints on); the deform bones "
                 f"they place are within {1000 * worst / motion.scale:.3f} mm of the retarget")
    if muted:
        progress(f"muted {len(muted)} constraints that would override the keys (e.g. {muted[0]})")
    blend = commands.save_blend(args.out)
    progress(f"wrote {blend}")
    return 0
