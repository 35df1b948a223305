"""The demo: the whole pipeline on the embedded default body, into one annotated .blend and a report.

:func:`run_demo` synthesises the multi-action take (:func:`addon.blender.footage.build_synthetic_scene`),
tracks it from the cameras' footage onto the scene's armature (:class:`addon.blender.tracking.TrackJob`,
as the Track button), trains an action recogniser on a separate procedural take kept in the scene
"Training take" with its ``action:<label>`` markers (:func:`addon.blender.recognition.train_from_timeline`,
as Train Actions), labels the tracked motion (:func:`~addon.blender.recognition.recognise_armature`,
as Recognise Actions), segments it into behaviours (:func:`addon.blender.segmentation.segment_armature`,
as Segment Behaviours), saves the .blend and writes the HTML report (:func:`addon.reports.html.write_report`),
which opens with the contact sheet of the tracked body over the footage; ``overlays/`` holds that sheet
and one overlay video per camera.
The ground-truth motion stays in the file as the action "ground truth"; its markers are the bare
action names, the recognised ones ``action:<label>``, the behaviours ``Behaviour B<n>``.
"""

import json
import time
from pathlib import Path

import bpy
import numpy as np
from sklearn.metrics import adjusted_rand_score

from ..body.errors import InputError
from ..body.fileio import write_text_atomic
from ..body.intervals import intervals_from_labels, intervals_to_dicts
from ..body.procedural import sequence
from ..body.skeleton import default_skeleton
from ..recognition.datasets import tracked_motion_noise
from ..recognition.evaluation import class_average_accuracy, overall_accuracy
from ..recognition.features import FeatureSpec
from ..segmentation.pipeline import SegmentationSettings, settings_dict
from ..tracking.keypoints import write_simulated_keypoints
from ..tracking.likelihood import KEYPOINT_WEIGHT
from ..tracking.review import REASONS
from ..tracking.synth import read_ground_truth
from . import armature, commands, footage, recognition, segmentation, timeline
from .tracking import REVIEW_PROP, TrackJob

TRAINING_SEGMENTS = (("wave", 50), ("crouch", 55), ("walk", 60), ("punch", 45), ("jump", 50),
                     ("walk", 50), ("jump", 45), ("crouch", 50), ("wave", 45), ("punch", 50))
TRAINING_SCENE = "Training take"
# HPF+LocalOpt at 800 with the (simulated) keypoints fused: on the demo's take (seed 0, quiet 2-core VM) 34.0 mm
# in 2 min 42 s for the whole demo (900: 31.6 mm in 3 min 13 s); silhouettes alone at 900: 84.9 mm in 2 min 33 s,
# against 124 mm for HPF at 600 (HPF+LocalOpt at 600: 97.2 mm; at 1500: 65.2 mm, 4 min)
DEMO_PRESET, DEMO_EVALUATIONS = "HPF+LocalOpt", 800
# Joint positions of the limb ends, elbows and knees: on tracked motion they beat the joint angles, whose
# twists silhouettes barely constrain (forest, 150-frame demo take: ≈0.5 of the frames right vs ≈0.3).
RECOGNITION_FEATURES = FeatureSpec(("positions",), ("head_top", "lelbow", "relbow", "lwrist", "rwrist", "lknee",
                                                    "rknee", "lankle", "rankle"))
# trained on the clean take and 8 copies with the tracker's errors as measured on the demo's tracked take
# (datasets.tracked_motion_noise; docs/recognition.md); m = 2 and τ ≤ 4: the delay vectors span at most
# 4 frames, so patches near the 1 s actions' boundaries mix less of the next action
RECOGNISER = {"method": "forest", "trees": 10, "patch_length": 9, "augment": 8, "m": 2, "max_delay": 4}
# the demo's actions last about a second: behaviours down to half a second (the default keeps 2 s)
SEGMENTATION = SegmentationSettings(min_behaviour_s=0.5)
MIN_FRAMES = 60
OVERLAY_EVERY = 15  # contact sheet rows: every 15th frame (ten rows for the 150-frame take)  # the forest needs its delay-embedded patch (≈40 frames here) inside the take


def build_training_take(scene, segments=TRAINING_SEGMENTS, fps=30.0, seed=1, name=TRAINING_SCENE):
    """A new scene ``name`` holding a labelled procedural take: an armature with the motion baked and a
    marker ``action:<label>`` per action (what Train Actions reads).  ``scene`` is the context scene the
    armature is built in before it moves over.  Returns ``(scene, armature)``."""
    skeleton = default_skeleton()
    rng = np.random.default_rng(seed)
    lengths = skeleton.default_lengths * rng.uniform(0.95, 1.05)
    poses, labels = sequence(skeleton, segments, fps=fps, rng=rng, bone_lengths=lengths)
    training = bpy.data.scenes.new(name)
    obj = armature.create_armature(skeleton, lengths, name="Training Body", collection=scene.collection)
    training.collection.objects.link(obj)
    scene.collection.objects.unlink(obj)
    armature.bake_poses(obj, poses, frame_start=1, action_name="training take")
    commands.set_frame_range(training, len(poses), fps)
    timeline.write_markers(training, intervals_from_labels(labels), frame_start=1, prefix=recognition.MARKER_PREFIX)
    return training, obj


def frame_agreement(truth_labels, intervals):
    """Per-frame accuracy and class-average accuracy of recognised intervals against the true labels,
    and the confusion matrix over the classes of both (rows: truth)."""
    truth = np.asarray(truth_labels).astype(str)
    predicted = np.full(len(truth), "", dtype=object)
    for iv in intervals:
        predicted[iv.start:min(iv.end, len(truth))] = iv.label
    predicted = predicted.astype(str)
    classes = sorted(set(truth) | (set(predicted) - {""}))
    index = {c: i for i, c in enumerate(classes)}
    confusion = np.zeros((len(classes), len(classes)), dtype=int)
    for t, p in zip(truth, predicted):
        if p:
            confusion[index[t], index[p]] += 1
    return {"classes": classes, "confusion": confusion.tolist(), "overall": overall_accuracy(truth, predicted),
            "class_average": class_average_accuracy(truth, predicted)}


def run_demo(out, frames=150, n_cameras=4, width=640, height=480, seed=0, previews=True, preset_name=DEMO_PRESET,
             evaluations=DEMO_EVALUATIONS, keypoints=True, progress=None):
    """Run the whole pipeline into folder ``out``; returns the summary (also ``demo_summary.json``).

    ``keypoints``: track with 2D keypoints fused (the keypoint term of issue 23), as a user with the
    keypoints extra does on real footage. The demo's renders are no footage for a learned detector
    (MediaPipe misses the plain default body), so its keypoints are *simulated* from the take's
    ground truth with the errors measured of MediaPipe (:class:`addon.tracking.keypoints.KeypointNoise`:
    pixel noise, a fixed offset per joint, whole-view left/right swaps, missed views and joints,
    outliers) and written to ``footage/keypoints.npz``; False tracks silhouettes alone."""
    report = progress or (lambda message: None)
    if frames < MIN_FRAMES:
        raise InputError(f"the demo needs at least {MIN_FRAMES} frames (recognition patches, segmentation windows), "
                         f"got {frames}", source="demo")
    out = Path(out)
    start = time.perf_counter()
    seconds = {}

    def stage(name, began):
        seconds[name] = round(time.perf_counter() - began, 2)

    scene = commands.reset_scene()
    segments = footage.demo_segments(frames)
    report(f"synthesising {' → '.join(name for name, _ in segments)} ({sum(n for _, n in segments)} frames) with "
           f"the default body through a {n_cameras}-camera ring")
    began = time.perf_counter()
    made = footage.build_synthetic_scene(out / "footage", segments=segments, n_cameras=n_cameras, width=width,
                                         height=height, seed=seed, progress=report, scene=scene)
    stage("synthesis", began)
    body = made["armature"]
    truth_joints = read_ground_truth(out / "footage").joint_positions

    track_dir = out / "track"
    (track_dir / "checkpoint.npz").unlink(missing_ok=True)  # the demo always starts afresh
    scene.frame_set(scene.frame_start)  # the armature's pose: the first frame's ground truth
    report(f"tracking {len(made['poses'])} frames with {preset_name} at {evaluations} evaluations per frame")
    began = time.perf_counter()
    keypoint_file = None
    if keypoints:
        keypoint_file = out / "footage" / "keypoints.npz"
        write_simulated_keypoints(out / "footage", keypoint_file, seed=seed)
        report(f"keypoints: simulated MediaPipe-like detections of the take ({keypoint_file.name}), fused with the "
               f"silhouettes at weight {KEYPOINT_WEIGHT:g}")
    job = TrackJob(scene, body, track_dir, preset_name=preset_name, evaluations=evaluations, seed=seed,
                   keypoints_file=keypoint_file)

    def tracked(done, total, result):
        if done % 10 == 0 or done == total:
            error = 1000 * np.linalg.norm(result.joint_positions[:done] - truth_joints[:done], axis=-1).mean()
            report(f"tracked {done}/{total} frames, mean joint error so far {error:.0f} mm")

    result = job.run(progress=tracked)
    job.finish(result)
    stage("tracking", began)
    errors = 1000 * np.linalg.norm(result.joint_positions - truth_joints, axis=-1)

    report("training the action recogniser on a separate procedural take (scene 'Training take')")
    began = time.perf_counter()
    training, trainee = build_training_take(scene, fps=made["summary"]["fps"], seed=seed + 1)
    model = out / "actions.npz"
    with _window_scene(training):  # frame changes animate the window's scene only
        classifier, _ = recognition.train_from_timeline(training, trainee, model, RECOGNISER["method"],
                                                        RECOGNITION_FEATURES, trees=RECOGNISER["trees"],
                                                        patch_length=RECOGNISER["patch_length"],
                                                        augment=RECOGNISER["augment"], m=RECOGNISER["m"],
                                                        max_delay=RECOGNISER["max_delay"],
                                                        noise=tracked_motion_noise(default_skeleton()))
    stage("training", began)
    report(f"recognising {', '.join(map(str, classifier.classes_))} on the tracked motion")
    began = time.perf_counter()
    actions = recognition.recognise_armature(scene, body, model)
    agreement = frame_agreement(made["labels"], actions)
    write_text_atomic(out / "recognition.json", json.dumps(
        {"intervals": intervals_to_dicts(actions), "fps": made["summary"]["fps"],
         "classes": [str(c) for c in classifier.classes_]}, indent=2))
    write_text_atomic(out / "recognition_evaluation.json", json.dumps(agreement, indent=2))
    stage("recognition", began)

    report("segmenting the tracked motion into behaviours")
    began = time.perf_counter()
    settings = SEGMENTATION
    behaviour_labels, behaviours, segmented = segmentation.segment_armature(body, settings=settings, scene=scene)
    write_text_atomic(out / "segmentation.json", json.dumps(
        {"armature": body.name, "n_behaviours": segmented.n_behaviours, "intervals": intervals_to_dicts(behaviours),
         "settings": settings_dict(settings), "hdp_runs": segmented.runs}, indent=1))
    stage("segmentation", began)

    blend = commands.save_blend(out / "demo.blend")
    report(f"wrote {blend}")
    began = time.perf_counter()
    preview_paths = commands.render_previews(out, made["cameras"]) if previews else []
    stage("previews", began)
    from ..reports.html import write_report

    report("drawing the tracked body over the footage: contact sheet and one overlay video per camera")
    began = time.perf_counter()
    page = write_report(out / "report.html", "Articula demo", track=track_dir, truth=out / "footage",
                        recognition=out / "recognition.json", evaluation=out / "recognition_evaluation.json",
                        segmentation=out / "segmentation.json",
                        overlay={"footage_dir": out / "footage", "rig": made["rig"], "renderer": "fast",
                                 "every": OVERLAY_EVERY, "videos_dir": out / "overlays"})
    stage("report", began)
    report(f"wrote {page}")
    flagged = {reason: len(body.get(REVIEW_PROP.format(reason), ())) for reason in REASONS}
    summary = {
        "blend": str(blend), "report": str(Path(page).resolve()), "frames": len(made["poses"]),
        "actions": [name for name, _ in segments], "footage": str((out / "footage").resolve()),
        "cameras": [c.name for c in made["cameras"]], "bones": len(body.pose.bones),
        "vertices": len(made["mesh"].data.vertices), "previews": [str(p) for p in preview_paths],
        "overlays": {"contact_sheet": str((out / "overlays" / "contact_sheet.png").resolve()),
                     "videos": {c.name: str((out / "overlays" / f"{c.name}.mp4").resolve()) for c in made["cameras"]}},
        "outputs": {"track": {k: str(Path(v).resolve()) for k, v in _track_files(track_dir).items()},
                    "model": str(model.resolve()), "recognition": str((out / "recognition.json").resolve()),
                    "recognition_evaluation": str((out / "recognition_evaluation.json").resolve()),
                    "segmentation": str((out / "segmentation.json").resolve())},
        "tracking": {"preset": preset_name, "evaluations_per_frame": evaluations,
                     "keypoints": f"simulated (MediaPipe-like errors), weight {KEYPOINT_WEIGHT:g}" if keypoints
                     else "none: silhouettes alone",
                     "mean_joint_error_mm": round(float(errors.mean()), 1),
                     "median_joint_error_mm": round(float(np.median(errors)), 1),
                     "mean_spread_mm": round(float(result.spread_mm.mean()), 1),
                     "seconds_per_frame": round(float(result.seconds.mean()), 3), "flagged_frames": flagged},
        "recognition": {"method": RECOGNISER["method"], "classes": agreement["classes"],
                        "training_frames": training.frame_end - training.frame_start + 1,
                        "frame_accuracy": round(agreement["overall"], 3),
                        "class_average_accuracy": round(agreement["class_average"], 3),
                        "intervals": len(actions)},
        "segmentation": {"behaviours": segmented.n_behaviours, "intervals": len(behaviours),
                         "adjusted_rand_index": round(float(adjusted_rand_score(made["labels"], behaviour_labels)), 3)},
        "stage_seconds": seconds, "seconds": round(time.perf_counter() - start, 2)}
    write_text_atomic(out / "demo_summary.json", json.dumps(summary, indent=2))
    return summary


def _track_files(track_dir):
    names = {"joints_csv": "joints.csv", "joints_json": "joints.json", "spread_csv": "spread.csv",
             "summary": "summary.json", "arrays": "track.npz", "checkpoint": "checkpoint.npz"}
    return {key: track_dir / name for key, name in names.items()}


class _window_scene:  # noqa: N801 - used like a function
    """Show ``scene`` in the window for a ``with`` block (Blender evaluates animation for that scene only)."""

    def __init__(self, scene):
        self.scene = scene

    def __enter__(self):
        self.window = bpy.context.window or next(iter(bpy.context.window_manager.windows), None)
        if self.window is None:
            raise InputError("no window to show the training scene in", source=self.scene.name)
        self.previous, self.window.scene = self.window.scene, self.scene
        return self

    def __exit__(self, *exc):
        self.window.scene = self.previous
        return False
