"""The tracking loop: a layered particle filter over a silhouette sequence (thesis §3.4, §3.7).

:func:`run_sequence` is the sequence loop of every mode (this one, and the depth mode of
:mod:`addon.tracking.upper_body`); a mode is a :class:`FrameModel`.

Initialisation from a first-frame pose; optional estimation of anthropometric scale factors on
the first frame with the same engine (§3.7, [ACP10]); per frame the posterior-mean pose, the
per-joint posterior spread (mm), survival rates and annealing exponents per layer.  Every
frame draws from its own generator seeded by ``(seed, frame)``, so a run resumed from a
checkpoint gives exactly the result of an uninterrupted run.

With a *detector* (e.g. :class:`addon.tracking.detection.MultiViewPartDetector` on RGB footage)
the detector-driven presets (DD-HPF, §3.5.2) get each frame's 3D part candidates, assigned to the
end-effectors of the previous estimate; the result then also holds the candidates, the IK
shares and survival rates per layer, and per-frame notes on layers that fell back to plain HPF.

With 2D *keypoints* (issue 23: per frame the C views' joints, e.g. a keypoint file's
:class:`addon.tracking.keypoint_io.KeypointFrames`) and a ``keypoint_weight`` > 0, every frame's
likelihood adds the keypoint term (:class:`addon.tracking.likelihood.KeypointLikelihood`); with
recovery, a lost track is re-initialised from the keypoints
(:func:`addon.tracking.recovery.reinitialise_from_keypoints`) before the visual hull.
"""

import hashlib
import json
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..body.errors import InputError
from ..body.fileio import atomic_path
from .ambiguity import check_hypotheses, widened_spread
from .filter import LayeredParticleFilter
from .likelihood import SilhouetteLikelihood
from .shape import LENGTH_GROUPS, SHAPE_FRAMES, WIDTH_NAMES, estimate_shape, fit_shape  # noqa: F401 (re-exported)

DETECTION_FIELDS = ("candidates", "ik_share", "ik_survival", "notes")
RECOVERY_FIELDS = ("cost", "lost", "attempted", "recovered", "outside")
HYPOTHESIS_FIELDS = ("posterior_spread_mm", "hypothesis_margin", "hypothesis_shift_mm", "uncovered_share")
SHAPE_FIELDS = ("widths", "surface")
SWAP_CHAINS = ((("lelbow", "lwrist"), ("relbow", "rwrist")), (("lknee", "lankle"), ("rknee", "rankle")))
BIMODAL_MASS = 0.2
MAX_CANDIDATES = 8

@dataclass
class TrackResult:
    """Per frame: poses (T×D), joint positions (T×J×3, m), posterior spread (T×J, mm),
    survival rates and β per layer (T×L), evaluations and seconds (T,), whether the frame had
    observations, and the posterior weight on swapped left/right limbs (``mirrored_mass``, T);
    ``frames`` were done of ``len(poses)`` (``complete`` False after a stop).  Detector-driven
    runs add ``candidates`` (T×8×3, m, NaN-padded), ``ik_share`` and ``ik_survival`` (T×L, NaN
    for layers without IK particles) and ``notes`` (T strings: fallbacks and rejected detections).
    Runs with recovery (:mod:`addon.tracking.recovery`) add the estimate's ``cost`` (T, NaN when
    unobserved), ``lost`` (T, bit mask of the reasons it was judged lost; 0: not), ``attempted``
    (T bool: a re-initialisation from the visual hull was tried), ``recovered`` (T bool: kept) and
    ``outside`` (T: the share of the estimate's joints outside the visual hull, NaN when unobserved).
    ``fit`` (T) is the estimate's whole-body cost (NaN unobserved), ``widened`` (T bool) marks the
    frames whose widened search was kept (:class:`addon.tracking.filter.FilterConfig`), ``held`` (T
    bool) marks frame 0 when it kept the given first pose, which explained it better than the
    filter's estimate (:meth:`SilhouetteFrames.constrain`).  Frames
    checked against their competing hypotheses (:mod:`addon.tracking.ambiguity`) keep the
    posterior's own spread in ``posterior_spread_mm`` (T×J) while ``spread_mm`` includes the
    alternatives; ``hypothesis_margin`` (T, NaN unchecked) is the best alternative's relative
    cost margin, ``hypothesis_shift_mm`` (T) the weighted joint shift of the alternatives and
    ``uncovered_share`` (T, NaN unchecked) the largest share of a view's foreground left uncovered.
    ``widths`` (W,) are the estimated width factors of :data:`addon.tracking.shape.WIDTH_NAMES` the
    run drew with (None: the body's own), ``surface`` (V,) the offsets of the fitted mesh surface
    (:mod:`addon.tracking.surface_fit`; None: not fitted)."""

    poses: np.ndarray
    joint_positions: np.ndarray
    spread_mm: np.ndarray
    survival: np.ndarray
    betas: np.ndarray
    evaluations: np.ndarray
    seconds: np.ndarray
    observed: np.ndarray
    mirrored_mass: np.ndarray
    bone_lengths: np.ndarray
    frames: int
    candidates: np.ndarray | None = None
    ik_share: np.ndarray | None = None
    ik_survival: np.ndarray | None = None
    notes: list | None = None
    cost: np.ndarray | None = None
    lost: np.ndarray | None = None
    attempted: np.ndarray | None = None
    recovered: np.ndarray | None = None
    outside: np.ndarray | None = None
    fit: np.ndarray | None = None
    widened: np.ndarray | None = None
    held: np.ndarray | None = None
    posterior_spread_mm: np.ndarray | None = None
    hypothesis_margin: np.ndarray | None = None
    hypothesis_shift_mm: np.ndarray | None = None
    uncovered_share: np.ndarray | None = None
    widths: np.ndarray | None = None
    surface: np.ndarray | None = None

    def __post_init__(self):
        T = len(self.poses)
        self.fit = np.full(T, np.nan) if self.fit is None else np.asarray(self.fit, dtype=float)
        self.widened = np.zeros(T, bool) if self.widened is None else np.asarray(self.widened, dtype=bool)
        self.held = np.zeros(T, bool) if self.held is None else np.asarray(self.held, dtype=bool)

    @classmethod
    def allocate(cls, T, skeleton, layers, bone_lengths, observed=True):
        """An empty result for T frames of a filter with ``layers`` layers (``observed`` until recorded)."""
        return cls(np.zeros((T, skeleton.n_dofs)), np.zeros((T, skeleton.n_joints, 3)),
                   np.zeros((T, skeleton.n_joints)), np.zeros((T, layers)), np.zeros((T, layers)),
                   np.zeros(T, dtype=int), np.zeros(T), np.full(T, observed, dtype=bool), np.zeros(T),
                   np.asarray(bone_lengths, dtype=float), 0)

    def record(self, t, skeleton, particles, estimate, diagnostics, seconds, hypotheses=None):
        """Frame t's estimate, posterior statistics and filter diagnostics, at the result's bone lengths,
        and its :class:`addon.tracking.ambiguity.HypothesisCheck` (None: not checked); ``frames``
        becomes t + 1."""
        lengths = self.bone_lengths
        self.poses[t] = estimate
        self.joint_positions[t] = skeleton.joint_positions(estimate, lengths)[0]
        self.spread_mm[t], self.mirrored_mass[t] = posterior_joint_statistics(skeleton, particles, lengths)
        if hypotheses is not None or self.hypothesis_margin is not None:
            self._record_hypotheses(t, hypotheses)
        self.survival[t] = diagnostics.survival
        self.betas[t] = diagnostics.betas
        self.evaluations[t] = diagnostics.evaluations
        self.observed[t] = diagnostics.observed
        self.seconds[t] = seconds
        self.fit[t], self.widened[t] = diagnostics.fit, diagnostics.widened
        self.frames = t + 1

    def _record_hypotheses(self, t, check):
        if self.hypothesis_margin is None:
            T = len(self.poses)
            self.posterior_spread_mm = self.spread_mm.copy()
            self.hypothesis_margin, self.hypothesis_shift_mm = np.full(T, np.nan), np.zeros(T)
            self.uncovered_share = np.full(T, np.nan)
        self.posterior_spread_mm[t] = self.spread_mm[t]
        if check is not None:
            self.spread_mm[t] = widened_spread(self.spread_mm[t], check)
        self.hypothesis_margin[t], self.hypothesis_shift_mm[t], self.uncovered_share[t] = (
            (np.nan, 0.0, np.nan) if check is None else (check.margin, check.shift_mm, check.uncovered))

    @property
    def complete(self):
        return self.frames == len(self.poses)

    @property
    def bimodal(self):
        """Frames whose posterior keeps a left/right-swapped mode (≥ 20 % of the weight)."""
        return self.mirrored_mass >= BIMODAL_MASS

    def arrays(self):
        """The result as a dict of arrays (for ``np.savez``)."""
        return {k: getattr(self, k) for k in ("poses", "joint_positions", "spread_mm", "survival", "betas",
                                              "evaluations", "seconds", "observed", "mirrored_mass",
                                              "bone_lengths", "fit", "widened", "held")} | {
            k: getattr(self, k) for k in HYPOTHESIS_FIELDS if getattr(self, k) is not None} | {
            "frames": np.array(self.frames)} | {k: np.asarray(getattr(self, k), dtype=str if k == "notes" else float)
                                                for k in DETECTION_FIELDS if getattr(self, k) is not None} | {
            k: getattr(self, k) for k in RECOVERY_FIELDS + SHAPE_FIELDS if getattr(self, k) is not None}


def validate_initial_pose(skeleton, pose, source="initial pose"):
    """The first pose as a (D,) vector inside the limits; an InputError naming the DOFs otherwise."""
    pose = skeleton.validate_poses(pose, source=source)[0]
    outside = [skeleton.dof_names[k] for k in np.flatnonzero((pose < skeleton.lower - 1e-6) |
                                                              (pose > skeleton.upper + 1e-6))]
    if outside:
        raise InputError(f"outside the joint limits: {', '.join(outside)}", source=source)
    return pose


def posterior_joint_statistics(skeleton, particles, bone_lengths):
    """Per-joint spread (J,, mm: weighted RMS distance to the posterior mean) and the posterior
    weight of particles whose arms or legs are swapped relative to the best particle's."""
    joints = skeleton.joint_positions(particles.states, bone_lengths)
    w = particles.weights
    mean = np.einsum("p,pjk->jk", w, joints)
    spread = 1000.0 * np.sqrt(np.einsum("p,pj->j", w, np.sum((joints - mean) ** 2, axis=-1)))
    best = joints[np.argmax(w)]
    mass = 0.0
    for left, right in SWAP_CHAINS:
        li = [skeleton.joint_index[j] for j in left if j in skeleton.joint_index]
        ri = [skeleton.joint_index[j] for j in right if j in skeleton.joint_index]
        if not li or len(li) != len(ri):
            continue
        straight = np.linalg.norm(joints[:, li] - best[li], axis=-1).sum(1) + \
            np.linalg.norm(joints[:, ri] - best[ri], axis=-1).sum(1)
        crossed = np.linalg.norm(joints[:, li] - best[ri], axis=-1).sum(1) + \
            np.linalg.norm(joints[:, ri] - best[li], axis=-1).sum(1)
        mass = max(mass, float(w @ (crossed < straight)))
    return spread, mass


def estimate_bone_lengths(skeleton, pose, likelihood, rng, particles=300, layers=10, bounds=(0.8, 1.25), start=None):
    """Bone lengths (J,) by an annealed layered filter on the scale factors of
    :data:`LENGTH_GROUPS` of the ``start`` lengths (default: the skeleton's) at a known pose (§3.7);
    other joints keep their start length.  Lengths given with the first pose (a retargeted motion,
    an armature) are the start, so the estimate refines them instead of the default body.  The
    lengths-only case of :func:`addon.tracking.shape.estimate_shape` (which adds the widths)."""
    return estimate_shape(skeleton, np.asarray(pose)[None], [likelihood], rng, start=start, particles=particles,
                          layers=layers, length_bounds=bounds).bone_lengths


def _fingerprint(config, seed, initial_pose, n_frames, bone_lengths, detector=None, options=None, recovery=None,
                 keypoints=None, shape_frames=None):
    text = repr((config, seed, np.asarray(initial_pose).round(9).tolist(), n_frames,
                 None if bone_lengths is None else np.asarray(bone_lengths).round(9).tolist()))
    if options:  # likelihood options (the floor …): another objective is another run
        text += repr(sorted(options.items()))
    if recovery is not None:
        text += repr(recovery)
    if keypoints is not None:  # (source, weight): the keypoint term or the keypoint recovery
        text += repr(keypoints)
    if shape_frames is not None:  # the shape estimated over that many frames
        text += repr(("shape", shape_frames))
    text += config.motion_signature()
    if config.detector_driven:
        text += repr((config.detection_signature(), getattr(detector, "settings", type(detector).__name__)))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def track(silhouettes, skeleton, rig, renderer, initial_pose, config, bone_lengths=None, seed=0,
          estimate_lengths=False, checkpoint=None, checkpoint_every=10, progress=None, should_stop=None,
          likelihood_options=None, detector=None, images=None, gates=None, recovery=None, keypoints=None,
          keypoint_weight=0.0, estimate_shape=False, shape_frames=SHAPE_FRAMES):
    """Track a sequence of multi-view silhouettes (T×C×H×W, or any indexable of C×H×W frames).

    ``renderer(poses, bone_lengths, boxes)`` draws model silhouettes; ``config`` is a
    :class:`FilterConfig`.  With ``checkpoint`` (a .npz path) the state is saved every
    ``checkpoint_every`` frames and on a stop, and a matching checkpoint is resumed.
    ``progress(done, total, result)`` is called after every frame; ``should_stop()`` True stops
    after the current frame (the result then has ``complete`` False).  Frames without any
    foreground keep the prediction and are flagged in ``observed``.

    ``estimate_shape`` fits the body to the subject (:func:`addon.tracking.shape.fit_shape`): a mesh
    renderer's surface to frame 0's outlines (``result.surface``), capsules' width factors over the
    first ``shape_frames`` frames (``result.widths``; with ``estimate_lengths`` the lengths too),
    and every frame is tracked with it.

    ``detector`` (``detect(t, silhouettes, previous joints, skeleton, bone_lengths) → Detections``
    and ``parts``, ``rig``) feeds the detector-driven layers of ``config``; or give ``images`` (per
    frame the C RGB views) and an image part detector (``probability_maps``, e.g. a
    :class:`addon.tracking.skin_colour.SkinColourModel`) as ``detector``, fused over the views by
    :class:`addon.tracking.detection.MultiViewPartDetector`.  ``gates`` overrides the assignment
    gates Υ per effector (metres).

    ``recovery`` (a :class:`addon.tracking.recovery.Recovery`; None: off) judges every frame lost or
    not from its costs and re-initialises the frame after a lost one from the visual hull.

    ``keypoints`` (indexable by frame: ``(pixels C×K×2, confidences C×K)`` in
    :data:`addon.tracking.keypoints.JOINTS` order, at the rig's image sizes) add the keypoint term
    at ``keypoint_weight`` (0: off) and re-initialise a lost track (module docstring).
    """
    T = len(silhouettes)
    if T == 0:
        raise InputError("no frames to track", source="silhouettes")
    initial_pose = validate_initial_pose(skeleton, initial_pose)
    if images is not None:
        if not hasattr(detector, "probability_maps"):
            raise InputError("images need an image part detector (e.g. a skin colour model) as detector",
                             source="track", where="images")
        if len(images) < T:
            raise InputError(f"{len(images)} image frames for {T} silhouette frames", source="track", where="images")
        from .detection import MultiViewPartDetector

        detector = MultiViewPartDetector(rig, detector, images)
    if keypoints is not None and len(keypoints) < T:
        raise InputError(f"{len(keypoints)} keypoint frames for {T} silhouette frames", source="track",
                         where="keypoints")
    if not keypoint_weight >= 0:
        raise InputError(f"the keypoint weight must be ≥ 0, got {keypoint_weight}", source="track", where="keypoints")
    lengths = skeleton.default_lengths if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
    options = likelihood_options or {}
    engine = LayeredParticleFilter(config, skeleton.lower, skeleton.upper, skeleton.mirror_permutation,
                                   skeleton.mirror_sign)
    L = len(config.layers)
    keyed = None if keypoints is None else (getattr(keypoints, "source", type(keypoints).__name__),
                                            getattr(keypoints, "detector", ""), float(keypoint_weight))
    fingerprint = _fingerprint(config, seed, initial_pose, T, None if estimate_lengths else lengths, detector, options,
                               recovery, keyed, shape_frames if estimate_shape else None)
    cues = KeypointCues(keypoints, rig, keypoint_weight)
    resumed = _load_checkpoint(checkpoint, fingerprint) if checkpoint else None
    if resumed is not None:
        result, particles = resumed
    else:
        widths = surface = None
        if estimate_shape:
            shape = fit_shape(silhouettes, skeleton, rig, renderer, initial_pose, config, lengths, seed,
                              estimate_lengths, shape_frames, options)
            lengths, widths, surface = shape.bone_lengths, shape.widths, shape.surface
        elif estimate_lengths:
            likelihood = _frame_likelihood(silhouettes, 0, skeleton, lengths, renderer, rig, options, cues)
            lengths = estimate_bone_lengths(skeleton, initial_pose, likelihood, np.random.default_rng([seed, T]),
                                            start=lengths)
        result = TrackResult.allocate(T, skeleton, L, lengths)
        result.widths, result.surface = widths, surface
        if config.detector_driven:
            result.candidates = np.full((T, MAX_CANDIDATES, 3), np.nan)
            result.ik_share, result.ik_survival = np.full((T, L), np.nan), np.full((T, L), np.nan)
            result.notes = [""] * T
        if recovery is not None:
            result.cost, result.lost, result.outside = np.full(T, np.nan), np.zeros(T, dtype=int), np.full(T, np.nan)
            result.attempted, result.recovered = np.zeros(T, bool), np.zeros(T, bool)
        particles = engine.initial_set(initial_pose, np.random.default_rng([seed, 0, 0]), spread=0.5)
    renderer = fitted_renderer(renderer, result)
    frames = SilhouetteFrames(silhouettes, skeleton, renderer, rig, options, config, result, initial_pose, detector,
                              gates, progress, None if recovery is None else Recoverer(recovery, engine, seed, cues),
                              cues)

    def save(t, particles, stopped):
        if stopped or (t + 1) % checkpoint_every == 0 or t + 1 == T:
            save_checkpoint(checkpoint, result, particles, fingerprint)

    run_sequence(engine, frames, result, skeleton, particles, seed, should_stop, save if checkpoint else None)
    return result


@runtime_checkable
class FrameModel(Protocol):
    """What a tracking mode gives the sequence loop (:func:`run_sequence`) frame by frame: the
    multi-view silhouettes (:class:`SilhouetteFrames`) or one range sensor's depth
    (:class:`addon.tracking.upper_body.DepthFrames`)."""

    def frame(self, t, rng, particles):
        """Frame t's likelihood, guidance (or None) and the particle set to filter it from: None while
        the mode cannot start yet (an online initialisation still waiting), and the frame is skipped."""

    def constrain(self, t, estimate):
        """The filtered frame's estimate (D,) with the mode's hard limits applied, as it is recorded."""

    def update(self, t, particles, estimate, diagnostics, guidance):
        """The mode's own records of a filtered frame, before the result records the frame; returns the
        frame's :class:`addon.tracking.ambiguity.HypothesisCheck` or None."""

    def done(self, t, particles):
        """After frame t, filtered (``particles`` not None) or skipped: progress reports."""


def run_sequence(engine, model, result, skeleton, particles, seed, should_stop=None, save=None):
    """The sequence loop of every tracking mode (§3.4.2, §3.7), from frame ``result.frames`` on.

    Frame t draws every random number from its own generator seeded by ``(seed, t)``, so a run
    resumed from a checkpoint gives exactly the result of an uninterrupted run.  The
    :class:`FrameModel` gives the frame's likelihood and guidance, the engine
    (:class:`addon.tracking.filter.LayeredParticleFilter`) filters it with the result's motion cues
    (:func:`motion_cues`), the result records it (:meth:`TrackResult.record`).  ``should_stop()`` True stops after the current frame;
    ``save(t, particles, stopped)`` checkpoints.  Returns the last particle set (None: never started).
    """
    for t in range(result.frames, len(result.poses)):
        start = time.perf_counter()
        rng = np.random.default_rng([seed, t])
        likelihood, guidance, particles = model.frame(t, rng, particles)
        if particles is None:
            result.frames = t + 1
        else:
            particles, estimate, diagnostics = engine.step(particles, likelihood, rng, guidance, *motion_cues(result, t))
            constrained = model.constrain(t, estimate)
            if diagnostics.observed and not np.array_equal(constrained, estimate):
                diagnostics.fit = engine.fit(constrained, likelihood)  # the fit of the pose recorded
            estimate = constrained
            hypotheses = model.update(t, particles, estimate, diagnostics, guidance)
            result.record(t, skeleton, particles, estimate, diagnostics, time.perf_counter() - start, hypotheses)
        model.done(t, particles)
        stopped = should_stop is not None and should_stop()
        if save is not None:
            save(t, particles, stopped)
        if stopped:
            break
    return particles


def fitted_renderer(renderer, result):
    """``renderer`` drawing the body ``result`` was tracked with: its estimated width factors and fitted
    surface (:attr:`TrackResult.widths`, :attr:`TrackResult.surface`), when it has them."""
    if result.widths is not None:
        renderer = renderer.with_widths(result.widths)
    if result.surface is not None:
        renderer = renderer.with_surface(result.bone_lengths, result.surface)
    return renderer


def lifted_onto_floor(skeleton, pose, bone_lengths, floor):
    """``pose`` (D,) with its root raised by the depth of its lowest joint under ``floor`` (m), if any."""
    lowest = float(skeleton.joint_positions(pose[None], bone_lengths)[0, :, 2].min())
    if lowest >= floor:
        return pose
    lifted = np.array(pose, dtype=float)
    lifted[2] += floor - lowest
    return lifted


def motion_cues(result, t, window=10):
    """``(velocity, reference fit)`` for frame t from the frames recorded before it: the last
    displacement of the estimate (None unless frames t − 2 and t − 1 were both observed) and the
    median fit of the last ``window`` observed frames (None before the first); both come from the
    result, so a resumed run sees exactly what an uninterrupted one saw."""
    velocity = None
    if t >= 2 and result.observed[t - 2] and result.observed[t - 1]:
        velocity = result.poses[t - 1] - result.poses[t - 2]
    recent = result.fit[max(0, t - window):t]
    recent = recent[np.isfinite(recent)]
    return velocity, float(np.median(recent)) if len(recent) else None


class SilhouetteFrames:
    """The multi-view silhouette mode as a :class:`FrameModel`: each frame's
    :class:`~addon.tracking.likelihood.SilhouetteLikelihood` and, for a detector-driven ``config``
    with a ``detector``, its assigned detections (:class:`addon.tracking.detection.DetectionGuidance`);
    with a :class:`Recoverer`, recovery when lost; with :class:`KeypointCues`, the keypoint term."""

    def __init__(self, silhouettes, skeleton, renderer, rig, options, config, result, initial_pose, detector=None,
                 gates=None, progress=None, recoverer=None, cues=None):
        self.silhouettes, self.skeleton, self.renderer, self.rig, self.options = (silhouettes, skeleton, renderer, rig,
                                                                                  options)
        self.config, self.result, self.initial_pose = config, result, initial_pose
        self.detector, self.gates, self.progress, self.recoverer = detector, gates, progress, recoverer
        self.cues = cues
        self.likelihood = None

    def frame(self, t, rng, particles):
        lengths = self.result.bone_lengths
        likelihood = _frame_likelihood(self.silhouettes, t, self.skeleton, lengths, self.renderer, self.rig,
                                       self.options, self.cues)
        guidance = None
        if self.detector is not None and self.config.detector_driven and likelihood.available:
            guidance = _frame_guidance(self.detector, t, likelihood.silhouettes, self.result, self.initial_pose,
                                       self.skeleton, lengths, self.gates)
        if self.recoverer is not None and likelihood.available:
            particles = self.recoverer.restart(t, rng, particles, likelihood, self.result, self.renderer)
        self.likelihood = likelihood
        return likelihood, guidance, particles

    def constrain(self, t, estimate):
        """At frame 0 the given first pose instead of the filter's estimate when it explains the
        frame's silhouettes better over the whole images (``held``; two evaluations outside the
        budget); then the estimate lifted onto the floor when a joint is under it (the floor of the
        likelihood options: the floor term only penalises, so a few millimetres could remain).  The
        filter's estimate is its posterior's, which need not beat the pose it started from (on the
        model-mismatch benchmark an exact first pose explained frame 0 better than the estimate 28 mm
        from it).  Only frame 0: holding any frame's previous estimate froze tracks whose filter lost
        a fast limb (the estimate then costs more than a pose that stopped moving, frame after frame)."""
        if t == 0 and self.likelihood is not None and self.likelihood.available:
            costs = self.likelihood.cost(np.stack([estimate, self.initial_pose]))
            self.result.held[t] = costs[1] < costs[0]
            if self.result.held[t]:
                estimate = np.array(self.initial_pose, dtype=float)
        floor = self.options.get("floor")
        return estimate if floor is None else lifted_onto_floor(self.skeleton, estimate, self.result.bone_lengths,
                                                               floor)

    def update(self, t, particles, estimate, diagnostics, guidance):
        if self.result.notes is not None:
            _record_detection(self.result, t, guidance, diagnostics)
        if self.recoverer is not None:
            self.recoverer.judge(t, estimate, diagnostics, self.likelihood, self.result)
        if diagnostics.observed:
            return check_hypotheses(self.likelihood, self.skeleton, estimate)
        return None

    def done(self, t, particles):
        if self.progress is not None:
            self.progress(t + 1, len(self.result.poses), self.result)


class Recoverer:
    """Recovery when lost in the silhouette mode (:mod:`addon.tracking.recovery`): judges each
    filtered frame into the result's ``cost``/``lost`` records and restarts the particle set of the
    frame after a lost one from its keypoints (:class:`KeypointCues`) or else the visual hull
    (``attempted``; ``recovered`` where kept)."""

    def __init__(self, recovery, engine, seed, cues=None):
        self.recovery, self.engine, self.seed, self.cues = recovery, engine, seed, cues

    def restart(self, t, rng, particles, likelihood, result, renderer):
        """The particle set to filter frame t from: re-initialised around the hull's pose when due and
        accepted (:func:`addon.tracking.recovery.accepted`)."""
        from .recovery import accepted, due, reinitialise, reinitialise_from_keypoints

        if not due(self.recovery, t, result.lost, result.attempted, result.recovered):
            return particles
        result.attempted[t] = True
        pose = None
        if self.cues is not None and self.cues.keypoints is not None:
            pixels, confidences = self.cues.frame(t)
            pose = reinitialise_from_keypoints(self.recovery, pixels, confidences, likelihood.silhouettes,
                                               likelihood.rig, likelihood.skeleton, renderer, result.bone_lengths,
                                               self.seed, likelihood.floor, self.cues.weight)
        if pose is None:
            before = np.flatnonzero(result.lost[:t] == 0)
            pose = reinitialise(self.recovery, likelihood.silhouettes, likelihood.rig, likelihood.skeleton, renderer,
                                result.bone_lengths, result.joint_positions[t - 1, 0, :2],
                                result.poses[before[-1] if len(before) else t - 1], self.seed, likelihood.floor)
        if pose is None:
            return particles
        cost, current = likelihood.cost(np.stack([pose, result.poses[t - 1]]))
        if not accepted(self.recovery, cost, current, result.cost, result.lost, result.attempted, t):
            return particles
        result.recovered[t] = True
        return self.engine.initial_set(pose, rng, spread=0.5)

    def judge(self, t, estimate, diagnostics, likelihood, result):
        """Frame t's estimate cost and why it is lost (a bit mask, 0: not lost); unobserved: neither."""
        from .recovery import lost_reasons, outside_share, reason_mask

        if not diagnostics.observed:
            return
        result.cost[t] = float(likelihood.cost(estimate[None])[0])
        joints = likelihood.joint_positions(estimate[None])[0]
        result.outside[t] = outside_share(joints, likelihood.silhouettes, likelihood.rig)
        reasons = lost_reasons(self.recovery, t, result.cost, result.lost, result.attempted, result.outside,
                               diagnostics.survival)
        result.lost[t] = reason_mask(reasons)


def _frame_guidance(detector, t, silhouettes, result, initial_pose, skeleton, lengths, gates):
    """The detections of frame t, assigned from the previous estimate, and the IK shares it carries."""
    from .detection import frame_guidance

    previous = result.joint_positions[t - 1] if t > 0 else skeleton.joint_positions(initial_pose, lengths)[0]
    shares = {}
    if t > 0:
        shares = {l: float(v) for l, v in enumerate(result.ik_share[t - 1]) if np.isfinite(v)}
        for l in range(result.ik_share.shape[1]):  # a layer without IK particles last frame keeps its share
            earlier = result.ik_share[:t, l][np.isfinite(result.ik_share[:t, l])]
            if l not in shares and len(earlier):
                shares[l] = float(earlier[-1])
    return frame_guidance(detector, t, silhouettes, previous, skeleton, lengths, shares, gates)[0]


def _record_detection(result, t, guidance, diagnostics):
    """Candidates, IK shares and survival rates, and the notes of one frame into the result."""
    if guidance is not None and len(guidance.candidates):
        kept = guidance.candidates[:MAX_CANDIDATES]
        result.candidates[t, :len(kept)] = kept
    for l, share in diagnostics.ik_share.items():
        result.ik_share[t, l] = share
        result.ik_survival[t, l] = diagnostics.ik_survival[l]
    notes = (guidance.notes if guidance is not None else []) + diagnostics.notes
    result.notes[t] = "; ".join(notes)


class KeypointCues:
    """A run's 2D keypoints (None: none) and the keypoint term's weight, as the frames use them."""

    def __init__(self, keypoints, rig, weight=0.0):
        self.keypoints, self.rig, self.weight = keypoints, rig, float(weight)

    def frame(self, t):
        """Frame t's keypoints ``(pixels C×K×2, confidences C×K)``."""
        return self.keypoints[t]

    def likelihood(self, likelihood, t):
        """``likelihood`` with frame t's keypoint term (unchanged without keypoints or at weight 0)."""
        from .likelihood import KeypointCost, KeypointLikelihood

        if self.keypoints is None or self.weight == 0:
            return likelihood
        pixels, confidences = self.frame(t)
        return KeypointLikelihood(likelihood, KeypointCost(pixels, confidences, likelihood.skeleton, self.rig),
                                  self.weight)


def _frame_likelihood(silhouettes, t, skeleton, lengths, renderer, rig, options, cues=None):
    frame = np.asarray(silhouettes[t])
    if frame.dtype != bool and not np.all(np.isfinite(frame)):
        raise InputError("contains NaN values", source="silhouettes", where=f"frame {t}")
    likelihood = SilhouetteLikelihood(frame, skeleton, lengths, renderer, rig, **options)
    return likelihood if cues is None else cues.likelihood(likelihood, t)


def save_checkpoint(path, result, particles, fingerprint):
    """Write the partial result, the particle set and the run's fingerprint (atomically)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **result.arrays(), particles=particles.states, weights=particles.weights,
                     fingerprint=np.array(fingerprint))


def _load_checkpoint(path, fingerprint):
    from pathlib import Path

    from .filter import ParticleSet

    if not Path(path).exists():
        return None
    try:
        data = np.load(path)
        if str(data["fingerprint"]) != fingerprint:
            raise InputError("the checkpoint belongs to another run (different frames, pose, seed or settings); "
                             "delete it or choose another path", source=path)
        fields = {k: data[k] for k in ("poses", "joint_positions", "spread_mm", "survival", "betas", "evaluations",
                                       "seconds", "observed", "mirrored_mass", "bone_lengths")}
        fields |= {k: data[k] for k in DETECTION_FIELDS + RECOVERY_FIELDS + HYPOTHESIS_FIELDS + SHAPE_FIELDS
                   + ("fit", "widened", "held") if k in data}
        if "notes" in fields:
            fields["notes"] = [str(note) for note in fields["notes"]]
        result = TrackResult(**fields, frames=int(data["frames"]))
        return result, ParticleSet(data["particles"], data["weights"])
    except (KeyError, ValueError, OSError) as exc:
        raise InputError(f"unreadable checkpoint: {exc}", source=path) from None


def summary(result, skeleton):
    """A JSON-ready summary: frames, unobserved frames, mean survival per layer, mean s/frame."""
    done = slice(0, result.frames)
    return json.loads(json.dumps({
        "frames": result.frames, "complete": result.complete,
        "unobserved_frames": np.flatnonzero(~result.observed[done]).tolist(),
        "bimodal_frames": np.flatnonzero(result.bimodal[done]).tolist(),
        "held_frames": np.flatnonzero(result.held[done]).tolist(),
        "mean_survival_per_layer": result.survival[done].mean(axis=0).round(4).tolist(),
        "mean_spread_mm": dict(zip(skeleton.joint_names, result.spread_mm[done].mean(axis=0).round(1).tolist())),
        "seconds_per_frame": float(result.seconds[done].mean()),
        "evaluations_per_frame": float(result.evaluations[done].mean()),
    } | ({"ambiguous_frames": ambiguous_frames(result)} if result.hypothesis_shift_mm is not None else {})
      | ({"detection": detection_summary(result)} if result.notes is not None else {})
      | ({"widths": dict(zip(WIDTH_NAMES, np.round(result.widths, 4).tolist()))} if result.widths is not None else {})
      | ({"surface_offsets_mm": surface_summary(result.surface)} if result.surface is not None else {})
      | ({"recovery": recovery_summary(result)} if result.lost is not None else {})))


def surface_summary(offsets):
    """The fitted surface's offsets in mm: mean and largest magnitude, share moved outwards."""
    offsets = 1000 * np.asarray(offsets, dtype=float)
    return {"mean_abs": round(float(np.abs(offsets).mean()), 1), "max_abs": round(float(np.abs(offsets).max()), 1),
            "outward_share": round(float(np.mean(offsets > 0)), 3)}


def ambiguous_frames(result):
    """Frames whose competing hypotheses (:mod:`addon.tracking.ambiguity`) raise the review flag."""
    from .review import track_flags

    return track_flags(result)["ambiguous"]


def recovery_summary(result):
    """Runs with recovery: the frames judged lost (and how often each reason fired), the frames where a
    re-initialisation from the visual hull was tried and where it was kept."""
    from .recovery import REASONS, mask_reasons

    lost = result.lost[:result.frames]
    flagged = np.flatnonzero(lost)
    return {"lost_frames": flagged.tolist(),
            "lost_reasons": {r: sum(r in mask_reasons(m) for m in lost[flagged]) for r in REASONS},
            "attempted_frames": np.flatnonzero(result.attempted[:result.frames]).tolist(),
            "recovered_frames": np.flatnonzero(result.recovered[:result.frames]).tolist()}


def detection_summary(result):
    """Detector-driven runs: candidates per frame, mean IK share and survival per layer, fallbacks."""
    done = slice(0, result.frames)
    counts = np.isfinite(result.candidates[done, :, 0]).sum(axis=1)
    shares = result.ik_share[done]
    share = [round(float(np.mean(col[np.isfinite(col)])), 3) if np.isfinite(col).any() else None for col in shares.T]
    reasons = {}
    for note in result.notes[done]:
        for part in filter(None, (p.strip() for p in str(note).split(";"))):
            reasons[part] = reasons.get(part, 0) + 1
    return {"frames_without_candidates": np.flatnonzero(counts == 0).tolist(),
            "mean_candidates": float(counts.mean()) if len(counts) else 0.0,
            "mean_ik_share_per_layer": share,
            "notes": dict(sorted(reasons.items(), key=lambda kv: -kv[1]))}


def write_outputs(result, skeleton, out_dir, fps=30.0, summary_extra=None):
    """Write ``track.npz`` (all arrays), ``joints.csv`` / ``joints.json`` (positions, mm), the
    per-joint spread side file ``spread.csv`` (mm) and ``summary.json`` (with ``summary_extra``'s
    entries); returns their paths."""
    from pathlib import Path

    from ..body.fileio import write_text_atomic

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    done = result.frames
    joints_mm = 1000.0 * result.joint_positions[:done]
    header = ["frame"] + [f"{name}_{axis}" for name in skeleton.joint_names for axis in "xyz"]
    rows = [",".join(header)] + [",".join([str(t)] + [f"{v:.2f}" for v in joints_mm[t].ravel()]) for t in range(done)]
    paths = {"joints_csv": out_dir / "joints.csv", "joints_json": out_dir / "joints.json",
             "spread_csv": out_dir / "spread.csv", "summary": out_dir / "summary.json", "arrays": out_dir / "track.npz"}
    write_text_atomic(paths["joints_csv"], "\n".join(rows) + "\n")
    write_text_atomic(paths["joints_json"], json.dumps({
        "units": "mm", "fps": fps, "joint_names": skeleton.joint_names,
        "frames": [{"frame": t, "observed": bool(result.observed[t]), "bimodal": bool(result.bimodal[t]),
                    "joints": dict(zip(skeleton.joint_names, joints_mm[t].round(2).tolist())),
                    "spread_mm": dict(zip(skeleton.joint_names, result.spread_mm[t].round(2).tolist()))}
                   for t in range(done)]}))
    spread = [",".join(["frame", "observed"] + skeleton.joint_names)] + [
        ",".join([str(t), str(int(result.observed[t]))] + [f"{v:.2f}" for v in result.spread_mm[t]]) for t in range(done)]
    write_text_atomic(paths["spread_csv"], "\n".join(spread) + "\n")
    write_text_atomic(paths["summary"], json.dumps(summary(result, skeleton) | (summary_extra or {}), indent=2))
    with atomic_path(paths["arrays"]) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **result.arrays(), dof_names=np.array(skeleton.dof_names),
                                joint_names=np.array(skeleton.joint_names))
    return paths
