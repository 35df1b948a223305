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
        "heading_deg": float(np.rad2deg(headings[index])), "hypotheses": int(len(hypotheses)),
        "hypothesis_cost": float(costs[index]), "cost": cost,
        "refined": [{"heading_deg": float(np.rad2deg(headings[i])), "cost": c} for c, _, i, _ in refined],
    }
    return FirstPose(pose, lengths, int(k), summary)
