"""Model-mismatch benchmark (issue 18, item 5): a subject that is not the tracker's body.

The subject: CMU subject 13's captures (``../shared/data/mocap6/amc/13_29.amc`` with
``cmu_asf/13.asf``) retargeted onto the subject's skeleton, played by a body that is not the
tracker's (:data:`SUBJECTS`, each with a ``body()`` returning a :class:`SubjectBody`): by default
the MakeHuman base mesh of ``../shared/data/meshes`` rigged by the project's own rigging at two
sizes — another mesh, other joint centres and rest directions (:class:`RiggedSubject`); with
``--subjects small-slender,tall-broad`` two bodies generated from the tracker's own, of other
proportions and limb widths (the figures of earlier sessions).  The clips
(:data:`CLIPS`, 30 fps from the 120 fps capture): jumping jacks (a jump with fast arms), arm
circles (fast arms) and a torso twist (the front/back ambiguity).  Punches are not in the shared
captures (the *Box* action is in 14_06, which is not there).

Four cameras at 640×480 render clean and noisy silhouettes (eroded, blobs, a limb cut out now
and then; IoU to clean printed), tracked at ``--width``.  The tracker gets frame 0 only: the pose,
written as a BVH and read back through ``track --init-motion``'s path
(:func:`addon.body.pose_files.motion_body`: the retargeted pose and bone lengths).

Printed per preset and condition: MPJPE-12 (shoulders, elbows, wrists, hips, knees, ankles;
mm) mean ± std / median, the worst frame, the left/right swap rate, the first-frame error, the
Pearson correlation of the per-frame spread (the 12 joints' mean) with the error, r(spr), and of
the fit ratio (:func:`addon.tracking.review.fit_ratio`) with it, r(fit), the share of frames over
100 mm that are flagged for review (:func:`addon.tracking.review.track_flags`) and of those under
50 mm (false flags), the frames flagged (fl), those whose widened search was kept (wid), CPU
s/frame (this process and its children).  r(spr) is the spread including the competing hypotheses
(:mod:`addon.tracking.ambiguity`), r(pst) the posterior's own (the particles' spread alone).

With ``--seeds N`` every take is tracked with N seeds and the figures' spread over them is printed:
one seed's track of a take can be 50 mm off where the next one's is 100 (the twist, measured).

Run: .venv/bin/python benchmarks/bench_mismatch.py --quick            (development: 1 clip, 10 frames, 320 px)
     .venv/bin/python benchmarks/bench_mismatch.py --out bench_mismatch_out   (the full figures)
"""

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from bench_tracking import swapped_frames  # noqa: E402

from addon.body import mesh_fit  # noqa: E402
from addon.body.body_mesh import default_body_mesh  # noqa: E402
from addon.body.cameras import CameraRig, default_ring  # noqa: E402
from addon.body.motion_io import read_motion  # noqa: E402
from addon.body.motion_io.bvh import write_bvh  # noqa: E402
from addon.body.pose_files import motion_body, pose_within_limits  # noqa: E402
from addon.body.retarget import retarget  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.body.skinning import BodyMesh  # noqa: E402
from addon.body.tracker_body import decimate, tracker_body  # noqa: E402
from addon.tracking.filter import LayeredParticleFilter  # noqa: E402
from addon.tracking.likelihood import SilhouetteLikelihood  # noqa: E402
from addon.tracking.observations import load_views  # noqa: E402
from addon.tracking.presets import preset, with_motion  # noqa: E402
from addon.tracking.run import open_renderer  # noqa: E402
from addon.tracking.review import fit_ratio, track_flags  # noqa: E402
from addon.tracking.shape import SHAPE_FRAMES, WIDTH_NAMES  # noqa: E402
from addon.tracking.synth import Noise, synthesise  # noqa: E402
from addon.tracking.track import LENGTH_GROUPS, fitted_renderer, track  # noqa: E402

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CAPTURE, ASF = SHARED / "mocap6" / "amc" / "13_29.amc", SHARED / "cmu_asf" / "13.asf"
MAKEHUMAN = SHARED / "meshes" / "makehuman_base.obj"
MPJPE_JOINTS = ("lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist",
                "lhip", "rhip", "lknee", "rknee", "lankle", "rankle")
# clip name → (start, end) seconds of 13_29 (the mocap6 labels at 10 fps: JumpJack 0–3.9 s, Twist
# 3.9–10.1 s, ArmCircle 10.1–16.5 s)
CLIPS = {"jumping jacks": (0.5, 3.5), "arm circles": (10.5, 13.5), "twist": (5.0, 8.0)}
NOISE = Noise(erode=1, blobs=1.5, blob_radius=10.0, missing_limbs=0.1)
BAD_MM, GOOD_MM = 100.0, 50.0


@dataclass(frozen=True)
class Subject:
    """A body other than the tracker's, generated from its own: overall size, per-group length
    factors (of :data:`addon.tracking.track.LENGTH_GROUPS`) and limb / torso width factors."""

    size: float
    proportions: dict
    limb_width: float
    torso_width: float

    def widths(self):
        """Its width factors in :data:`addon.tracking.shape.WIDTH_NAMES` order, as :meth:`body`
        builds them on the default mesh: the torso (width and depth) at ``torso_width``, the rest at ``limb_width``."""
        return np.array([self.torso_width if name.startswith("torso") else self.limb_width for name in WIDTH_NAMES])

    def body(self):
        """The default skeleton at its lengths and proportions, the default mesh widened."""
        skeleton = default_skeleton()
        lengths = skeleton.default_lengths * self.size
        for group, joints in LENGTH_GROUPS:
            for joint in joints:
                lengths[skeleton.joint_index[joint]] *= self.proportions.get(group, 1.0)
        torso = {"pelvis", "spine", "neck"}
        mesh = _widened(default_body_mesh(skeleton, lengths), skeleton, lengths,
                        lambda bone: self.torso_width if bone in torso else self.limb_width)
        return SubjectBody(skeleton, lengths, mesh)


@dataclass(frozen=True)
class RiggedSubject:
    """Another character than the tracker's body: the MakeHuman base mesh (``../shared/data/meshes``),
    rigged by the project's own rigging (:func:`addon.body.mesh_fit.rig_mesh_data`: its own joint
    centres, rest directions and lengths, and automatic skin weights), scaled by ``size``."""

    size: float

    def widths(self):
        """None: unknown, it is not the default mesh widened."""

    def body(self):
        """The rigged character at ``size`` (mesh and lengths scaled alike), decimated for rendering."""
        v, f, groups = mesh_fit.read_obj(MAKEHUMAN)
        fit = mesh_fit.rig_mesh_data(v, f, face_groups=groups, source=str(MAKEHUMAN))
        mesh = decimate(fit.body_mesh, 12000)
        return SubjectBody(fit.skeleton, fit.bone_lengths * self.size,
                           replace(mesh, rest_vertices=mesh.rest_vertices * self.size))

    def tracker_body(self):
        """The same character as a user hands it to the tracker (``rig --body``, ``track --body``):
        :func:`addon.body.tracker_body.tracker_body`'s decimated mesh with part labels, at ``size``."""
        v, f, groups = mesh_fit.read_obj(MAKEHUMAN)
        fit = mesh_fit.rig_mesh_data(v, f, face_groups=groups, source=str(MAKEHUMAN))
        mesh = tracker_body(fit)
        return SubjectBody(fit.skeleton, fit.bone_lengths * self.size,
                           replace(mesh, rest_vertices=mesh.rest_vertices * self.size))


SUBJECTS = {"small-slender": Subject(0.92, {"thighs": 1.05, "shins": 1.04, "upper arms": 0.95}, 0.8, 0.9),
            "tall-broad": Subject(1.08, {"torso": 1.05, "thighs": 0.95, "forearms": 1.06}, 1.25, 1.15),
            "makehuman-small": RiggedSubject(0.94), "makehuman-tall": RiggedSubject(1.06)}
RIGGED = ("makehuman-small", "makehuman-tall")  # the default subjects: issue 18's (another mesh, rigged by us)


@dataclass
class SubjectBody:
    """What the benchmark renders: a skeleton with its bone lengths (J,) and a skinned mesh."""

    skeleton: object
    bone_lengths: np.ndarray
    mesh: BodyMesh


def _widened(mesh, skeleton, lengths, factors):
    """The mesh with every vertex moved away from its main bone's axis by that bone's width factor."""
    rest = skeleton.rest_positions(lengths)
    bone = np.argmax(mesh.weights, axis=1)
    joints = [skeleton.joint_index[b] for b in mesh.bone_names]
    heads = rest[joints][bone]
    tails = rest[[skeleton.children[j][0] for j in joints]][bone]
    axis = tails - heads
    t = np.clip(np.einsum("ij,ij->i", mesh.rest_vertices - heads, axis) / np.maximum((axis ** 2).sum(1), 1e-12), 0, 1)
    foot = heads + t[:, None] * axis
    scale = np.array([factors(name) for name in mesh.bone_names])[bone]
    return replace(mesh, rest_vertices=foot + (mesh.rest_vertices - foot) * scale[:, None])


def subject_poses(clip, subject_name, frames):
    """The subject's body and the clip's poses retargeted onto its skeleton, feet on the floor and
    within its limits: ``(poses T×D, body)``."""
    body = SUBJECTS[subject_name].body()
    motion = retarget(read_motion(CAPTURE, skeleton_path=ASF), body.skeleton)
    start = int(CLIPS[clip][0] * motion.fps)
    step = round(motion.fps / 30.0)
    end = min(int(CLIPS[clip][1] * motion.fps), start + step * frames)
    poses = on_the_floor(body.skeleton, motion.poses[start:end:step], motion.bone_lengths, body.bone_lengths)
    return body.skeleton.clip_to_limits(poses), body


def on_the_floor(skeleton, poses, source_lengths, lengths):
    """The poses with the root lowered or raised so the subject's feet are as high as the source's."""
    feet = [skeleton.joint_index[j] for j in ("lankle", "rankle", "ltoe", "rtoe")]
    source = skeleton.joint_positions(poses, source_lengths)[:, feet, 2].min(axis=1)
    own = skeleton.joint_positions(poses, lengths)[:, feet, 2].min(axis=1)
    poses = poses.copy()
    poses[:, 2] += source - own
    return poses


def make_take(folder, clip, subject_name, frames, seed):
    """Render the clip's clean and noisy takes (once; reused when present): ``(truth joints T×J×3, body, poses)``."""
    poses, body = subject_poses(clip, subject_name, frames)
    skeleton = body.skeleton
    if not (folder / "noisy" / "ground_truth.npz").exists():
        from addon.tracking.render import FastRenderer

        rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)
        renderer = FastRenderer()
        try:
            for kind, noise in (("clean", None), ("noisy", NOISE)):
                synthesise(folder / kind, poses, skeleton, body.mesh, rig, renderer, bone_lengths=body.bone_lengths,
                           noise=noise, seed=seed)
        finally:
            renderer.release()
    return skeleton.joint_positions(poses, body.bone_lengths), body, poses


def first_frame_motion(folder, body, pose):
    """Frame 0 as a BVH, read back as ``track --init-motion`` reads it: ``(pose, skeleton, lengths)``."""
    path = folder / "frame0.bvh"
    write_bvh(path, body.skeleton, pose[None], bone_lengths=body.bone_lengths)
    return motion_body(path, default_skeleton())


def truth_on_tracker(folder, body, poses):
    """The clip's poses as the tracker's skeleton takes them (T×D): every frame written as a BVH and read
    back as the first pose is (:func:`first_frame_motion`), each within the joint limits."""
    path = folder / "clip.bvh"
    write_bvh(path, body.skeleton, poses, bone_lengths=body.bone_lengths)
    motion = retarget(read_motion(path), default_skeleton())
    return np.array([pose_within_limits(motion.skeleton, pose, motion.bone_lengths, joints)
                     for pose, joints in zip(motion.poses, motion.joint_positions)])


LONG_SEARCH = 3000  # evaluations of the diagnosis' local search from each estimate


def search_or_model(result, truth_poses, silhouettes, skeleton, rig, draw, config):
    """Per frame, the whole-image costs of the estimate, of the true pose and of the pose a long local
    search (:data:`LONG_SEARCH` evaluations of the filter's own) reaches from the estimate, all drawn by
    the body the run tracked with (its fitted widths or surface), and that pose's joints: where the
    truth costs less the search missed it; where the long search goes below the truth's cost without
    coming nearer to it, the model's optimum lies elsewhere.  ``(costs T×3, joints T×J×3)``."""
    draw = fitted_renderer(draw, result)
    engine = LayeredParticleFilter(replace(config, local_opt_evaluations=LONG_SEARCH), skeleton.lower, skeleton.upper)
    costs, searched = [], []
    for t in range(len(truth_poses)):
        likelihood = SilhouetteLikelihood(silhouettes[t], skeleton, result.bone_lengths, draw, rig, floor=0.0)
        pose, _ = engine.local_optimisation(result.poses[t], likelihood)
        costs.append(likelihood.cost(np.stack([result.poses[t], truth_poses[t], pose])))
        searched.append(pose)
    return np.array(costs), skeleton.joint_positions(np.array(searched), result.bone_lengths)


def silhouette_iou(folder, rig):
    """Mean IoU of the noisy silhouettes to the clean ones."""
    clean = load_views({n: folder / "clean" / n / "silhouette" for n in rig.names}, rig)
    noisy = load_views({n: folder / "noisy" / n / "silhouette" for n in rig.names}, rig)
    inter = np.logical_and(clean, noisy).sum(axis=(2, 3))
    union = np.logical_or(clean, noisy).sum(axis=(2, 3))
    return float(np.mean(inter / np.maximum(union, 1)))


def cpu_seconds():
    """CPU seconds of this process and its finished children."""
    times = os.times()
    return time.process_time() + times.children_user + times.children_system


def run_case(folder, kind, truth, init, preset_name, width, evaluations, renderer, seed, options, shape_frames=0,
             body_mesh=None, truth_poses=None):
    """Track one take from its frame-0 pose; the figures of one row.  ``body_mesh``: the tracker's mesh
    (default: its own body's at the first pose's lengths); ``truth_poses`` (T×D on the tracker's
    skeleton) adds the estimate's cost against the truth's per frame (:func:`search_or_model`)."""
    pose, skeleton, lengths = init
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)
    rig = CameraRig([c.scaled(width, width * 3 // 4) for c in rig])
    silhouettes = load_views({n: folder / kind / n / "silhouette" for n in rig.names}, rig)
    config = with_motion(preset(preset_name, skeleton, evaluations, options["mirror_share"]),
                         options["velocity_share"], options["widen_ratio"], options["turn_share"],
                         options["velocity_damping"])
    draw, _, release = open_renderer(renderer, skeleton, rig, lengths, body_mesh=body_mesh)
    cpu = cpu_seconds()
    try:
        result = track(silhouettes, skeleton, rig, draw, pose, config, bone_lengths=lengths, seed=seed,
                       likelihood_options={"floor": 0.0}, estimate_shape=shape_frames > 0,
                       shape_frames=max(shape_frames, 1))
        cpu = (cpu_seconds() - cpu) / len(silhouettes)
        costs, searched = (None, None) if truth_poses is None else search_or_model(
            result, truth_poses, silhouettes, skeleton, rig, draw, config)
    finally:
        release()
    joints = [skeleton.joint_index[j] for j in MPJPE_JOINTS]
    error = 1000 * np.linalg.norm(result.joint_positions[:, joints] - truth[:, joints], axis=-1).mean(axis=1)
    spread = result.spread_mm[:, joints].mean(axis=1)
    posterior = (result.spread_mm if result.posterior_spread_mm is None else result.posterior_spread_mm)[:, joints]
    flags = track_flags(result)
    flagged = np.zeros(len(error), bool)
    for frames in flags.values():
        flagged[frames] = True
    bad, good = error > BAD_MM, error < GOOD_MM
    ratio = fit_ratio(result.fit, result.observed)
    given = 1000 * np.linalg.norm(skeleton.joint_positions(pose[None], lengths)[0, joints] - truth[0, joints], axis=-1)
    return {"take": kind, "preset": preset_name, "error_mm": error.round(1).tolist(), "given": float(given.mean()),
            "spread_mm": spread.round(1).tolist(), "mean": float(error.mean()), "std": float(error.std()),
            "median": float(np.median(error)), "worst": float(error.max()), "worst_frame": int(error.argmax()),
            "first": float(error[0]), "swap_rate": float(swapped_frames(skeleton, result.joint_positions, truth).mean()),
            "correlation": correlation(spread, error), "posterior_correlation": correlation(posterior.mean(axis=1), error),
            "fit_correlation": correlation(ratio, error),
            "fit_ratio": ratio.round(3).tolist(), "widened": int(result.widened.sum()),
            "flags": {reason: frames for reason, frames in flags.items() if frames},
            "bad_frames": int(bad.sum()), "bad_flagged": int((bad & flagged).sum()), "flagged": int(flagged.sum()),
            "good_frames": int(good.sum()), "good_flagged": int((good & flagged).sum()),
            "cpu_s_per_frame": cpu, "widths": None if result.widths is None else result.widths.round(3).tolist(),
            "costs": None if costs is None else costs.round(4).tolist(),
            "searched_error_mm": None if searched is None else (1000 * np.linalg.norm(
                searched[:, joints] - truth[:, joints], axis=-1).mean(axis=1)).round(1).tolist()}


def correlation(a, b):
    """Pearson's r of two per-frame series (0 where either is constant)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or a[ok].std() == 0 or b[ok].std() == 0:
        return 0.0
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def diagnosis(costs, error, searched_error):
    """The lines of :func:`search_or_model`'s costs (T×3: estimate, truth, long search) and errors (mm)."""
    missed = costs[:, 1] < costs[:, 0]
    below = costs[:, 2] < costs[:, 1]
    excess = 100 * (costs[:, 0] / np.maximum(costs[:, 1], 1e-12) - 1)
    return (f"the truth costs less than the estimate in {missed.sum()}/{len(missed)} frames (the estimate's cost "
            f"over the truth's: median {np.median(excess):+.1f} %, {excess.min():+.1f} … {excess.max():+.1f} %); a "
            f"{LONG_SEARCH}-evaluation local search from the estimate goes below the truth's cost in "
            f"{below.sum()}/{len(below)} frames, MPJPE {error.mean():.1f} → {searched_error.mean():.1f} mm "
            f"(frames it goes below: {error[below].mean() if below.any() else float('nan'):.1f} → "
            f"{searched_error[below].mean() if below.any() else float('nan'):.1f})")


def seed_spread(runs):
    """Mean ± sd over the tracking seeds of each seed's figures over every take (MPJPE mean, std and worst)."""
    seeds = sorted({r["seed"] for r in runs})
    errors = [np.concatenate([r["error_mm"] for r in runs if r["seed"] == seed]) for seed in seeds]
    figures = np.array([[e.mean(), e.std(), e.max()] for e in errors])
    mean, sd = figures.mean(axis=0), figures.std(axis=0)
    return (f"MPJPE mean {mean[0]:.1f} ± {sd[0]:.1f} (" + " ".join(f"{m:.1f}" for m in figures[:, 0]) + f"), "
            f"std {mean[1]:.1f} ± {sd[1]:.1f}, worst {mean[2]:.0f} ± {sd[2]:.0f} mm over seeds "
            f"{seeds[0]}–{seeds[-1]}")


def row(clip, subject, r):
    flagged = f"{r['bad_flagged']}/{r['bad_frames']}" if r["bad_frames"] else "–"
    false = f"{r['good_flagged']}/{r['good_frames']}" if r["good_frames"] else "–"
    return (f"{clip:14s} {subject:15s} {r['take']:6s} {r['preset']:13s} {r['mean']:6.1f} ± {r['std']:5.1f} / "
            f"{r['median']:5.1f}  {r['worst']:6.1f}@{r['worst_frame']:<3d} {100 * r['swap_rate']:5.1f} % "
            f"{r['first']:6.1f} {r['posterior_correlation']:6.2f} {r['correlation']:6.2f} {r['fit_correlation']:6.2f} "
            f"{flagged:>7s} {false:>7s} {r['flagged']:3d} {r['widened']:3d} {r['cpu_s_per_frame']:6.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_mismatch_out"))
    parser.add_argument("--quick", action="store_true",
                        help="development run: jumping jacks, the small subject, 10 frames, 320×240, noisy only")
    parser.add_argument("--frames", type=int, default=45)
    parser.add_argument("--width", type=int, default=320, help="tracking width (4:3; the takes are 640×480)")
    parser.add_argument("--evaluations", type=int, help="per frame (default: the preset's)")
    parser.add_argument("--presets", default="HPF+LocalOpt")
    parser.add_argument("--clips", default="jumping jacks,arm circles,twist")
    parser.add_argument("--subjects", default=",".join(RIGGED),
                        help=f"of {', '.join(SUBJECTS)} (default: the MakeHuman mesh of ../shared/data/meshes, "
                             "rigged, at two sizes; the others are the tracker's own body, generated)")
    parser.add_argument("--takes", default="clean,noisy")
    parser.add_argument("--renderer", choices=("capsule", "fast"), default="capsule")
    parser.add_argument("--mirror-share", type=float, default=0.0, help="swapped-limb hypotheses (share)")
    parser.add_argument("--velocity-share", type=float, default=0.0, help="constant-velocity particles (share)")
    parser.add_argument("--velocity-damping", type=float, default=0.8, help="of the last displacement")
    parser.add_argument("--widen-ratio", type=float, default=0.0, help="widened search above this fit ratio")
    parser.add_argument("--turn-share", type=float, default=0.0, help="front/back facing hypotheses (share)")
    parser.add_argument("--estimate-shape", action="store_true",
                        help="estimate the widths over the first frames (track --estimate-shape); prints them "
                             "against the subject's")
    parser.add_argument("--shape-frames", type=int, default=SHAPE_FRAMES, help="frames the shape is fitted over")
    parser.add_argument("--own-body", action="store_true",
                        help="track with the subject's own rigged character (track --body: its skeleton, lengths, "
                             "decimated mesh; the rigged subjects only, the fast renderer) from its own frame 0")
    parser.add_argument("--diagnose", action="store_true",
                        help="per take, cost the true poses (on the tracker's skeleton, drawn by the body tracked "
                             "with) against the estimates: does the search miss the truth, or does the model "
                             "prefer another pose?")
    parser.add_argument("--seed", type=int, default=0, help="the takes' noise and the first tracking seed")
    parser.add_argument("--seeds", type=int, default=1,
                        help="track every take with the tracking seeds seed … seed + N − 1 (the takes stay "
                             "those of --seed) and print the spread of the figures over them")
    args = parser.parse_args()
    if not (CAPTURE.exists() and ASF.exists() and MAKEHUMAN.exists()):
        print(f"skipped: the CMU capture {CAPTURE}, its skeleton {ASF} or the mesh {MAKEHUMAN} is absent")
        return 0
    if args.own_body and (args.renderer != "fast" or not all(
            isinstance(SUBJECTS[name.strip()], RiggedSubject) for name in args.subjects.split(","))):
        parser.error("--own-body needs --renderer fast and rigged subjects (" + ", ".join(RIGGED) + ")")
    if args.quick:
        args.frames, args.width, args.clips, args.takes = 10, 320, "jumping jacks", "noisy"
        args.subjects = RIGGED[0]
        args.out = args.out.with_name(args.out.name + "_quick")
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    options = {k: getattr(args, k) for k in ("mirror_share", "velocity_share", "velocity_damping", "widen_ratio",
                                             "turn_share")}
    results, start = [], time.perf_counter()
    own_note = ", tracked with the subject's own body" if args.own_body else ""
    print(f"{args.frames} frames at 30 fps, 4 cameras rendered at 640×480, tracked at {args.width}×"
          f"{args.width * 3 // 4}, {args.renderer} model, seed {args.seed}, {options}"
          f"{', shape estimated' if args.estimate_shape else ''}{own_note}; "
          "MPJPE-12 in mm")
    print(f"{'clip':14s} {'subject':15s} {'take':6s} {'preset':13s} {'mean ± std / median':>22s}  {'worst@frame':>10s} "
          f"{'swaps':>7s} {'first':>6s} {'r(pst)':>6s} {'r(spr)':>6s} {'r(fit)':>6s} {'>100 fl':>7s} {'<50 fl':>7s} "
          f"{'fl':>3s} {'wid':>3s} "
          f"{'cpu s':>6s}")
    for clip in [c.strip().replace("_", " ") for c in args.clips.split(",")]:
        for subject in [s.strip() for s in args.subjects.split(",")]:
            folder = args.out / (f"{clip}-{subject}-{args.frames}" + (f"-seed{args.seed}" if args.seed else "")).replace(
                " ", "_").replace(",", "")
            truth, body, poses = make_take(folder, clip, subject, args.frames, args.seed)
            init, body_mesh = first_frame_motion(folder, body, poses[0]), None
            truth_poses = truth_on_tracker(folder, body, poses) if args.diagnose and not args.own_body else None
            if args.own_body:
                own = SUBJECTS[subject].tracker_body()
                init, body_mesh = (poses[0], own.skeleton, own.bone_lengths), own.mesh
            for kind in [k.strip() for k in args.takes.split(",")]:
                for name, seed in [(name, seed) for name in presets for seed in range(args.seed, args.seed + args.seeds)]:
                    r = run_case(folder, kind, truth, init, name, args.width, args.evaluations, args.renderer,
                                 seed, options, args.shape_frames if args.estimate_shape else 0, body_mesh,
                                 truth_poses)
                    r |= {"clip": clip, "subject": subject, "seed": seed}
                    results.append(r)
                    print(row(clip, subject, r) + (f"  seed {seed}" if args.seeds > 1 else ""), flush=True)
                    if r["costs"] is not None:
                        print(f"{'':14s} " + diagnosis(np.array(r["costs"]), np.array(r["error_mm"]),
                                                       np.array(r["searched_error_mm"])))
                    truths = SUBJECTS[subject].widths()
                    if r["widths"] is not None:
                        print(f"{'':14s} widths " + ", ".join(
                            f"{n} {w:.2f}" + ("" if truths is None else f" ({t:.2f})")
                            for n, w, t in zip(WIDTH_NAMES, r["widths"], truths if truths is not None else r["widths"]))
                              + ("" if truths is None else " (subject's)"))
            if "noisy" in args.takes:
                rig = CameraRig([c.scaled(args.width, args.width * 3 // 4) for c in default_ring(
                    4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=640, height_px=480)])
                if "clean" in args.takes:
                    print(f"{'':14s} noisy silhouettes: IoU {silhouette_iou(folder, rig):.3f} to clean")
    for name in presets:
        noisy = [r for r in results if r["preset"] == name and r["take"] == "noisy"]
        if noisy:
            error = np.concatenate([r["error_mm"] for r in noisy])
            bad = sum(r["bad_frames"] for r in noisy)
            print(f"{name} over every noisy take: {error.mean():.1f} ± {error.std():.1f} / {np.median(error):.1f} mm, "
                  f"worst {error.max():.0f}, swaps {100 * np.mean([r['swap_rate'] for r in noisy]):.1f} %, given first "
                  f"pose {np.mean([r['given'] for r in noisy]):.1f}, first {np.mean([r['first'] for r in noisy]):.1f}, r(spread) {np.mean([r['correlation'] for r in noisy]):.2f}, "
                  f"r(fit) {np.mean([r['fit_correlation'] for r in noisy]):.2f}, "
                  f"r(posterior) {np.mean([r['posterior_correlation'] for r in noisy]):.2f}, "
                  f">100 mm flagged {sum(r['bad_flagged'] for r in noisy)}/{bad}, <50 mm flagged "
                  f"{sum(r['good_flagged'] for r in noisy)}/{sum(r['good_frames'] for r in noisy)}, "
                  f"{np.mean([r['cpu_s_per_frame'] for r in noisy]):.2f} CPU s/frame")
            if args.seeds > 1:
                print(f"{name} over the tracking seeds (every noisy take's frames per seed): " + seed_spread(noisy))
    args.out.mkdir(parents=True, exist_ok=True)
    name = "results-" + "-".join(f"{v:g}" for v in options.values()) + f"-{args.takes}-{args.clips}-{args.subjects}" + (
        f"-shape{args.shape_frames}" if args.estimate_shape else "") + ("-own" if args.own_body else "") + (
        f"-{args.renderer}-{args.width}-{args.frames}") + (f"-seeds{args.seed}-{args.seeds}" if args.seeds > 1 else "")
    path = args.out / (name.replace(" ", "_").replace(",", "_") + ".json")  # one file per set of runs
    path.write_text(json.dumps(results, indent=1))
    print(f"wrote {path} in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
