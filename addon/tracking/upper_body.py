"""Upper-body tracking with one range sensor (thesis App. B): torso / right arm / left arm layers.

Per frame: the depth's foreground (:func:`addon.tracking.depth.depth_foreground`), the depth-SSD
likelihood in the per-layer boxes (:class:`addon.tracking.likelihood.DepthLikelihood`), and the
geodesic extrema of the depth (B.2, :mod:`addon.tracking.geodesic`) assigned to head and hands
from the previous pose (eq. 3.21).  The engine is the one of every mode,
:class:`addon.tracking.filter.LayeredParticleFilter`, with the upper-body preset
(:func:`addon.tracking.presets.upper_body_config`, ``UB-Depth``): the layers of B.1 — torso
(global position and rotation, spine, neck), right arm, left arm — filter in turn (resample,
propagate, anneal to a survival rate); in an arm layer with an assigned hand detection a share
of the particles are IK particles (eq. 3.23: swing–twist IK of the arm to the detection with
random swivel rotations, :mod:`addon.tracking.ik`; :class:`GeodesicGuidance`), and the share
follows the IK survival rate (more IK particles when they carry more than half the weight, fewer
otherwise, at least 25 % of each kind).  When the hand gives no extremum — fists at the chin in
the punches' guard, where the bent elbows are the extrema instead — an extremum within
``ELBOW_GATE`` of the predicted elbow drives IK particles that swing the upper arm onto it
(§3.5.2 allows any joint;
measured on the punch segment from the true pose: 89 mm mean upper-body error against 137 mm
with hand detections only).  The head detection is only used for the assignment and the
initialisation: the head moves rigidly with the torso (B.2).  Without a detection a layer is
plain HPF.  The legs are not tracked (they keep the initial pose).

Online initialisation (B.3) when no initial pose is given: on the first frame whose three most
prominent upward extrema form the *fork* (subject facing the sensor, head up, hands to either
side), the model faces the sensor with its head on the head candidate, the arms are set by IK
to the hand candidates (a few swivel hypotheses each), and the hypothesis maximising eq. B.1 —
effector misfit plus the depth cost averaged over the three partitions — is accepted if its
depth cost is below ``init_threshold``.  Frames before it keep that pose and are flagged.

Anthropometric initialisation (B.3): while the upper arms point at the floor and the back is
upright, the shoulder breadth (row widths of the depth silhouette, Fig. B.4) and the arms' reach
(from the tracked shoulder joint to the hand candidate) are measured on the observed depth *and*
on the model's depth rendered at the estimate; the observed/model ratio (which cancels what the
measurement itself gets wrong) rescales the shoulder offsets and the arm bones (upper arm,
forearm and hand alike, the default proportions).  After ``measurements`` valid frames, outliers
beyond 3 median absolute deviations are dropped and the medians applied.  The thesis measures
the arm along the geodesic path past its point of highest curvature; on the synthetic takes that
point is where the path enters the hanging arm — below the shoulder, at a place that moves with
the body's girth — and read a 1.1× subject as 1.17–1.19× (±5 % per frame), the reach ratio as
1.04–1.05× (±1 %) from the default-size shoulder, so the reach is used.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from ..body.errors import InputError
from .depth import depth_foreground, read_depth
from .filter import LayeredParticleFilter
from .geodesic import assign, fork_labels, geodesic_extrema, shoulder_breadth
from .ik import ChainIK, EffectorChain, effector_chain, effector_positions
from .likelihood import DepthLikelihood
from .presets import ARM_SIGMA, UPPER_BODY_EFFECTORS, UPPER_BODY_PARTICLES, upper_body_config
from .render import MeshDepthRenderer
from .track import TrackResult, run_sequence, validate_initial_pose

EFFECTORS = ("head", "lhand", "rhand")
UPPER_BODY_JOINTS = ("neck", "head_top", "lshoulder", "lelbow", "lwrist", "lhand", "rshoulder", "relbow",
                     "rwrist", "rhand")
GATES = {"head": 0.25, "lhand": 0.35, "rhand": 0.35}  # metres (Υ of eq. 3.21: motion per frame + part size)
ELBOW_GATE = 0.15  # metres: a candidate this close to a predicted elbow (and to no hand) is that elbow
ELBOW_TOLERANCE = 0.08  # metres an elbow IK particle may miss its candidate by (the surface lies outside the joint)
# the head candidate (the centroid of the head's top 12 cm of surface) relative to the head's effector point:
# this far above it and in front of it along the viewing ray (measured on the default body)
HEAD_ABOVE, HEAD_IN_FRONT = 0.115, 0.05
INIT_REACH_TOLERANCE = 0.25  # metres: at initialisation an arm too short for its hand still points at it


def arm_solvers(skeleton, bone_lengths):
    """Per hand of :data:`addon.tracking.presets.UPPER_BODY_EFFECTORS`: the IK of its arm onto the
    hand, and of its upper arm alone onto the elbow (the shoulder swings; ``ELBOW_TOLERANCE``)."""
    index, solvers = skeleton.joint_index, {}
    for hand in UPPER_BODY_EFFECTORS.values():
        shoulder, elbow = index[f"{hand[0]}shoulder"], index[f"{hand[0]}elbow"]
        chain = EffectorChain(f"{hand[0]}elbow", shoulder, -1, shoulder, elbow, 1.0)
        solvers[hand] = (ChainIK(skeleton, effector_chain(skeleton, hand), bone_lengths),
                         ChainIK(skeleton, chain, bone_lengths, tolerance=ELBOW_TOLERANCE))
    return solvers


class GeodesicGuidance:
    """One depth frame's assigned geodesic extrema as the engine's guidance (a
    :class:`addon.tracking.filter.Guidance`; eq. 3.21, 3.23).

    ``targets`` maps ``lhand``/``rhand`` (and ``lelbow``/``relbow``) to their assigned candidate
    (3,); ``solvers`` are :func:`arm_solvers`; ``shares`` the IK share per arm layer carried from
    the previous frame.  An arm layer uses its hand's detection, else its elbow's.
    """

    def __init__(self, solvers, targets, shares):
        self.solvers, self.targets, self.shares = solvers, targets, shares

    def share(self, layer_index, default):
        return self.shares.get(layer_index, default)

    def propose(self, layer, states, share, rng):
        """IK particles: exactly ``round(share·P)`` particles, drawn at random, moved by IK onto the
        detection (random swivels); None as the mask when the arm has no detection (plain HPF)."""
        hand = layer.effectors[0]
        (hand_ik, elbow_ik), target = self.solvers[hand], self.targets.get(hand)
        solver = hand_ik
        if target is None:
            target, solver = self.targets.get(f"{hand[0]}elbow"), elbow_ik
        if target is None:
            return states, None, ""
        rows = rng.choice(len(states), round(share * len(states)), replace=False)
        solved, ok = solver.solve(states[rows], target, rng)
        states, ik = states.copy(), np.zeros(len(states), dtype=bool)
        states[rows[ok]] = solved[ok]
        ik[rows[ok]] = True
        return states, ik, ""

    def refinement(self, likelihood, kappa):
        """The upper-body preset has no refinement layer: the likelihood as it is."""
        return likelihood, ""


# ------------------------------------------------------------------------------------------ initialisation
def facing_pose(skeleton, bone_lengths, camera, head):
    """The rest pose turned to face the camera, moved so that its head sits on the head candidate."""
    pose = np.zeros(skeleton.n_dofs)
    towards = camera.center[:2] - head[:2]
    pose[5] = np.arctan2(towards[0], -towards[1])  # rest facing (0, −1) turned by h is (sin h, −cos h)
    ray = (head - camera.center) / np.linalg.norm(head - camera.center)
    centre = effector_positions(skeleton, skeleton.joint_positions(pose, bone_lengths),
                                [effector_chain(skeleton, "head")])[0, 0]
    pose[:3] = head + HEAD_IN_FRONT * ray - np.array([0.0, 0.0, HEAD_ABOVE]) - centre
    return pose


def initialise_pose(skeleton, bone_lengths, camera, extrema, labels, likelihood, config, rng, hypotheses=12,
                    effector_sigma=0.05):
    """Pose initialisation of B.3 from fork-labelled extrema: ``(pose, depth cost)``.

    Hypotheses: the facing pose with each arm set by IK to its hand (the pure swing and random
    swivels; a hand beyond the default arm's reach — a taller subject — still gets the arm
    pointing at it, within ``INIT_REACH_TOLERANCE``).  Each is scored by eq. B.1, ``−½‖g − F(x)‖²/σ² − λ·mean_l C_l(x)`` (the joint limits
    hold by construction); the best is returned with its mean partition cost.
    """
    head = extrema.candidates[labels["head"]]
    pose = facing_pose(skeleton, bone_lengths, camera, head)
    states = np.repeat(pose[None], hypotheses, axis=0)
    chains = [effector_chain(skeleton, name) for name in ("rhand", "lhand")]
    targets = np.array([extrema.candidates[labels[name]] for name in ("rhand", "lhand")])
    for chain, target in zip(chains, targets):
        solver = ChainIK(skeleton, chain, bone_lengths, tolerance=INIT_REACH_TOLERANCE)
        swung, _ = solver.solve(states[:1], target, rng, swivel=False)
        swivelled, _ = solver.solve(states[1:], target, rng)
        states = np.concatenate([swung, swivelled])
    reached = effector_positions(skeleton, skeleton.joint_positions(states, bone_lengths), chains)
    misfit = np.sum((reached - targets[None]) ** 2, axis=(1, 2)) / effector_sigma ** 2
    costs = partition_costs(likelihood, config, states, pose)
    best = int(np.argmax(-0.5 * misfit + likelihood.log_weights(costs)))
    return states[best], float(costs[best])


def partition_costs(likelihood, config, states, pose):
    """The mean depth cost (P,) of states over the layers' partitions, at the boxes of ``pose`` (eq. B.1)."""
    return np.mean([likelihood.cost(states, likelihood.region(layer.region_joints, pose, layer.region_descendants))
                    for layer in config.layers], axis=0)


def arms_down(skeleton, pose, bone_lengths, degrees=25.0, upright_degrees=15.0):
    """Whether both upper arms point at the floor (within ``degrees``) and the back is upright."""
    joints = skeleton.joint_positions(pose, bone_lengths)[0]
    index = skeleton.joint_index

    def angle(a, b, direction):
        v = joints[index[b]] - joints[index[a]]
        return np.degrees(np.arccos(np.clip(v @ direction / np.linalg.norm(v), -1, 1)))

    down, up = np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])
    return (angle("lshoulder", "lelbow", down) < degrees and angle("rshoulder", "relbow", down) < degrees
            and angle("pelvis", "neck", up) < upright_degrees)


class AnthropometricEstimator:
    """B.3's shoulder-breadth and arm measurements, relative to the model (module docstring).

    ``renderer`` draws the model's depth for the measurements — the fine default body, whose
    tessellation does not bias them (the coarse tracking body's shoulders read 5 % narrower).
    """

    def __init__(self, skeleton, renderer, measurements=6):
        self.skeleton, self.renderer, self.measurements = skeleton, renderer, measurements
        self.shoulder, self.arms = [], []
        self.done = False

    def observe(self, camera, pose, bone_lengths, observed_depth, observed_mask, observed_extrema, assigned, source):
        """Measure one frame (only when the arms hang and the back is upright); True once enough are in."""
        if self.done or not arms_down(self.skeleton, pose, bone_lengths):
            return False
        model_depth = self.renderer(pose[None], bone_lengths)[0, 0].astype(np.float64)
        model_mask = np.isfinite(model_depth)
        observed = shoulder_breadth(observed_depth, camera, observed_mask)
        model = shoulder_breadth(model_depth, camera, model_mask)
        if observed and model:
            self.shoulder.append((observed, model))
        model_extrema = geodesic_extrema(np.where(model_mask, model_depth, np.nan), camera, model_mask, source=source)
        joints = self.skeleton.joint_positions(pose, bone_lengths)[0]
        hands = effector_positions(self.skeleton, joints, [effector_chain(self.skeleton, n) for n in ("lhand", "rhand")])
        model_assigned = assign(model_extrema.candidates, hands, [GATES["lhand"], GATES["rhand"]])
        for side, o, m in zip("lr", assigned, model_assigned):
            if o >= 0 and m >= 0:
                shoulder = joints[self.skeleton.joint_index[f"{side}shoulder"]]
                reach = np.linalg.norm(observed_extrema.candidates[o] - shoulder)
                self.arms.append(reach / np.linalg.norm(model_extrema.candidates[m] - shoulder))
        return len(self.shoulder) >= self.measurements and len(self.arms) >= 2 * self.measurements

    def lengths(self, bone_lengths):
        """Bone lengths (J,) with the measured shoulder breadth and arm scale applied; marks it done."""
        self.done = True
        lengths = np.array(bone_lengths, dtype=float)
        index, rest = self.skeleton.joint_index, self.skeleton.rest_directions
        widths = np.array(self.shoulder)
        ratio = _robust_median(widths[:, 0] / widths[:, 1])
        half_model = 0.5 * _robust_median(widths[:, 1])
        for side in "lr":
            j = index[f"{side}shoulder"]
            lateral = abs(rest[j, 0]) * lengths[j]  # the shoulder joint's offset across the body
            wanted = lateral + (ratio - 1.0) * half_model
            lengths[j] *= wanted / lateral
        scale = _robust_median(np.array(self.arms))
        for side in "lr":
            for joint in ("elbow", "wrist", "hand"):
                lengths[index[f"{side}{joint}"]] *= scale
        return lengths

    def summary(self):
        return {"shoulder_measurements": len(self.shoulder), "arm_measurements": len(self.arms),
                "shoulder_ratio": _robust_median(np.array([o / m for o, m in self.shoulder])) if self.shoulder else None,
                "arm_ratio": _robust_median(np.array(self.arms)) if self.arms else None, "applied": self.done}


def _robust_median(values, k=3.0):
    """Median of the values within k median absolute deviations of the median."""
    values = np.asarray(values, dtype=float)
    median = np.median(values)
    mad = np.median(np.abs(values - median)) + 1e-9
    return float(np.median(values[np.abs(values - median) <= k * mad]))


# ------------------------------------------------------------------------------------------ tracking loop
class DepthSequence:
    """Depth frames read lazily from files (:func:`addon.tracking.depth.read_depth`), fitted to a camera."""

    def __init__(self, files, camera, units="auto"):
        self.files, self.camera, self.units = list(files), camera, units

    def __len__(self):
        return len(self.files)

    def __getitem__(self, t):
        return read_depth(self.files[t], self.camera, self.units)


@dataclass
class DepthTrackResult:
    """A :class:`~addon.tracking.track.TrackResult` plus the range-data diagnostics per frame.

    ``detections`` T×3×3 (head, left hand, right hand assigned candidates, NaN where none),
    ``ik_share`` T×2 (right, left arm), ``ik_weight`` T×2 (posterior weight of the IK particles,
    NaN without a detection), ``foreground`` T (pixels), ``cpu_seconds`` T (processor time of the
    frame, all threads: the cost on a shared machine), ``init_frame`` (the frame the online
    initialisation accepted, 0 with a given pose, −1 while still waiting), ``init_cost``,
    ``anthropometry`` (B.3 summary).
    """

    track: TrackResult
    detections: np.ndarray
    ik_share: np.ndarray
    ik_weight: np.ndarray
    foreground: np.ndarray
    cpu_seconds: np.ndarray
    init_frame: int
    init_cost: float
    anthropometry: dict = field(default_factory=dict)

    def summary(self):
        done = self.track.frames
        return {"init_frame": self.init_frame, "init_cost": self.init_cost,
                "uninitialised_frames": list(range(min(self.init_frame, done))),
                "empty_frames": [t for t in range(self.init_frame, done) if not self.track.observed[t]],
                "detected": {name: int(np.isfinite(self.detections[:done, k, 0]).sum()) for k, name in enumerate(EFFECTORS)},
                "mean_ik_share": np.nanmean(self.ik_share[:done], axis=0).round(3).tolist() if done else [],
                "anthropometry": self.anthropometry}


def track_upper_body(frames, rig, skeleton, mesh, backend, initial_pose=None, bone_lengths=None,
                     particles=UPPER_BODY_PARTICLES, detector=True, estimate_lengths=True, background=None,
                     max_depth=None, seed=0, truncation=0.1, arm_sigma=ARM_SIGMA, init_threshold=0.35, progress=None,
                     should_stop=None):
    """Track the upper body in a depth sequence from one camera (App. B; module docstring).

    ``frames``: T depth images (H×W metres, NaN = no reading), e.g. a :class:`DepthSequence`;
    ``rig``: a rig of exactly one camera; ``backend`` renders the mesh (``FastRenderer``);
    ``initial_pose`` (D,) or None for the online initialisation; ``background`` a depth plate of
    the empty scene and/or ``max_depth`` (metres) to segment the subject.  Frames without
    foreground keep the prediction and are flagged.  Every frame draws from its own generator
    seeded by ``(seed, frame)``.  Returns a :class:`DepthTrackResult`.
    """
    if len(rig) != 1:
        raise InputError(f"the upper-body depth mode takes one depth camera, the calibration has {len(rig)}",
                         source="calibration")
    T = len(frames)
    if T == 0:
        raise InputError("no depth frames to track", source="depth")
    lengths = skeleton.default_lengths.copy() if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
    config = upper_body_config(skeleton, particles, arm_sigma=arm_sigma)
    engine = LayeredParticleFilter(config, skeleton.lower, skeleton.upper)
    renderer = MeshDepthRenderer(mesh, skeleton, rig, backend)
    track = TrackResult.allocate(T, skeleton, len(config.layers), lengths, observed=False)
    out = DepthTrackResult(track, np.full((T, 3, 3), np.nan), np.full((T, 2), np.nan), np.full((T, 2), np.nan),
                           np.zeros(T, dtype=int), np.zeros(T), 0 if initial_pose is not None else -1, float("nan"))
    anthropometry = None
    if estimate_lengths:
        from ..body.body_mesh import default_body_mesh

        anthropometry = AnthropometricEstimator(skeleton, MeshDepthRenderer(default_body_mesh(skeleton), skeleton, rig,
                                                                            backend))
    first = None  # the particle set to start from: none until the online initialisation accepts a pose
    if initial_pose is not None:
        initial_pose = validate_initial_pose(skeleton, initial_pose)
        first = engine.initial_set(initial_pose, np.random.default_rng([seed, 0, 0]), spread=0.5)
    model = DepthFrames(frames, skeleton, renderer, rig, config, out, initial_pose, engine, seed, detector,
                        anthropometry, background, max_depth, truncation, init_threshold, progress)
    if run_sequence(engine, model, track, skeleton, first, seed, should_stop) is None:
        raise InputError("no frame showed the subject facing the sensor with head and both hands apart (the "
                         "online initialisation's fork pattern); give an initial pose", source="depth")
    out.anthropometry = anthropometry.summary() if anthropometry is not None else {}
    out.anthropometry["bone_lengths"] = dict(zip(skeleton.joint_names, np.round(track.bone_lengths, 4).tolist()))
    return out


class DepthFrames:
    """The single-depth-camera mode as a :class:`addon.tracking.track.FrameModel` (module docstring).

    Per frame: the foreground and the :class:`~addon.tracking.likelihood.DepthLikelihood`, the
    geodesic extrema assigned to head, hands and elbows (:class:`GeodesicGuidance`, with
    ``detector``), the online initialisation (B.3) until it accepts a pose, and the anthropometric
    measurements until they are applied; the records of :class:`DepthTrackResult` beside the
    track's.
    """

    def __init__(self, frames, skeleton, renderer, rig, config, out, initial_pose, engine, seed, detector=True,
                 anthropometry=None, background=None, max_depth=None, truncation=0.1, init_threshold=0.35,
                 progress=None):
        self.frames, self.skeleton, self.renderer, self.rig, self.config, self.out = (frames, skeleton, renderer, rig,
                                                                                      config, out)
        self.engine, self.seed, self.detector, self.anthropometry = engine, seed, detector, anthropometry
        self.background, self.max_depth, self.truncation = background, max_depth, truncation
        self.init_threshold, self.progress = init_threshold, progress
        self.given_pose, self.estimate = initial_pose is not None, initial_pose
        self.chains = [effector_chain(skeleton, name) for name in EFFECTORS]
        self.solvers = arm_solvers(skeleton, out.track.bone_lengths)
        self.arm_layers = [l for l, layer in enumerate(config.layers) if layer.effectors]
        self.shares = {l: config.ik_share for l in self.arm_layers}

    def frame(self, t, rng, particles):
        self.cpu = time.process_time()
        skeleton, out, camera, lengths = self.skeleton, self.out, self.rig[0], self.out.track.bone_lengths
        depth = np.asarray(self.frames[t], dtype=np.float32)
        if depth.shape != (camera.height, camera.width):
            raise InputError(f"depth frame is {depth.shape[1]}×{depth.shape[0]}, the camera is "
                             f"{camera.width}×{camera.height}", source="depth", where=f"frame {t}")
        mask = depth_foreground(depth, self.background, self.max_depth)
        out.foreground[t] = int(mask.sum())
        likelihood = DepthLikelihood(depth, skeleton, lengths, self.renderer, self.rig, mask,
                                     truncation=self.truncation)
        source = None if self.estimate is None else _torso_source(skeleton, self.estimate, lengths)
        extrema = geodesic_extrema(depth, camera, mask, source=source) if likelihood.available else None
        self.depth, self.mask, self.extrema, self.source = depth, mask, extrema, source
        if particles is None:  # online initialisation (B.3)
            labels = fork_labels(extrema) if extrema is not None else None
            if labels is None:
                return likelihood, None, None
            pose, cost = initialise_pose(skeleton, lengths, camera, extrema, labels, likelihood, self.config, rng)
            if cost > self.init_threshold:
                return likelihood, None, None
            self.estimate, out.init_frame, out.init_cost = pose, t, cost
            particles = self.engine.initial_set(pose, np.random.default_rng([self.seed, t, 0]), spread=0.5)
        if self.given_pose and t == 0:
            out.init_cost = float(partition_costs(likelihood, self.config, self.estimate[None], self.estimate)[0]) \
                if likelihood.available else float("nan")
        targets, assigned = {}, np.full(3, -1)
        if extrema is not None and len(extrema):
            assigned = assign_effectors(skeleton, self.estimate, lengths, extrema.candidates, self.chains)
            for k, name in enumerate(("lelbow", "relbow")):
                if assigned[3 + k] >= 0:
                    targets[name] = extrema.candidates[assigned[3 + k]]
            assigned = assigned[:3]
            for k, name in enumerate(EFFECTORS):
                if assigned[k] >= 0:
                    targets[name] = extrema.candidates[assigned[k]]
                    out.detections[t, k] = targets[name]
        self.assigned = assigned
        return likelihood, GeodesicGuidance(self.solvers, targets, self.shares) if self.detector else None, particles

    def constrain(self, t, estimate):
        return estimate

    def update(self, t, particles, estimate, diagnostics, guidance):
        out, track = self.out, self.out.track
        self.estimate = estimate
        self.shares.update(diagnostics.ik_share)
        for l, weight in diagnostics.ik_survival.items():
            out.ik_weight[t, self.arm_layers.index(l)] = weight
        out.ik_share[t] = [self.shares[l] for l in self.arm_layers]
        anthropometry = self.anthropometry
        if anthropometry is not None and not anthropometry.done and self.extrema is not None:
            if anthropometry.observe(self.rig[0], estimate, track.bone_lengths, self.depth, self.mask, self.extrema,
                                     self.assigned[1:], self.source):
                track.bone_lengths = anthropometry.lengths(track.bone_lengths)
                self.solvers = arm_solvers(self.skeleton, track.bone_lengths)

    def done(self, t, particles):
        out, track = self.out, self.out.track
        if particles is not None:
            out.cpu_seconds[t] = time.process_time() - self.cpu
            if t > 0 and out.init_frame == t:  # frames before the initialisation keep its pose
                track.poses[:t], track.joint_positions[:t] = self.estimate, track.joint_positions[t]
        if self.progress is not None:
            self.progress(t + 1, len(track.poses), out)


def assign_effectors(skeleton, pose, lengths, candidates, chains, side_margin=0.05, reach_margin=1.1):
    """Candidate index (−1: none) per effector of :data:`EFFECTORS` and then per elbow (left, right),
    in two passes.

    First eq. 3.21: closest pairs within the gates around the effectors (and, with the smaller
    ``ELBOW_GATE``, the elbows) predicted by the previous pose.  Then, for a hand left without one (its arm lost, or moving faster than the gate), the
    nearest remaining candidate on its side of the torso (``side_margin`` metres past the
    sagittal plane) within ``reach_margin`` times the arm's length of its shoulder: a re-entry
    for the IK particles, which the likelihood weighs like any other.
    """
    joints = skeleton.joint_positions(pose, lengths)[0]
    predicted = effector_positions(skeleton, joints, chains)
    elbows = joints[[skeleton.joint_index["lelbow"], skeleton.joint_index["relbow"]]]
    assigned = assign(candidates, np.concatenate([predicted, elbows]),
                      [GATES[name] for name in EFFECTORS] + [ELBOW_GATE, ELBOW_GATE])
    index = skeleton.joint_index
    lateral = joints[index["lshoulder"]] - joints[index["rshoulder"]]
    lateral /= np.linalg.norm(lateral)
    middle = 0.5 * (joints[index["lshoulder"]] + joints[index["rshoulder"]])
    for k, name in enumerate(EFFECTORS):
        if name == "head" or assigned[k] >= 0:
            continue
        side = 1.0 if name == "lhand" else -1.0
        shoulder = joints[index[f"{name[0]}shoulder"]]
        reach = reach_margin * lengths[[index[f"{name[0]}{j}"] for j in ("elbow", "wrist", "hand")]].sum()
        free = [m for m in range(len(candidates)) if m not in assigned
                and side * (candidates[m] - middle) @ lateral > side_margin
                and np.linalg.norm(candidates[m] - shoulder) <= reach]
        if free:
            assigned[k] = min(free, key=lambda m: np.linalg.norm(candidates[m] - predicted[k]))
    return assigned


def _torso_source(skeleton, pose, lengths, drop=0.1):
    """The geodesic source near the tracked torso: the middle of spine and neck, lowered by ``drop``."""
    joints = skeleton.joint_positions(pose, lengths)[0]
    return 0.5 * (joints[skeleton.joint_index["spine"]] + joints[skeleton.joint_index["neck"]]) - [0.0, 0.0, drop]


LOWER_LEG_BONES = ("lknee", "rknee", "lankle", "rankle")


def upper_body_mesh(skeleton, bone_lengths=None):
    """The tracking body of the upper-body mode: the default body at 8 segments, 2 cap rings and 2
    body rings, without shins and feet, which no upper-body box holds.

    Depth compares surfaces, not outlines, so the rings stay octagons: the hexagons of
    :func:`addon.body.body_mesh.tracking_body_mesh` (widened to the silhouette's mean width)
    shifted the depth of every limb and left the arm-length estimate (B.3) 1 cm further off.
    """
    from ..body.body_mesh import default_body_mesh
    from ..body.skinning import BodyMesh

    mesh = default_body_mesh(skeleton, bone_lengths, segments=8, cap_rings=2, body_rings=2)
    strongest = np.array(mesh.bone_names)[mesh.weights.argmax(axis=1)]
    keep = ~np.isin(strongest, LOWER_LEG_BONES)
    triangles = mesh.triangles[keep[mesh.triangles].all(axis=1)]
    used = np.unique(triangles)
    renumber = np.full(mesh.n_vertices, -1)
    renumber[used] = np.arange(len(used))
    return BodyMesh(mesh.rest_vertices[used], renumber[triangles], mesh.weights[used], mesh.bone_names,
                    mesh.rest_bone_heads, mesh.rest_bone_tails, mesh.vertex_parts[used], mesh.part_names)
