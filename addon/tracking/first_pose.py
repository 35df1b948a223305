"""The first pose from the silhouettes alone: where the person stands, how tall, which way they face.

A user has footage and a calibration, not a first-frame pose vector. From the first frame:

1. the visual hull (:mod:`addon.tracking.hull`) gives the people in the capture area; the one to
   track is the largest or the one nearest a point the user gives, and the others are masked out
   of every view;
2. the chosen component gives the position (its centroid over the floor), the height (its top
   over the floor: the bone lengths are the default body's scaled to it) and the floor;
3. standing hypotheses — arms hanging, five phases of a walk and the T-pose, turned to 12
   headings (30° apart: facing is ambiguous front/back in silhouettes, so both are in the set) —
   are scored with the filter's own likelihood (eq. 3.27);
4. the best few, of different headings, are refined by the layered filter on the first frame
   (the frame repeated: the annealed layers settle the limbs), and the lowest cost wins.

With 2D keypoints (issue 23, :func:`keypoint_first_pose`) the first frame's joints are
triangulated instead (:func:`addon.tracking.keypoints.triangulate`, once as seen and once with
left/right swaps undone by :func:`addon.tracking.keypoints.fix_swaps`, which can undo the wrong
view when only the front and back views tell left from right; the fit of lower cost is kept):
the body is scaled to their limb lengths, turned and placed onto the hips, shoulders and head
(least-squares rotation), its head, hands and feet put on theirs by IK
(:class:`addon.tracking.ik.ChainIK`, the swivel whose elbow or knee lands nearest the
triangulated one), every DOF then fitted to all the joints (bounded robust least squares), and
the result refined by the layered filter on silhouettes + keypoints.  Keypoints say
which side is left, so front and back need no hypotheses.  The hull path stays the default
without keypoints.

The summary says how the pose was found, for the run's summary.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..body.errors import InputError
from ..body.procedural import FEET, FOOT_CLEARANCE, walk
from .hull import choose_component, floor_height, keep_component, people_hull
from .likelihood import SilhouetteLikelihood

HEADINGS = np.deg2rad(np.arange(0, 360, 30))
MAX_TURN = np.deg2rad(75)
KEYPOINT_TORSO = ("lhip", "rhip", "lshoulder", "rshoulder", "head")  # the joints the body is turned onto
# the lengths the body is scaled to: thighs and shins (measured on simulated keypoints, the arms' short
# segments came out 10–30 % long from 3 cm of joint noise; the torso's length changes as it bends)
KEYPOINT_SEGMENTS = (("lhip", "lknee"), ("lknee", "lankle"), ("rhip", "rknee"), ("rknee", "rankle"))
HINGES = {"lhand": "lelbow", "rhand": "relbow", "lfoot": "lknee", "rfoot": "rknee", "head": None}
IK_SAMPLES = 64  # swivel samples per limb
IK_SWIVEL = 1.5  # radians: their spread
LENGTH_SCALES = (0.8, 1.25)
KEYPOINT_LENGTH_FRAMES = 10  # the first frames whose keypoints scale the body (keypoint_frames_scale)
FIT_SCALE = 0.05  # metres: the soft-L1 scale of the joint fit (a triangulated joint further off counts linearly)


@dataclass
class FirstPose:
    """An estimated first pose, its bone lengths, the tracked component and how it was found."""

    pose: np.ndarray
    bone_lengths: np.ndarray
    component: int
    summary: dict = field(default_factory=dict)


def standing_height(skeleton, bone_lengths):
    """Floor to head top of the body standing straight (the rest pose's vertical extent)."""
    rest = skeleton.rest_positions(bone_lengths)
    return float(rest[skeleton.joint_index["head_top"], 2] - rest[:, 2].min())


def standing_poses(skeleton, bone_lengths, centre, floor, headings=HEADINGS):
    """Hypotheses (N×D, heading fastest): standing with the arms hanging, five phases of a walk
    (legs apart either way, arms swinging) and the T-pose, at ``centre`` (x, y), feet on ``floor``,
    turned to each heading about the vertical."""
    gait = walk(skeleton, 30, bone_lengths=bone_lengths)[::6]
    gait[:, :3] = 0.0
    bases = [walk(skeleton, 1, amplitude=0.0, bone_lengths=bone_lengths)[0], *gait, skeleton.rest_pose()]
    feet = [skeleton.joint_index[name] for name in FEET]
    poses = []
    for base in bases:
        for heading in headings:
            pose = base.copy()
            turned = Rotation.from_rotvec([0.0, 0.0, heading]) * Rotation.from_rotvec(base[3:6])
            pose[3:6] = turned.as_rotvec()
            pose[:3] = 0.0
            joints = skeleton.joint_positions(pose[None], bone_lengths)[0]
            pose[0:2] = np.asarray(centre, dtype=float)[:2] - joints[0, :2]
            pose[2] = floor + FOOT_CLEARANCE - joints[feet, 2].min()
            poses.append(pose)
    return skeleton.clip_to_limits(np.array(poses))


def _hip_lines(skeleton, poses, bone_lengths):
    """Unit left-to-right hip directions over the floor (N×2) of poses (N×D): the facing, turned 90°."""
    joints = skeleton.joint_positions(poses, bone_lengths)
    line = joints[:, skeleton.joint_index["rhip"], :2] - joints[:, skeleton.joint_index["lhip"], :2]
    return line / np.maximum(np.linalg.norm(line, axis=1, keepdims=True), 1e-9)


def estimate_first_pose(silhouettes, rig, skeleton, renderer, config, near=None, refine_passes=5, keep=3, seed=0,
                        voxel=0.03, estimate_lengths=False, bone_lengths=None, floor=None, facing=None):
    """A :class:`FirstPose` from one frame's silhouettes (C×H×W) seen through ``rig``.

    ``renderer`` draws model silhouettes (the tracker's); ``config`` is the filter configuration
    used for the refinement (:func:`addon.tracking.presets.preset`), run over the frame
    ``refine_passes`` times per kept hypothesis (``estimate_lengths``: the lengths refined too,
    from the height-scaled default — off by default: on a walk take it moved the legs 10–30 cm
    off); ``near``: (x, y) of the person to
    track (default: the largest); ``bone_lengths``: keep these (a re-initialisation when lost,
    :mod:`addon.tracking.recovery`) instead of the default body scaled to the hull's height;
    ``floor``: its height when known (default: under the chosen component — wrong when the
    silhouettes cut the person in two); ``facing``: a pose (D,) whose facing to keep to — only the
    hypotheses turned less than :data:`MAX_TURN` from it (a re-initialisation: silhouettes leave front
    and back ambiguous, and a body does not turn round while lost for a few frames). Raises :class:`InputError` when no person is found.
    """
    from .track import track

    hull, found = people_hull(silhouettes, rig, voxel)
    k = choose_component(hull, near=near, candidates=found)
    person = hull.component(k)
    floor = floor_height(hull, k) if floor is None else float(floor)
    height = float(person[:, 2].max() - floor)
    if not 0.9 < height < 2.4:
        raise InputError(f"the tracked component is {height:.2f} m tall: not a standing person (check the "
                         "silhouettes' contact sheet, the calibration's units and its floor)", source="first pose")
    scale = height / standing_height(skeleton, skeleton.default_lengths)
    lengths = skeleton.default_lengths * scale if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
    own = keep_component(silhouettes, rig, hull, k)
    likelihood = SilhouetteLikelihood(own, skeleton, lengths, renderer, rig)
    centre = person[:, :2].mean(axis=0)
    hypotheses = standing_poses(skeleton, lengths, centre, floor)
    headings = np.tile(HEADINGS, len(hypotheses) // len(HEADINGS))
    if facing is not None:
        hips = _hip_lines(skeleton, np.vstack([np.asarray(facing, dtype=float)[None], hypotheses]), lengths)
        near_facing = hips[1:] @ hips[0] > np.cos(MAX_TURN)
        hypotheses, headings = hypotheses[near_facing], headings[near_facing]
    costs = likelihood.cost(hypotheses)
    chosen, used = [], set()
    for index in np.argsort(costs):  # the best few of different headings
        if headings[index] not in used:
            chosen.append(index)
            used.add(headings[index])
        if len(chosen) == keep:
            break
    refined = []
    for index in chosen:
        result = track(np.repeat(own[None], refine_passes, axis=0), skeleton, rig, renderer, hypotheses[index],
                       config, bone_lengths=lengths, seed=seed, estimate_lengths=estimate_lengths)
        fitted = result.bone_lengths[-1] if result.bone_lengths.ndim > 1 else result.bone_lengths
        cost = float(likelihood.cost_at_lengths(result.poses[-1][None], fitted)[0])
        refined.append((cost, result.poses[-1], index, fitted))
    cost, pose, index, lengths = min(refined, key=lambda item: item[0])
    summary = {
        "method": "visual hull, standing hypotheses scored by the likelihood, layered-filter refinement",
        "people_found": len(found), "component": int(k), "centre_m": [float(v) for v in centre],
        "floor_m": floor, "height_m": height, "length_scale": scale,
        "heading_deg": float(np.rad2deg(headings[index])), "hypotheses": len(hypotheses),
        "hypothesis_cost": float(costs[index]), "cost": cost,
        "refined": [{"heading_deg": float(np.rad2deg(headings[i])), "cost": c} for c, _, i, _ in refined],
    }
    return FirstPose(pose, lengths, int(k), summary)


def _rotation_onto(model, target):
    """The rotation (3×3) best taking centred points ``model`` onto centred ``target`` (N×3, Kabsch)."""
    U, _, Vt = np.linalg.svd(model.T @ target)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def keypoint_length_scale(skeleton, points):
    """The default body's scale (clipped to :data:`LENGTH_SCALES`) from triangulated :data:`JOINTS`
    (K×3, NaN unknown; or F×K×3, several frames pooled): the median ratio of the
    :data:`KEYPOINT_SEGMENTS` lengths; 1 when none is known."""
    from .keypoints import JOINT_INDEX, skeleton_keypoints

    rest = skeleton_keypoints(skeleton, skeleton.rest_positions(skeleton.default_lengths))
    points = np.asarray(points, dtype=float).reshape(-1, *rest.shape)
    ratios = []
    for a, b in KEYPOINT_SEGMENTS:
        i, j = JOINT_INDEX[a], JOINT_INDEX[b]
        seen = np.linalg.norm(points[:, i] - points[:, j], axis=1)
        ratios.extend(seen[np.isfinite(seen)] / np.linalg.norm(rest[i] - rest[j]))
    return float(np.clip(np.median(ratios), *LENGTH_SCALES)) if ratios else 1.0


def keypoint_frames_scale(skeleton, frames, rig):
    """:func:`keypoint_length_scale` over several frames' keypoints (``(pixels C×K×2, confidences C×K)``
    each), every frame triangulated with its swaps undone: one frame's four leg segments are noisy
    (measured on a real-like walk with simulated keypoints: 1.02–1.12 per frame for a true 1.05), their
    median over the first frames is not (1.05)."""
    from .keypoints import fix_swaps, triangulate

    source = "keypoints of the first frames"
    points = [triangulate(*fix_swaps(pixels, confidences, rig, source=source)[:2], rig, source=source)[0]
              for pixels, confidences in frames]
    return keypoint_length_scale(skeleton, np.array(points))


def fit_to_joints(skeleton, points, bone_lengths, seed=0):
    """A pose (D,) of the body at ``bone_lengths`` on triangulated :data:`JOINTS` (K×3, NaN unknown):
    standing with the arms hanging, turned and moved onto the torso joints, the head, hands and feet
    put on theirs by IK, then every DOF fitted to the known joints (:func:`_least_squares_fit`).
    An InputError when fewer than three torso joints (both hips among them) are known."""
    from .ik import ChainIK, effector_chain
    from .keypoints import JOINT_INDEX, PARTS, skeleton_keypoints

    known = np.isfinite(points).all(axis=1)
    torso = [JOINT_INDEX[n] for n in KEYPOINT_TORSO if known[JOINT_INDEX[n]]]
    if len(torso) < 3 or not known[[JOINT_INDEX["lhip"], JOINT_INDEX["rhip"]]].all():
        raise InputError(f"{int(known.sum())} joints triangulated, {len(torso)} of the torso's "
                         f"({', '.join(KEYPOINT_TORSO)}; both hips needed)", source="first pose from keypoints")
    pose = walk(skeleton, 1, amplitude=0.0, bone_lengths=bone_lengths)[0]
    pose[:6] = 0.0

    def keypoints_of(states):
        return skeleton_keypoints(skeleton, skeleton.joint_positions(np.atleast_2d(states), bone_lengths))

    model = keypoints_of(pose)[0, torso]
    turn = _rotation_onto(model - model.mean(axis=0), points[torso] - points[torso].mean(axis=0))
    pose[3:6] = Rotation.from_matrix(turn).as_rotvec()
    pose[:3] += np.mean(points[torso] - keypoints_of(pose)[0, torso], axis=0)
    rng = np.random.default_rng(seed)
    for name, hinge in HINGES.items():
        target = points[JOINT_INDEX[PARTS[name]]]
        if not np.isfinite(target).all():
            continue
        solver = ChainIK(skeleton, effector_chain(skeleton, name), bone_lengths, swivel_sigma=IK_SWIVEL)
        solved, ok = solver.solve(np.repeat(pose[None], IK_SAMPLES, axis=0), target, rng)
        if not ok.any():
            continue
        solved = solved[ok]
        best = 0
        if hinge is not None and known[JOINT_INDEX[hinge]]:
            hinges = keypoints_of(solved)[:, JOINT_INDEX[hinge]]
            best = int(np.argmin(np.linalg.norm(hinges - points[JOINT_INDEX[hinge]], axis=1)))
        pose = solved[best]
    return _least_squares_fit(skeleton, skeleton.clip_to_limits(pose[None])[0], points, bone_lengths)


def _least_squares_fit(skeleton, start, points, bone_lengths, step=1e-4):
    """The pose (D,) within the joint limits nearest ``start`` whose :data:`JOINTS` best match the known
    ``points`` (K×3): soft-L1 least squares (scale :data:`FIT_SCALE`), the Jacobian by finite
    differences of one batch of poses."""
    from scipy.optimize import least_squares

    from .keypoints import skeleton_keypoints

    known = np.isfinite(points).all(axis=1)
    lower, upper = skeleton.lower, skeleton.upper

    def keypoints_of(poses):
        return skeleton_keypoints(skeleton, skeleton.joint_positions(poses, bone_lengths))[:, known]

    def residuals(pose):
        return (keypoints_of(pose[None])[0] - points[known]).ravel()

    def jacobian(pose):
        offsets = np.where(pose + step <= upper, step, -step)
        moved = pose + np.diag(offsets)
        return ((keypoints_of(moved) - keypoints_of(pose[None])).reshape(len(pose), -1) / offsets[:, None]).T

    start = np.clip(start, lower + 1e-9, upper - 1e-9)
    fit = least_squares(residuals, start, jac=jacobian, bounds=(lower, upper), loss="soft_l1", f_scale=FIT_SCALE,
                        max_nfev=200)
    return skeleton.clip_to_limits(fit.x[None])[0]


def keypoint_first_pose(pixels, confidences, silhouettes, rig, skeleton, renderer, config, bone_lengths=None,
                        refine_passes=5, seed=0, weight=None, floor=None, length_frames=None):
    """A :class:`FirstPose` from one frame's 2D keypoints (pixels C×K×2, confidences C×K in
    :data:`addon.tracking.keypoints.JOINTS` order) and silhouettes (C×H×W) (module docstring):
    triangulated as seen and with the swaps undone, each fitted by :func:`fit_to_joints` (at
    ``bone_lengths``, default the default body scaled by :func:`keypoint_length_scale`), the fit of
    lower cost refined by ``config``'s filter over the frame repeated ``refine_passes``
    times with the keypoint term at ``weight`` (None or 0 — keypoints kept out of the tracking — here
    :data:`addon.tracking.likelihood.KEYPOINT_WEIGHT`) and the floor term at ``floor``
    (None: none); the better of the fit and the refinement wins.  ``length_frames`` (the first
    frames' keypoints, ``(pixels, confidences)`` each; without ``bone_lengths``) scale the body by
    :func:`keypoint_frames_scale` over them instead of frame 0 alone.
    An InputError when the keypoints give no torso."""
    from .keypoints import JOINTS, fix_swaps, skeleton_keypoints, triangulate
    from .likelihood import KEYPOINT_WEIGHT, KeypointCost, KeypointLikelihood
    from .track import track

    weight = float(weight) if weight else KEYPOINT_WEIGHT
    source = "keypoints of the first frame"
    fixed, fixed_confidences, swaps = fix_swaps(pixels, confidences, rig, source=source)
    options = {} if floor is None else {"floor": float(floor)}
    silhouettes = np.asarray(silhouettes, dtype=bool)
    fits, problem = [], None
    frames_scale = None if length_frames is None else keypoint_frames_scale(skeleton, length_frames, rig)
    for seen, seen_confidences, undone in ((pixels, confidences, []), (fixed, fixed_confidences, swaps)):
        if fits and not undone:
            continue
        points, inliers, _ = triangulate(seen, seen_confidences, rig, source=source)
        scale = keypoint_length_scale(skeleton, points) if frames_scale is None else frames_scale
        lengths = skeleton.default_lengths * scale if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
        try:
            fitted = fit_to_joints(skeleton, points, lengths, seed)
        except InputError as error:
            problem = error
            continue
        likelihood = KeypointLikelihood(SilhouetteLikelihood(silhouettes, skeleton, lengths, renderer, rig, **options),
                                        KeypointCost(pixels, confidences, skeleton, rig), weight)
        fits.append((float(likelihood.cost(fitted[None])[0]), fitted, points, inliers, scale, lengths, undone,
                     likelihood))
    if not fits:
        raise problem
    _, fitted, points, inliers, scale, lengths, swaps, likelihood = min(fits, key=lambda fit: fit[0])
    known = np.isfinite(points).all(axis=1)
    result = track(np.repeat(silhouettes[None], refine_passes, axis=0), skeleton, rig, renderer, fitted, config,
                   bone_lengths=lengths, seed=seed, likelihood_options=options,
                   keypoints=[(pixels, confidences)] * refine_passes, keypoint_weight=weight)
    costs = likelihood.cost(np.stack([fitted, result.poses[-1]]))
    pose = result.poses[-1] if costs[1] <= costs[0] else fitted

    def error_mm(state):
        model = skeleton_keypoints(skeleton, skeleton.joint_positions(state[None], lengths))[0]
        return float(1000 * np.linalg.norm(model[known] - points[known], axis=1).mean())

    forward = Rotation.from_rotvec(pose[3:6]).apply([0.0, -1.0, 0.0])
    summary = {
        "method": "keypoints: frame 0 triangulated, the body fitted by IK on the joints, then refined by the "
                  "layered filter on silhouettes + keypoints",
        "joints_triangulated": [JOINTS[k] for k in np.flatnonzero(known)], "swaps_undone": [list(s) for s in swaps],
        "views_per_joint": float(inliers[:, known].sum(axis=0).mean()) if known.any() else 0.0,
        "length_scale": scale if bone_lengths is None else None,
        "length_frames": 1 if length_frames is None or bone_lengths is not None else len(length_frames), "centre_m": [float(v) for v in pose[:2]],
        "heading_deg": float(np.rad2deg(np.arctan2(forward[1], forward[0]))),
        "fit_keypoint_error_mm": error_mm(fitted), "keypoint_error_mm": error_mm(pose),
        "fit_cost": float(costs[0]), "cost": float(min(costs)), "refined": bool(costs[1] <= costs[0]),
    }
    return FirstPose(pose, lengths, 0, summary)
