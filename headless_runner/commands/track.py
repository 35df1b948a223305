"""``track``: markerless tracking of multi-view silhouettes with a layered particle filter (addon.tracking)."""

import json
import os
import time
from pathlib import Path

from headless_runner.cli import progress


def register(subparsers):
    from addon.tracking.observations import METHODS
    from addon.tracking.presets import preset_names

    parser = subparsers.add_parser(
        "track", help="track the body in calibrated multi-view silhouettes or footage (layered particle filters)",
        description="Inputs: a synth folder (--synth), or a calibration file with one silhouette or footage folder "
                    "per camera (--silhouettes / --footage DIR holding DIR/<camera>/), or the cameras and footage "
                    "of the open/--blend .blend.  The first pose comes from --init-pose, --init-motion, the "
                    "scene's --armature or the synth ground truth.  Writes track.blend (the pose baked on the "
                    "armature), joints.csv/json, spread.csv, summary.json and track.npz to --out.")
    parser.add_argument("--out", type=Path, required=True, help="output folder (a checkpoint there is resumed)")
    parser.add_argument("--synth", type=Path, help="a folder written by the synth command")
    parser.add_argument("--calibration", type=Path, help="calibration file (any supported format)")
    parser.add_argument("--silhouettes", type=Path, help="folder with one silhouette folder per camera")
    parser.add_argument("--footage", type=Path, help="folder with one footage folder or video per camera")
    parser.add_argument("--backgrounds", type=Path,
                        help="folder of background plates <camera>.png (default: <footage>/<camera>/background.png)")
    parser.add_argument("--subtraction", choices=METHODS, default="gaussian",
                        help="background subtraction of --footage (default: running Gaussian average)")
    parser.add_argument("--blend", type=Path, help="open this .blend first (cameras, footage, armature)")
    parser.add_argument("--armature", help="armature object of the .blend: its pose is the first pose, "
                                           "its proportions the body model, and the track is baked on it")
    parser.add_argument("--init-pose", type=Path, help="first pose: .npy/.json pose vector or .npz with 'poses'")
    parser.add_argument("--init-motion", type=Path, help="first pose from a frame of a .bvh/.amc motion")
    parser.add_argument("--asf", type=Path, help="the ASF skeleton of an --init-motion .amc")
    parser.add_argument("--init-frame", type=int, default=0, help="frame of --init-pose/--init-motion (default 0)")
    parser.add_argument("--width", type=int, help="track at this image width (cameras and silhouettes scaled)")
    parser.add_argument("--frames", type=int, help="track only the first N frames")
    parser.add_argument("--preset", choices=preset_names(), default="HPF+LocalOpt", help="filter (default %(default)s)")
    parser.add_argument("--config", type=Path, help="TOML filter configuration (overrides --preset)")
    parser.add_argument("--evaluations", type=int, help="likelihood evaluations per frame (default: the preset's 3500)")
    parser.add_argument("--renderer", choices=("capsule", "fast", "blender"), default="capsule",
                        help="model renderer: limb capsules (quickest), the body mesh through the fast OpenGL "
                             "backend, or Blender Workbench (default %(default)s)")
    parser.add_argument("--workers", type=int, default=max(0, (os.cpu_count() or 1) - 1),
                        help="extra processes sharing the views of the fast backend (default: one per extra core, "
                             "%(default)s here)")
    parser.add_argument("--mirror-share", type=float, default=0.0,
                        help="share of particles with swapped left/right limbs (hierarchical presets; default 0)")
    parser.add_argument("--estimate-lengths", action="store_true", help="estimate bone lengths on the first frame")
    parser.add_argument("--checkpoint-every", type=int, default=10, help="frames between checkpoints (default 10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-blend", action="store_true", help="skip track.blend")
    parser.add_argument("--rgb", type=Path, help="RGB footage for the part detector of the DD-HPF presets: one folder "
                                                 "or video per camera (default: --footage, or the synth composites)")
    parser.add_argument("--skin-model", type=Path, help="skin colour model of the part detector (train-skin output)")
    parser.add_argument("--skin-train", type=Path,
                        help="train the skin colour model on this synth folder (saved as skin_colour.npz in --out)")
    parser.set_defaults(handler=run, command_parser=parser)

    skin = subparsers.add_parser(
        "train-skin", help="train the skin colour model of the DD-HPF part detector (Jones & Rehg histograms)",
        description="Learn skin and non-skin RGB histograms from synthetic takes (their composite footage, labelled "
                    "by the flat skin colour of the rgb renders) and/or frames you marked: --images DIR with a mask "
                    "of the same name in --masks DIR (255 = skin, 0 = not skin, other values unlabelled).")
    skin.add_argument("--out", type=Path, required=True, help="model file to write (.npz)")
    skin.add_argument("--synth", type=Path, action="append", default=[], help="a synth folder (repeatable)")
    skin.add_argument("--images", type=Path, help="folder of marked frames")
    skin.add_argument("--masks", type=Path, help="folder of their masks")
    skin.add_argument("--every", type=int, default=5, help="use every N-th synthetic frame (default 5)")
    skin.add_argument("--base", type=Path, help="add to this model instead of starting empty")
    skin.set_defaults(handler=train_skin, command_parser=skin)


def train_skin(args, parser):
    from addon.tracking.skin_colour import SkinColourModel, marked_frames, train_from_marked, train_from_synth

    if not args.synth and not args.images:
        parser.error("give --synth and/or --images with --masks")
    model = SkinColourModel.load(args.base) if args.base else SkinColourModel()
    for folder in args.synth:
        train_from_synth(folder, model, every=args.every)
        progress(f"learnt the pixels of {folder}")
    if args.images:
        if not args.masks:
            parser.error("--images needs --masks")
        images, masks = marked_frames(args.images, args.masks)
        train_from_marked(images, masks, model)
        progress(f"learnt {len(images)} marked frames of {args.images}")
    progress(f"{int(model.skin.sum())} skin and {int(model.nonskin.sum())} other pixels; "
             f"wrote {model.save(args.out)}")
    return 0


def _detector(args, parser, rig, config):
    """The multi-view skin detector of the detector-driven presets (None for the others)."""
    if not config.detector_driven:
        return None
    from addon.body.errors import InputError
    from addon.tracking.detection import skin_part_detector
    from addon.tracking.skin_colour import train_from_synth

    if args.skin_model:
        model = args.skin_model
    elif args.skin_train:
        model = train_from_synth(args.skin_train)
        progress(f"trained the skin colour model on {args.skin_train}; wrote {model.save(args.out / 'skin_colour.npz')}")
    else:
        raise InputError("the detector-driven presets need a skin colour model: --skin-model or --skin-train",
                         source="track")
    footage = args.rgb or args.footage
    if footage:
        return skin_part_detector(rig, model, footage)
    if args.synth:
        return skin_part_detector(rig, model, sources=[args.synth / name / "composite" for name in rig.names])
    raise InputError("the detector-driven presets need RGB footage: --rgb, --footage or --synth", source="track")


def _views(args, parser, rig):
    """Silhouettes T×C×H×W and the rig (possibly scaled) from the chosen inputs."""
    from addon.tracking.observations import load_views

    if args.synth:
        folders = {name: args.synth / name / "silhouette" for name in rig.names}
        return load_views(folders, rig)
    if args.silhouettes:
        folders = {}
        names = set(rig.names) | {p.name for p in args.silhouettes.iterdir() if p.is_dir()} \
            if args.silhouettes.is_dir() else rig.names
        for name in names:
            folder = args.silhouettes / name
            folders[name] = folder / "silhouette" if (folder / "silhouette").is_dir() else folder
        return load_views(folders, rig)
    if args.footage:
        folders, plates = {}, {}
        for name in rig.names:
            videos = sorted(args.footage.glob(f"{name}.*"))
            folders[name] = args.footage / name if (args.footage / name).is_dir() or not videos else videos[0]
            plates[name] = (args.backgrounds / f"{name}.png") if args.backgrounds else args.footage / name / "background.png"
        needs_plates = args.subtraction == "gaussian" or all(p.exists() for p in plates.values())
        return load_views(folders, rig, plates if needs_plates else None, args.subtraction)
    parser.error("give --synth, --silhouettes, --footage, or a .blend whose cameras carry footage")


def _initial_pose(args, parser, skeleton, scene_armature, synth_truth):
    import numpy as np

    from addon.body.errors import InputError

    if args.init_pose:
        path = args.init_pose
        try:
            if path.suffix == ".json":
                poses = np.array(json.loads(path.read_text()), dtype=float)
            else:
                poses = np.load(path)["poses"] if path.suffix == ".npz" else np.load(path)
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"cannot read a pose vector or 'poses' array: {exc}", source=path) from None
        poses = np.atleast_2d(poses)
        if not 0 <= args.init_frame < len(poses):
            raise InputError(f"frame {args.init_frame} outside its {len(poses)} poses", source=path)
        return poses[args.init_frame]
    if args.init_motion:
        from addon.body.motion_io import read_motion
        from addon.body.retarget import retarget

        poses = retarget(read_motion(args.init_motion, skeleton_path=args.asf), skeleton).poses
        if not 0 <= args.init_frame < len(poses):
            raise InputError(f"frame {args.init_frame} outside the motion's {len(poses)} frames", source=args.init_motion)
        return poses[args.init_frame]
    if scene_armature is not None:
        from addon.blender.armature import read_pose

        return read_pose(scene_armature)
    if synth_truth is not None:
        return synth_truth.poses[0]
    parser.error("give the first pose: --init-pose, --init-motion, --armature or --synth")


def run(args, parser):
    import bpy
    import numpy as np

    from addon.blender import commands
    from addon.blender.armature import body_model_from_armature, create_armature
    from addon.blender.cameras import rig_from_blender
    from addon.blender.tracking import bake_track, blend_views
    from addon.body.calibration_io import read_calibration
    from addon.body.errors import InputError
    from addon.body.skeleton import default_skeleton
    from addon.tracking.presets import load_config, preset
    from addon.tracking.synth import read_ground_truth
    from addon.tracking.track import track, write_outputs

    start = time.perf_counter()
    if args.blend:
        bpy.ops.wm.open_mainfile(filepath=str(args.blend))
    scene = bpy.context.scene
    armature = None
    if args.armature:
        armature = scene.objects.get(args.armature)
        if armature is None or armature.type != "ARMATURE":
            raise InputError(f"no armature object {args.armature!r} in the scene", source=args.blend or "scene")
    skeleton, lengths = body_model_from_armature(armature) if armature else (default_skeleton(), None)
    truth = read_ground_truth(args.synth) if args.synth else None
    if args.synth:
        info = json.loads((args.synth / "ground_truth.json").read_text())
        rig = read_calibration(args.synth / info["calibration"]["file"])
    elif args.calibration:
        rig = read_calibration(args.calibration)
    else:
        rig = rig_from_blender(scene)
    if args.width:
        rig = type(rig)([c.scaled(args.width, round(c.height * args.width / c.width)) for c in rig])
    if not (args.synth or args.silhouettes or args.footage):
        silhouettes = blend_views(scene, rig)
    else:
        silhouettes = _views(args, parser, rig)
    if args.frames:
        silhouettes = silhouettes[:args.frames]
    progress(f"{len(silhouettes)} frames × {len(rig)} cameras ({rig[0].width}×{rig[0].height})")
    pose = _initial_pose(args, parser, skeleton, armature, truth)
    config = load_config(args.config, skeleton) if args.config else preset(args.preset, skeleton,
                                                                           args.evaluations or 3500, args.mirror_share)
    args.out.mkdir(parents=True, exist_ok=True)
    detector = _detector(args, parser, rig, config)
    renderer, release = _renderer(args.renderer, skeleton, rig, lengths, args.workers)
    checkpoint = args.out / "checkpoint.npz"

    def report(done, total, result):
        t = done - 1
        line = (f"frame {done}/{total}: {result.seconds[t]:.2f} s, survival {result.survival[t].min():.2f}–"
                f"{result.survival[t].max():.2f}, spread {result.spread_mm[t].mean():.0f} mm")
        if truth is not None:
            error = np.linalg.norm(result.joint_positions[t] - truth.joint_positions[t], axis=-1).mean() * 1000
            line += f", error {error:.0f} mm"
        if not result.observed[t]:
            line += " (no foreground: prediction kept)"
        if result.bimodal[t]:
            line += f" (bimodal: {result.mirrored_mass[t]:.0%} of the weight on swapped limbs)"
        if result.notes is not None:
            line += f", {int(np.isfinite(result.candidates[t, :, 0]).sum())} part candidates"
            if result.notes[t]:
                line += f" ({result.notes[t]})"
        progress(line)

    try:
        result = track(silhouettes, skeleton, rig, renderer, pose, config, bone_lengths=lengths, seed=args.seed,
                       estimate_lengths=args.estimate_lengths, checkpoint=checkpoint,
                       checkpoint_every=args.checkpoint_every, progress=report, detector=detector)
    finally:
        release()
    fps = float(truth.fps) if truth is not None else scene.render.fps / scene.render.fps_base
    paths = write_outputs(result, skeleton, args.out, fps=fps)
    for path in paths.values():
        progress(f"wrote {path}")
    if truth is not None:
        errors = np.linalg.norm(result.joint_positions - truth.joint_positions[:len(result.poses)], axis=-1) * 1000
        progress(f"mean joint error {errors.mean():.1f} ± {errors.mean(axis=1).std():.1f} mm over {result.frames} frames")
    if not args.no_blend:
        obj = armature or create_armature(skeleton, result.bone_lengths, name="Articula Track")
        bake_track(obj, result, frame_start=scene.frame_start)
        progress(f"baked {result.frames} frames on {obj.name!r}; wrote {commands.save_blend(args.out / 'track.blend')}")
    progress(f"done in {time.perf_counter() - start:.1f} s ({result.seconds.mean():.2f} s/frame, "
             f"{result.evaluations.mean():.0f} evaluations/frame)")
    return 0


def _renderer(kind, skeleton, rig, lengths, workers=0):
    """(renderer callable, release function) for a backend name."""
    from addon.tracking.render import CapsuleRenderer, mesh_renderer

    if kind == "capsule":
        return CapsuleRenderer(skeleton, rig), lambda: None
    from addon.body.body_mesh import tracking_body_mesh

    mesh = tracking_body_mesh(skeleton)
    if kind == "fast":
        from addon.tracking.render import FastRenderer

        backend = FastRenderer(workers=workers)
        return mesh_renderer(mesh, skeleton, rig, backend), backend.release
    from addon.blender.render_backend import BlenderRenderer

    backend = BlenderRenderer()
    return mesh_renderer(mesh, skeleton, rig, backend, crop_here=True), backend.close
