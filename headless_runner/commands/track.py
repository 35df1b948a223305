"""``track``: markerless tracking of multi-view silhouettes with a layered particle filter (addon.tracking)."""

import argparse
import os
import time
from pathlib import Path

import numpy as np

from headless_runner.arguments import OutputFile, add_take_arguments, asf_of
from headless_runner.cli import progress


def _floor_point(text):
    """``X,Y`` in metres → [x, y] (an argparse type)."""
    try:
        point = [float(v) for v in text.split(",")]
    except ValueError:
        point = []
    if len(point) != 2 or not all(map(np.isfinite, point)):
        raise argparse.ArgumentTypeError(f"expected X,Y in metres (e.g. -1.2,0.4), got {text!r}")
    return point


def _floor_height(text):
    """A floor height in metres, or ``none`` (an argparse type)."""
    if text.strip().lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a height in metres or 'none', got {text!r}") from None


def register(subparsers):
    from addon.tracking.footage import SIZE_POLICIES
    from addon.tracking.likelihood import KEYPOINT_WEIGHT
    from addon.tracking.observations import METHODS
    from addon.tracking.presets import preset_names
    from addon.tracking.run import DETECTORS

    parser = subparsers.add_parser(
        "track", help="track the body in calibrated multi-view silhouettes or footage (layered particle filters)",
        description="Inputs: a synth folder (--synth), or a calibration file with one silhouette or footage folder "
                    "per camera (--silhouettes / --footage DIR holding DIR/<camera>/), or the cameras and footage "
                    "of the open/--blend .blend.  The first pose comes from --init-pose, --init-motion, the "
                    "scene's --armature or the synth ground truth; with none of them it is estimated from the "
                    "visual hull of frame 0 (the largest person, or the one nearest --person).  Writes track.blend "
                    "(the pose baked on the armature), joints.csv/json, spread.csv, summary.json and track.npz "
                    "(and first_pose.json when estimated) to --out.")
    add_take_arguments(parser, "synth")
    parser.add_argument("--silhouettes", type=Path, help="folder with one silhouette folder per camera")
    parser.add_argument("--footage", type=Path, help="folder with one footage folder or video per camera")
    parser.add_argument("--backgrounds", type=Path,
                        help="folder of background plates <camera>.png (default: <footage>/<camera>/background.png "
                             "in an image folder, else estimated from the footage: the temporal median)")
    parser.add_argument("--size-policy", choices=SIZE_POLICIES, default="stop",
                        help="--footage frames of another size than calibrated: stop (default), scale the cameras "
                             "(same aspect), or crop (centred crop/pad: the principal point moves)")
    parser.add_argument("--subtraction", choices=METHODS, default="auto",
                        help="silhouettes of --footage: gaussian (running Gaussian average against a plate), "
                             "mog2/knn (OpenCV), person (learned masks of one target person, no plate: the optional "
                             "keypoints extra; its 2D joints are written to OUT/keypoints.npz and used as "
                             "--keypoints unless that is given); auto (default): person where that extra is "
                             "installed, else gaussian")
    parser.add_argument("--blend", type=Path, help="open this .blend first (cameras, footage, armature)")
    parser.add_argument("--armature", help="armature object of the .blend: its pose is the first pose, "
                                           "its proportions the body model, and the track is baked on it")
    parser.add_argument("--init-motion", type=Path, help="first pose from a frame of a .bvh/.amc motion")
    parser.add_argument("--floor", type=_floor_height, default=0.0, metavar="Z|none",
                        help="keep joints above this floor height (m; default 0: the calibration's world floor): "
                             "a penalty, then the estimate lifted onto it; none: no floor")
    parser.add_argument("--person", type=_floor_point, metavar="X,Y",
                        help="without a first pose: track the person nearest this floor point (metres; default: "
                             "the largest in the visual hull of frame 0)")
    parser.add_argument("--asf", type=Path, help="the ASF skeleton of an --init-motion .amc")
    parser.add_argument("--width", type=int,
                        help="track at this image width (cameras and silhouettes scaled; default: the images' own "
                             "up to 640×480's pixel count, larger ones scaled down to it)")
    parser.add_argument("--preset", choices=preset_names(), default="HPF+LocalOpt", help="filter (default %(default)s)")
    parser.add_argument("--config", type=Path, help="TOML filter configuration (overrides --preset)")
    parser.add_argument("--evaluations", type=int,
                        help="likelihood evaluations per frame, E (default: the preset's 3500); the +LocalOpt "
                             "presets spend E + 300, of which the local optimisation takes 2/7 of E, at least 300 "
                             "(at 3500: the particle layers 2800, the local optimisation 1000)")
    parser.add_argument("--renderer", choices=("capsule", "fast", "blender"), default="capsule",
                        help="model renderer: limb capsules (quickest), the body mesh through the fast OpenGL "
                             "backend, or Blender Workbench (default %(default)s)")
    parser.add_argument("--workers", type=int, default=max(0, (os.cpu_count() or 1) - 1),
                        help="extra processes sharing the views of the fast backend (default: one per extra core, "
                             "%(default)s here)")
    parser.add_argument("--mirror-share", type=float, default=0.0,
                        help="share of particles with swapped left/right limbs (hierarchical presets; default 0)")
    parser.add_argument("--velocity-share", type=float, default=0.0,
                        help="share of particles predicted with constant velocity (0.8 × the last displacement) "
                             "beside the zero-velocity diffusion (default 0)")
    parser.add_argument("--widen-ratio", type=float, default=0.0,
                        help="filter a frame again with twice the diffusion when its fit is over this × the recent "
                             "fit, keeping the better (e.g. 1.1; default 0: off)")
    parser.add_argument("--turn-share", type=float, default=0.0,
                        help="share of the global layer's particles given the front/back reflection of their pose "
                             "(a 180° turn with the limbs swapped; default 0)")
    parser.add_argument("--no-recovery", action="store_true",
                        help="do not re-initialise a lost track (on by default with 3 or more cameras): a frame "
                             "whose estimate costs over 1.5 × the median of the last 10, has over 40 %% of its joints "
                             "outside the visual hull or a layer's survival below 0.02 is lost, and the next frame "
                             "restarts from the hull as the automatic first pose; flagged for review, listed in "
                             "summary.json")
    parser.add_argument("--estimate-lengths", action="store_true",
                        help="estimate bone lengths on the first frame, starting from the given ones "
                             "(--init-motion's retargeted lengths, the --armature's, the --body's) or the default "
                             "body's")
    parser.add_argument("--estimate-shape", action="store_true",
                        help="fit the body to the subject before tracking. With a mesh renderer (--renderer fast "
                             "or blender) its surface: every vertex moved along its normal onto the first frame's "
                             "silhouette outlines at the first pose (summary.json 'surface_offsets_mm', track.npz "
                             "'surface'; the fitted body is written to OUT/body.npz, for track --body on the "
                             "subject's other takes). With capsules their widths (torso width and depth, head, "
                             "upper arms, forearms, thighs, shins; factors of the body's own, 0.5-1.6) from the "
                             "silhouettes of the first 5 frames jointly, at the first pose and then at those "
                             "frames' tracked poses (summary.json and track.npz 'widths'). With --estimate-lengths "
                             "the bone lengths are estimated first (with the widths, for capsules)")
    parser.add_argument("--body", type=Path, help="the tracker's body: a rigged character (rig --body output); "
                                                  "needs a mesh renderer")
    parser.add_argument("--checkpoint-every", type=int, default=10, help="frames between checkpoints (default 10)")
    parser.add_argument("--rgb", type=Path, help="RGB footage for the part detector of the DD-HPF presets: one folder "
                                                 "or video per camera (default: --footage, or the synth composites)")
    parser.add_argument("--detector", choices=DETECTORS, default="skin",
                        help="part detector of the DD-HPF presets: skin colour (--skin-model) or 2D keypoints, "
                             "triangulated over the views: those of --keypoints, else MediaPipe Pose on the footage "
                             "(needs pip install \"articula[keypoints]\"); default %(default)s")
    parser.add_argument("--keypoints", type=Path, metavar="FILE.npz",
                        help="2D keypoints per frame and camera (a keypoint file, e.g. the keypoints command's): "
                             "a keypoint term in the likelihood (--keypoint-weight), the first pose when none is "
                             "given, recovery when lost, and the candidates of --detector keypoints")
    parser.add_argument("--keypoint-weight", type=float, metavar="W",
                        help="weight of the keypoint term beside the silhouettes (default with --keypoints: "
                             f"{KEYPOINT_WEIGHT:g}; 0 keeps the keypoints for the first pose, recovery and the "
                             "detector only)")
    parser.add_argument("--skin-model", type=Path, help="skin colour model of the part detector (train-skin output)")
    parser.add_argument("--skin-train", type=Path,
                        help="train the skin colour model on this synth folder (saved as skin_colour.npz in --out)")
    parser.set_defaults(handler=run, command_parser=parser)

    skin = subparsers.add_parser(
        "train-skin", help="train the skin colour model of the DD-HPF part detector (Jones & Rehg histograms)",
        description="Learn skin and non-skin RGB histograms from synthetic takes (their composite footage, labelled "
                    "by the flat skin colour of the rgb renders) and/or frames you marked: --images DIR with a mask "
                    "of the same name in --masks DIR (255 = skin, 0 = not skin, other values unlabelled).")
    skin.add_argument("--out", type=OutputFile, required=True, help="model file to write (.npz)")
    skin.add_argument("--synth", type=Path, action="append", default=[], help="a synth folder (repeatable)")
    skin.add_argument("--images", type=Path, help="folder of marked frames")
    skin.add_argument("--masks", type=Path, help="folder of their masks")
    skin.add_argument("--every", type=int, default=5, help="use every N-th synthetic frame (default 5)")
    skin.add_argument("--base", type=Path, help="add to this model instead of starting empty")
    skin.set_defaults(handler=train_skin, command_parser=skin)


def train_skin(args, parser):
    from addon.tracking.skin_colour import train_skin_model

    if not args.synth and not args.images:
        parser.error("give --synth and/or --images with --masks")
    if args.images and not args.masks:
        parser.error("--images needs --masks")
    model, path = train_skin_model(args.out, args.synth, args.images, args.masks, every=args.every, base=args.base,
                                   progress=progress)
    progress(f"{int(model.skin.sum())} skin and {int(model.nonskin.sum())} other pixels; wrote {path}")
    return 0


def _detector(args, rig, config, frames, keypoints=None):
    """The multi-view part detector of the detector-driven presets (None for the others)."""
    if not config.detector_driven:
        return None
    from addon.body.errors import InputError
    from addon.tracking.run import part_detector
    from addon.tracking.skin_colour import train_from_synth

    if args.detector == "keypoints" and keypoints is not None:
        return part_detector(config, rig, None, frames=frames, kind="keypoints", keypoints=keypoints)
    if args.detector == "keypoints":
        model = None
    elif args.skin_model:
        model = args.skin_model
    elif args.skin_train:
        model = train_from_synth(args.skin_train)
        progress(f"trained the skin colour model on {args.skin_train}; wrote {model.save(args.out / 'skin_colour.npz')}")
    else:
        raise InputError("the detector-driven presets need a skin colour model: --skin-model or --skin-train",
                         source="track")
    footage = args.rgb or args.footage
    if footage:
        return part_detector(config, rig, model, footage, frames=frames, kind=args.detector)
    if args.synth:
        return part_detector(config, rig, model, sources=[args.synth / name / "composite" for name in rig.names],
                             frames=frames, kind=args.detector)
    raise InputError("the detector-driven presets need RGB footage: --rgb, --footage or --synth", source="track")


def _views(args, parser, scene, rig):
    """Silhouettes T×C×H×W of the chosen inputs at ``rig``'s sizes: a synth take, silhouette or
    footage folders, or the footage attached to the scene's cameras."""
    from addon.blender.tracking import scene_views
    from addon.tracking.observations import silhouette_views

    if args.synth or args.silhouettes:
        return silhouette_views(args.synth or args.silhouettes, rig)
    if scene is None:
        parser.error("give --synth, --silhouettes, --footage, or a .blend whose cameras carry footage")
    return scene_views(scene, rig)


def _initial_pose(args, parser, skeleton, lengths, armature, truth):
    """``(pose or None, skeleton, bone lengths or None)``: a retargeted ``--init-motion`` brings the
    source's proportions (its subject skeleton and bone lengths), kept for tracking."""
    from addon.body.pose_files import motion_body, read_pose_file

    if args.init_pose:
        return read_pose_file(args.init_pose, args.init_frame), skeleton, lengths
    if args.init_motion:
        return motion_body(args.init_motion, skeleton, args.init_frame, asf_of(args.init_motion, args.asf, parser))
    if armature is not None:
        from addon.blender.armature import read_pose

        return read_pose(armature), skeleton, lengths
    if truth is not None:
        return truth.poses[0], skeleton, lengths
    return None, skeleton, lengths  # estimated from the silhouettes


def _first_pose_from_silhouettes(args, skeleton, rig, silhouettes, lengths):
    """The automatic first pose (addon.tracking.first_pose) and, with several people in the capture
    area, every frame's silhouettes reduced to the chosen one; its summary (returned too) in OUT/first_pose.json."""
    import json

    from addon.body.fileio import write_text_atomic
    from addon.tracking.first_pose import estimate_first_pose
    from addon.tracking.hull import follow_person
    from addon.tracking.presets import preset
    from addon.tracking.render import CapsuleRenderer

    progress("no first pose given: estimating it from the visual hull of frame 0")
    found = estimate_first_pose(silhouettes[0], rig, skeleton, CapsuleRenderer(skeleton, rig),
                                preset("HPF", skeleton, evaluations=2500), near=args.person, seed=args.seed)
    s = found.summary
    progress(f"first pose: person {s['component']} of {s['people_found']} at ({s['centre_m'][0]:.2f}, "
             f"{s['centre_m'][1]:.2f}) m, {s['height_m']:.2f} m tall, facing {s['heading_deg']:.0f}°, cost {s['cost']:.3f}")
    if s["people_found"] > 1 or args.person is not None:
        silhouettes, _ = follow_person(silhouettes, rig, s["centre_m"], progress=lambda done, total: progress(
            f"other people masked out: {done}/{total} frames"))
    write_text_atomic(args.out / "first_pose.json", json.dumps({**s, "pose": found.pose.tolist(),
                                                                 "bone_lengths": found.bone_lengths.tolist()}, indent=1))
    return found.pose, lengths if lengths is not None else found.bone_lengths, silhouettes, s


def _first_pose_from_keypoints(args, skeleton, rig, silhouettes, lengths, keypoints, weight):
    """The first pose from frame 0's keypoints (addon.tracking.first_pose.keypoint_first_pose); its
    summary (returned too) in OUT/first_pose.json."""
    import json

    from addon.body.fileio import write_text_atomic
    from addon.tracking.first_pose import KEYPOINT_LENGTH_FRAMES, keypoint_first_pose
    from addon.tracking.presets import preset
    from addon.tracking.render import CapsuleRenderer

    sizing = "the given bone lengths" if lengths is not None else \
        f"the body's size over the first {min(KEYPOINT_LENGTH_FRAMES, len(keypoints))} frames"
    progress(f"no first pose given: fitting it to the triangulated keypoints of frame 0 ({sizing})")
    found = keypoint_first_pose(*keypoints[0], silhouettes[0], rig, skeleton, CapsuleRenderer(skeleton, rig),
                                preset("HPF", skeleton, evaluations=2500), bone_lengths=lengths, seed=args.seed,
                                weight=weight, floor=args.floor,
                                length_frames=[keypoints[t] for t in range(min(KEYPOINT_LENGTH_FRAMES, len(keypoints)))])
    s = found.summary
    progress(f"first pose: {len(s['joints_triangulated'])} joints triangulated, at ({s['centre_m'][0]:.2f}, "
             f"{s['centre_m'][1]:.2f}) m, facing {s['heading_deg']:.0f}°, {s['keypoint_error_mm']:.0f} mm from the "
             f"joints, cost {s['cost']:.3f}")
    found_pose = {**s, "pose": found.pose.tolist(), "bone_lengths": found.bone_lengths.tolist()}
    write_text_atomic(args.out / "first_pose.json", json.dumps(found_pose, indent=1))
    return found.pose, lengths if lengths is not None else found.bone_lengths, s


def _tracking_width(args, rig, progress):
    """``--width``, else the default for ``rig``'s images (:func:`addon.tracking.run.default_tracking_width`), said."""
    from addon.tracking.run import TRACKING_PIXELS, default_tracking_width

    if args.width:
        return args.width
    width = default_tracking_width(rig)
    if width:
        largest = max(rig, key=lambda camera: camera.width * camera.height)
        progress(f"tracking at width {width} (images of {largest.width}×{largest.height} scaled to at most "
                 f"{TRACKING_PIXELS} pixels; --width to choose)")
    return width


def _renderer(kind):
    """The renderer option as :func:`addon.tracking.run.build_run` takes it: Blender's Workbench is opened here."""
    if kind != "blender":
        return kind
    from addon.blender.render_backend import workbench_backend

    return workbench_backend()


def run(args, parser):
    import numpy as np

    from addon.blender import commands
    from addon.blender.armature import body_model_from_armature
    from addon.blender.cameras import rig_from_blender
    from addon.blender.tracking import save_track_blend
    from addon.body.skeleton import default_skeleton
    from addon.tracking.likelihood import KEYPOINT_WEIGHT
    from addon.tracking.observations import footage_views, resolved_method
    from addon.tracking.recovery import Recovery, mask_reasons
    from addon.tracking.run import (
        RunSettings,
        build_run,
        filter_config,
        read_keypoints,
        read_rig,
        scaled_rig,
    )
    from addon.tracking.synth import read_ground_truth
    from addon.tracking.track import write_outputs

    start = time.perf_counter()
    if args.keypoint_weight is not None and (args.keypoint_weight < 0 or not np.isfinite(args.keypoint_weight)):
        parser.error(f"--keypoint-weight must be a number ≥ 0, got {args.keypoint_weight}")
    person_masks = bool(args.footage) and resolved_method(args.subtraction) == "person"  # they give keypoints too
    if args.keypoint_weight and not args.keypoints and not person_masks:
        parser.error("--keypoint-weight needs --keypoints FILE.npz (or --footage with --subtraction person)")
    scene = commands.open_blend(args.blend) if args.blend else commands.current_scene(fresh_unless_open=True)
    armature = commands.find_armature(args.armature, scene) if args.armature else None
    skeleton, lengths = body_model_from_armature(armature) if armature else (default_skeleton(), None)
    body_mesh = None
    if args.body:
        if args.renderer == "capsule":
            parser.error("--body needs a mesh renderer: --renderer fast or blender")
        from addon.body.tracker_body import load_tracker_body

        skeleton, lengths, body_mesh = load_tracker_body(args.body)
    truth = read_ground_truth(args.synth) if args.synth else None
    if args.footage:  # checked against the calibration, then decoded frame by frame: only --frames of them
        if not args.calibration and scene is None:
            parser.error("--footage needs --calibration (or a .blend with the cameras)")
        stage = "person masks" if person_masks else "background subtraction"
        calibrated = read_rig(args.calibration, units=args.calibration_units) if args.calibration \
            else rig_from_blender(scene)
        width = _tracking_width(args, calibrated, progress)
        silhouettes, rig, flags = footage_views(
            args.footage, calibrated, args.backgrounds, args.subtraction, args.frames, args.size_policy, width,
            progress=lambda camera, done, total: progress(f"{camera}: {stage} {done}/{total} frames"),
            keypoints_path=args.out / "keypoints.npz")
        for camera, why in flags.items():
            progress(f"{camera} left out of tracking: {why} (see its silhouettes: the silhouettes command)")
        if person_masks and args.keypoints is None:
            args.keypoints = args.out / "keypoints.npz"  # the target person's joints, found with the masks
    else:
        calibrated = read_rig(args.calibration, args.synth, None, args.calibration_units) \
            if args.synth or args.calibration else rig_from_blender(scene)
        rig = scaled_rig(calibrated, _tracking_width(args, calibrated, progress))
        silhouettes = _views(args, parser, scene, rig)
        if args.frames:
            silhouettes = silhouettes[:args.frames]
    progress(f"{len(silhouettes)} frames × {len(rig)} cameras ({rig[0].width}×{rig[0].height})")
    keypoints, weight = None, 0.0
    if args.keypoints:
        keypoints = read_keypoints(args.keypoints, rig, len(silhouettes))
        weight = KEYPOINT_WEIGHT if args.keypoint_weight is None else args.keypoint_weight
        progress(f"keypoints of {len(keypoints)} frames from {args.keypoints} "
                 f"({keypoints.detector or 'unnamed detector'}), keypoint term weight {weight:g}")
    if body_mesh is None:
        pose, skeleton, lengths = _initial_pose(args, parser, skeleton, lengths, armature, truth)
    else:  # the character's fitted proportions stay: its mesh is bound at them
        pose = _initial_pose(args, parser, skeleton, lengths, armature, truth)[0]
    config = filter_config(skeleton, args.preset, args.evaluations, args.mirror_share, args.config,
                           args.velocity_share, args.widen_ratio, args.turn_share)
    first = None
    if pose is None and keypoints is not None:
        pose, found_lengths, first = _first_pose_from_keypoints(args, skeleton, rig, silhouettes, lengths, keypoints,
                                                                weight)
        lengths = found_lengths if body_mesh is None else lengths
    elif pose is None:
        pose, found_lengths, silhouettes, first = _first_pose_from_silhouettes(args, skeleton, rig, silhouettes,
                                                                               lengths)
        lengths = found_lengths if body_mesh is None else lengths
    args.out.mkdir(parents=True, exist_ok=True)
    detector = _detector(args, rig, config, len(silhouettes), keypoints)
    settings = RunSettings(config, seed=args.seed, estimate_lengths=args.estimate_lengths,
                           estimate_shape=args.estimate_shape, out_dir=args.out,
                           checkpoint_every=args.checkpoint_every, floor=args.floor,
                           recovery=None if args.no_recovery or len(rig) < 3 else Recovery(),
                           keypoints=keypoints, keypoint_weight=weight)
    tracking = build_run(rig, silhouettes, skeleton, pose, settings, bone_lengths=lengths,
                         renderer=_renderer(args.renderer), workers=args.workers, detector=detector,
                         body_mesh=body_mesh)

    def report(done, total, result):
        t = done - 1
        line = (f"frame {done}/{total}: {result.seconds[t]:.2f} s, survival {result.survival[t].min():.2f}–"
                f"{result.survival[t].max():.2f}, spread {result.spread_mm[t].mean():.0f} mm")
        if truth is not None:
            error = np.linalg.norm(result.joint_positions[t] - truth.joint_positions[t], axis=-1).mean() * 1000
            line += f", error {error:.0f} mm"
        if not result.observed[t]:
            line += " (no foreground: prediction kept)"
        if result.lost is not None and result.attempted[t]:
            line += " (re-initialised from the visual hull)" if result.recovered[t] else \
                " (the visual hull's pose did no better: track kept)"
        if result.lost is not None and result.lost[t]:
            line += f" (lost: {', '.join(mask_reasons(result.lost[t]))})"
        if result.bimodal[t]:
            line += f" (bimodal: {result.mirrored_mass[t]:.0%} of the weight on swapped limbs)"
        if result.notes is not None:
            line += f", {int(np.isfinite(result.candidates[t, :, 0]).sum())} part candidates"
            if result.notes[t]:
                line += f" ({result.notes[t]})"
        progress(line)

    with tracking:
        result = tracking.track(progress=report)
    fps = float(truth.fps) if truth is not None else commands.scene_fps(scene)
    extra = {} if first is None else {"first_pose": first}  # the summary says how the first pose was found
    if keypoints is not None:  # and which keypoints were fused
        extra["keypoints"] = {"file": str(args.keypoints), "detector": keypoints.detector, "weight": weight}
    paths = write_outputs(result, skeleton, args.out, fps=fps, summary_extra=extra or None)
    body = tracking.write_fitted_body(result)
    if body is not None:
        paths["body"] = body
    for name, path in paths.items():
        progress(f"wrote {path}" + (" (the fitted body: track --body it for this subject's other takes)"
                                    if name == "body" else ""))
    if truth is not None:
        errors = np.linalg.norm(result.joint_positions - truth.joint_positions[:len(result.poses)], axis=-1) * 1000
        progress(f"mean joint error {errors.mean():.1f} ± {errors.mean(axis=1).std():.1f} mm over {result.frames} frames")
    if not args.no_blend:
        obj, blend = save_track_blend(args.out / "track.blend", result, skeleton, armature, scene.frame_start)
        progress(f"baked {result.frames} frames on {obj.name!r}; wrote {blend}")
    progress(f"done in {time.perf_counter() - start:.1f} s ({result.seconds.mean():.2f} s/frame, "
             f"{result.evaluations.mean():.0f} evaluations/frame)")
    return 0
