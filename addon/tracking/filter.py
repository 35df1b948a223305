"""One layered particle filter engine; its configuration selects SIR, APF, APF-AD, HPF, APO-HPF (§3.4),
the detector-driven DD-HPF variants (§3.5.2) and the upper-body depth mode (App. B).

Per frame and layer l (Alg. 3 and 5): resample the variables filtered so far (systematic,
Alg. 2), propagate with Gaussian diffusion (covariances of Alg. 4 with decay ν, or adaptive
diffusion eq. 3.20), evaluate the annealed likelihood ``p(z|x)^β_l`` (β fixed, geometric or
logarithmic schedules, or adapted to a target survival rate, eq. 3.17), normalise.  The estimate
is the posterior mean (eq. 3.11), optionally refined by a local optimisation (a batched compass
search instead of the thesis' Powell): layered optimisation (§3.4.5).  Layers are DOF subsets χ_l
whose union is the state (eq. 3.13); overlap is allowed.

The likelihood is any :class:`addon.tracking.likelihood.Likelihood` (the multi-view silhouettes,
the depth of one range sensor, the detection-refined cost, the bone-length cost); the guidance any
:class:`Guidance`.  The engine holds no global state and draws every random number from the
generator it is given.

Partial-body layers (App. B.1): a layer may leave DOFs alone (``frozen``: no diffusion there,
e.g. the other arm of the upper-body mode), evaluate only its own joints' box
(``region_descendants`` False, e.g. the torso without the arms) and, with
:attr:`FilterConfig.layer_estimates`, give the estimate of its own DOFs (eq. 3.11 over that
layer's posterior, restricted around the heaviest particle's ``mode_joints``).

Beyond the thesis (issue 18): a *motion model* mixing constant velocity into the zero-velocity
diffusion — a share :attr:`FilterConfig.velocity_share` of the particles is moved by the damped
last displacement of the estimate before Alg. 4's diffusion (the rest keep x_t = x_{t−1} + N(0, Σ_l));
a *widened search* — when the estimate's cost (its fit) exceeds :attr:`FilterConfig.widen_ratio`
× the recent fit, the frame is filtered again from the same particles with Σ_l ×
:attr:`FilterConfig.widen_factor` (an annealing restart) and the better fit is kept; and *facing
hypotheses* — a share :attr:`Layer.turn_share` of a layer's particles takes the front/back
reflection of its pose (the reflection through the body's coronal plane: the left/right mirror,
then a turn about the vertical through the pelvis), the one ambiguity a silhouette seen along
the facing axis cannot resolve.

Coarse layers (issue 18, beyond the thesis): the layers count silhouette mismatches on every
:attr:`FilterConfig.layer_stride`-th pixel of every such row (× stride², an estimate of the whole
count; renderers that cannot draw coarse count every pixel) — a quarter of the pixels to fill at
2 — while the local optimisation and the fit of the estimate count every pixel: coarse to fine.
Measured in benchmarks/bench_speed.py (CPU and MPJPE, stride 1 against 2).

Detector-driven layers (DD-HPF, §3.5.2): a layer naming ``effectors`` mixes IK particles into its
propagation when the frame's *guidance* (a :class:`Guidance`: multi-view part detections,
:class:`addon.tracking.detection.DetectionGuidance`, or one depth image's geodesic extrema,
:class:`addon.tracking.upper_body.GeodesicGuidance`) has an assigned detection for them
(eq. 3.23).  The IK share α' = 1 − α follows the IK survival rate — the posterior weight on IK
particles: above 0.5 it grows by ``ik_share_step``, below it shrinks, within [``ik_min_share``,
1 − ``ik_min_share``].  A ``refine`` layer re-weights with
C_fg + κ·C_dd (eq. 3.35, §3.6.5).  Without guidance these layers are plain HPF layers.
"""

from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

import numpy as np

from ..body.errors import InputError
from ..body.skeleton import matrix_to_rotation_vector, rotation_vector_to_matrix

ANNEALING = ("fixed", "geometric", "logarithmic", "survival")
# the layers' silhouette counts on every 2nd pixel of every 2nd row (module docstring, benchmarks/bench_speed.py)
LAYER_STRIDE = 2
DIFFUSION = ("gaussian", "adaptive")


@dataclass(frozen=True)
class Layer:
    """One layer: the variables χ_l it brings in, its particle count and its observation region.

    ``region_joints`` (joint indices) restrict the likelihood to boxes around those joints
    (approximate partitioning, eq. 3.33); None evaluates the whole body.  ``propagate`` False
    makes a re-weighting layer (the full-body layer of APO-HPF, §3.6.4).  ``mirror_share`` is the
    fraction of particles whose ``mirror_dofs`` (default χ_l) take the mirrored configuration of
    the opposite limbs: left/right hypotheses kept alive in the particle set.  ``effectors``
    (names) get IK particles from their detections and ``refine`` adds the detection cost
    (detector-driven filters; out of the repr, which fingerprints checkpoints, unless used).

    Partial-body layers (App. B.1, out of the repr): ``frozen`` DOFs get no diffusion in this
    layer (σ = 0 in Alg. 4's Σ_l), ``region_descendants`` False boxes only ``region_joints``
    themselves, and ``mode_joints`` (joint indices) restrict the layer's estimate to the
    particles whose joints lie within :attr:`FilterConfig.mode_radius` of the heaviest one's.
    """

    name: str
    dofs: tuple
    particles: int
    region_joints: tuple | None = None
    propagate: bool = True
    mirror_share: float = 0.0
    mirror_dofs: tuple = ()
    effectors: tuple = field(default=(), repr=False)
    refine: bool = field(default=False, repr=False)
    frozen: tuple = field(default=(), repr=False)
    region_descendants: bool = field(default=True, repr=False)
    mode_joints: tuple = field(default=(), repr=False)
    turn_share: float = field(default=0.0, repr=False)


@dataclass(frozen=True)
class FilterConfig:
    """Everything that makes a variant: layers, diffusion, annealing, local optimisation.

    ``layer_estimates`` True takes each layer's DOFs from that layer's posterior (in layer
    order, the last layer to bring a DOF in wins) instead of the final set's mean (eq. 3.11):
    the torso of the upper-body mode is not averaged again over the arm layers' weights.
    """

    layers: tuple
    sigma: np.ndarray
    decay: float = 0.5
    diffusion: str = "gaussian"
    adaptive_alpha: float = 0.2
    adaptive_rho: float = 1e-4
    annealing: str = "fixed"
    beta: float = 1.0
    beta_rate: float = 0.7
    survival_target: float = 0.5
    local_opt: bool = False
    local_opt_evaluations: int = 300
    ik_share: float = field(default=0.5, repr=False)
    ik_share_step: float = field(default=0.05, repr=False)
    ik_min_share: float = field(default=0.25, repr=False)
    kappa: float = field(default=2.0, repr=False)
    layer_estimates: bool = field(default=False, repr=False)
    mode_radius: float = field(default=0.1, repr=False)
    velocity_share: float = field(default=0.0, repr=False)
    velocity_damping: float = field(default=0.8, repr=False)
    widen_ratio: float = field(default=0.0, repr=False)
    widen_factor: float = field(default=2.0, repr=False)
    layer_stride: int = LAYER_STRIDE

    def __post_init__(self):
        sigma = np.asarray(self.sigma, dtype=float)
        object.__setattr__(self, "sigma", sigma)
        if not self.layers:
            raise InputError("a filter needs at least one layer", source="filter config", where="layers")
        if self.diffusion not in DIFFUSION:
            raise InputError(f"diffusion must be one of {DIFFUSION}, got {self.diffusion!r}",
                             source="filter config", where="diffusion")
        if self.annealing not in ANNEALING:
            raise InputError(f"annealing must be one of {ANNEALING}, got {self.annealing!r}",
                             source="filter config", where="annealing")
        if not 0 < self.decay <= 1:
            raise InputError(f"decay ν must be in (0, 1], got {self.decay}", source="filter config", where="decay")
        if not 0 < self.survival_target < 1:
            raise InputError(f"survival target must be in (0, 1), got {self.survival_target}",
                             source="filter config", where="survival_target")
        if not 0 <= self.ik_min_share <= 0.5 or not self.ik_min_share <= self.ik_share <= 1 - self.ik_min_share:
            raise InputError(f"IK shares need 0 ≤ ik_min_share ≤ ik_share ≤ 1 − ik_min_share, got "
                             f"{self.ik_min_share} and {self.ik_share}", source="filter config", where="ik_share")
        if not 0 <= self.velocity_share <= 1 or not 0 <= self.velocity_damping <= 1:
            raise InputError(f"velocity share and damping must be in [0, 1], got {self.velocity_share} and "
                             f"{self.velocity_damping}", source="filter config", where="velocity_share")
        if self.widen_ratio < 0 or self.widen_factor < 1:
            raise InputError(f"widen_ratio must be ≥ 0 and widen_factor ≥ 1, got {self.widen_ratio} and "
                             f"{self.widen_factor}", source="filter config", where="widen_ratio")
        if not (isinstance(self.layer_stride, int | np.integer) and self.layer_stride >= 1):
            raise InputError(f"layer_stride must be an integer ≥ 1, got {self.layer_stride!r}", source="filter config",
                             where="layer_stride")
        if self.kappa < 0 or self.ik_share_step < 0:
            raise InputError("kappa and ik_share_step must be ≥ 0", source="filter config", where="kappa")
        covered = set()
        for layer in self.layers:
            if layer.particles < 1:
                raise InputError(f"layer {layer.name!r} needs at least one particle", source="filter config",
                                 where="particles")
            bad = [d for d in layer.dofs + layer.frozen if not 0 <= d < len(sigma)]
            if bad:
                raise InputError(f"layer {layer.name!r}: DOF indices {bad} outside the {len(sigma)}-D state",
                                 source="filter config", where="dofs")
            if not 0 <= layer.mirror_share <= 1 or not 0 <= layer.turn_share <= 1:
                raise InputError(f"layer {layer.name!r}: mirror and turn shares must be in [0, 1]",
                                 source="filter config", where="turn_share")
            covered.update(layer.dofs)
        missing = sorted(set(range(len(sigma))) - covered)
        if missing:
            raise InputError(f"layers must cover every variable (eq. 3.13); missing {missing}",
                             source="filter config", where="layers")

    @property
    def detector_driven(self):
        """True when some layer uses detections (IK particles or the refinement cost)."""
        return any(layer.effectors or layer.refine for layer in self.layers)

    def detection_signature(self):
        """The detection settings left out of the repr (for checkpoint fingerprints)."""
        return ([(layer.effectors, layer.refine) for layer in self.layers],
                (self.ik_share, self.ik_share_step, self.ik_min_share, self.kappa))

    def motion_signature(self):
        """The motion-model, widening and facing settings left out of the repr ('' at their defaults:
        checkpoints of runs without them keep their fingerprint)."""
        values = (self.velocity_share, self.velocity_damping, self.widen_ratio, self.widen_factor,
                  tuple(layer.turn_share for layer in self.layers))
        defaults = (0.0, 0.8, 0.0, 2.0, (0.0,) * len(self.layers))
        return "" if values == defaults else repr(values)

    @property
    def evaluations(self):
        """Likelihood evaluations per frame (particles over layers, plus the local-optimisation budget)."""
        return sum(layer.particles for layer in self.layers) + (self.local_opt_evaluations if self.local_opt else 0)

    def with_budget(self, evaluations):
        """The same variant with particle counts scaled to a total of ``evaluations`` per frame."""
        total = sum(layer.particles for layer in self.layers)
        layers = tuple(replace(layer, particles=max(1, int(round(layer.particles * evaluations / total))))
                       for layer in self.layers)
        return replace(self, layers=layers)


@dataclass
class ParticleSet:
    """Particles (N×D) and their normalised weights (N,)."""

    states: np.ndarray
    weights: np.ndarray

    def mean(self):
        """Posterior mean estimate (eq. 3.11)."""
        return self.weights @ self.states


@dataclass
class FrameDiagnostics:
    """Per layer: survival rate (eq. 3.10), annealing exponent β; plus the evaluation count.

    Detector-driven layers add, by layer index, the IK survival rate and the IK share for the
    next frame, and ``notes`` say where a layer fell back to plain HPF and why.
    """

    survival: list = field(default_factory=list)
    betas: list = field(default_factory=list)
    evaluations: int = 0
    observed: bool = True
    ik_survival: dict = field(default_factory=dict)
    ik_share: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    fit: float = float("nan")
    widened: bool = False


def survival_rate(weights):
    """α = 1 / (N Σ w²) of normalised weights (eq. 3.10)."""
    weights = np.asarray(weights)
    return 1.0 / (len(weights) * np.sum(weights ** 2))


def normalise(log_weights):
    """Normalised weights from log weights (stable)."""
    w = np.exp(log_weights - np.max(log_weights))
    return w / w.sum()


def systematic_resample(weights, n, rng):
    """Indices of ``n`` draws by systematic resampling: one u_0 ~ U[0, 1/n), then steps of 1/n (Alg. 2)."""
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0
    u = (rng.uniform(0.0, 1.0 / n) + np.arange(n) / n)
    return np.searchsorted(cdf, u, side="right").clip(0, len(weights) - 1)


def layer_sigmas(config):
    """Diffusion standard deviations per layer (L×D) by Alg. 4.

    A variable brought in by layer l' gets σ at l' and ν^(l−l')·σ at later layers (l' the most
    recent layer that includes it); variables of later layers, and the layer's ``frozen`` ones,
    get 0.
    """
    D = len(config.sigma)
    out = np.zeros((len(config.layers), D))
    last = np.full(D, -1)
    for l, layer in enumerate(config.layers):
        last[list(layer.dofs)] = l
        seen = last >= 0
        out[l, seen] = config.sigma[seen] * config.decay ** (l - last[seen])
        out[l, list(layer.frozen)] = 0.0
    return out


def scheduled_beta(config, l):
    """β_l of the fixed, geometric or logarithmic schedules (eq. 3.16); ``config.beta`` is the last β."""
    L = len(config.layers)
    if config.annealing == "geometric":
        return config.beta * config.beta_rate ** (L - 1 - l)
    if config.annealing == "logarithmic":
        return config.beta * np.log(2 + l) / np.log(1 + L)
    return config.beta


def survival_beta(log_likelihood, target, beta_max):
    """β in (0, β_max] with survival rate α(β) = α_target (eq. 3.17), by bisection on log β."""
    if survival_rate(normalise(beta_max * log_likelihood)) >= target:
        return beta_max
    lo, hi = np.log(beta_max) - 30.0, np.log(beta_max)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if survival_rate(normalise(np.exp(mid) * log_likelihood)) >= target:
            lo = mid
        else:
            hi = mid
    return float(np.exp(lo))


@runtime_checkable
class Guidance(Protocol):
    """One frame's detections as the engine uses them (DD-HPF, §3.5.2): the multi-view part
    detections (:class:`addon.tracking.detection.DetectionGuidance`) or the geodesic extrema of
    one depth image (:class:`addon.tracking.upper_body.GeodesicGuidance`)."""

    def share(self, layer_index, default):
        """The IK share α' = 1 − α of a layer, carried from the previous frame (``default`` at first)."""

    def propose(self, layer, states, share, rng):
        """IK particles (eq. 3.23): ``(states, IK mask (P,) bool or None for plain HPF, note)``."""

    def refinement(self, likelihood, kappa):
        """The refinement layer's likelihood (eq. 3.35) and a note: ``(likelihood, note)``."""


class LayeredParticleFilter:
    """The layered particle filter of §3.4.2 on a D-dimensional box-bounded state."""

    def __init__(self, config, lower, upper, mirror_permutation=None, mirror_sign=None):
        self.config = config
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.sigmas = layer_sigmas(config)
        self.mirror_permutation = mirror_permutation
        self.mirror_sign = mirror_sign
        if any(layer.mirror_share > 0 or layer.turn_share > 0 for layer in config.layers) \
                and mirror_permutation is None:
            raise InputError("mirror and turn shares need the skeleton's mirror map", source="filter config",
                             where="mirror_share")

    def initial_set(self, state, rng, spread=1.0):
        """N particles around a known state: Gaussian with the base σ·spread, clipped to the limits."""
        n = self.config.layers[0].particles
        states = state + rng.standard_normal((n, len(state))) * self.config.sigma * spread
        states[0] = state
        return ParticleSet(np.clip(states, self.lower, self.upper), np.full(n, 1.0 / n))

    def step(self, particles, likelihood, rng, guidance=None, velocity=None, reference_fit=None):
        """Filter one frame: returns the new particle set, the estimate and diagnostics.

        ``guidance`` (the frame's detections, a :class:`Guidance`; see the module docstring)
        drives the layers with effectors and the refinement layers; None runs them as plain layers.
        ``velocity`` (D,: the last displacement of the estimate) feeds the constant-velocity share;
        ``reference_fit`` (the recent fit) triggers the widened search.  The diagnostics carry the
        estimate's cost (``fit``, whole body; its one evaluation is outside ``evaluations``, the
        filter's budget) and whether the widened pass was kept.
        """
        result, estimate, diagnostics = self._filter(particles, likelihood, rng, guidance, velocity, 1.0)
        if not likelihood.available:
            return result, estimate, diagnostics
        diagnostics.fit = self.fit(estimate, likelihood)  # one evaluation outside the filter's budget
        ratio = self.config.widen_ratio
        if ratio > 0 and reference_fit is not None and np.isfinite(reference_fit) and \
                diagnostics.fit > ratio * reference_fit:
            wide = self._filter(particles, likelihood, rng, guidance, velocity, self.config.widen_factor)
            wide[2].fit = self.fit(wide[1], likelihood)
            wide[2].evaluations += diagnostics.evaluations
            if wide[2].fit < diagnostics.fit:
                wide[2].widened = True
                return wide
            diagnostics.evaluations = wide[2].evaluations
        return result, estimate, diagnostics

    @staticmethod
    def fit(pose, likelihood):
        """The whole-body cost of one pose (the fit the widened search and the review flags watch)."""
        return float(likelihood.cost(pose[None], likelihood.region(None, pose, True))[0])

    def _filter(self, particles, likelihood, rng, guidance, velocity, widen):
        """One pass of the layers over a frame (Alg. 3 and 5), with the diffusion Σ_l × ``widen``."""
        config = self.config
        diagnostics = FrameDiagnostics(observed=bool(likelihood.available))
        filtered = np.ones(len(config.sigma), dtype=bool)  # at l = 0 the previous frame filtered all
        states, weights = particles.states, particles.weights
        layer_estimates = []
        for l, layer in enumerate(config.layers):
            mean = weights @ states
            index = systematic_resample(weights, layer.particles, rng)
            resampled = states.copy() if len(states) == layer.particles else states[index]
            resampled[:, filtered] = states[index][:, filtered]
            states = resampled
            if l == 0 and velocity is not None and config.velocity_share > 0:
                states = self._constant_velocity(states, velocity, rng)
            if layer.mirror_share > 0:
                states = self._mirror_hypotheses(states, layer, rng)
            if layer.turn_share > 0:
                states = self._facing_hypotheses(states, layer, rng)
            if layer.propagate:
                states = self._propagate(states, l, rng, widen)
            filtered = self.sigmas[l] > 0
            if not likelihood.available:
                weights = np.full(len(states), 1.0 / len(states))
                diagnostics.survival.append(1.0)
                diagnostics.betas.append(0.0)
                layer_estimates.append(weights @ states)
                continue
            ik, evaluator = None, likelihood
            if layer.effectors or layer.refine:
                states, ik, evaluator = self._detector_driven(l, layer, states, likelihood, guidance, rng, diagnostics)
            region = evaluator.region(layer.region_joints, mean, layer.region_descendants)
            if config.layer_stride > 1 and hasattr(region, "stride"):  # coarse layers (module docstring)
                region = replace(region, stride=config.layer_stride)
            costs = evaluator.cost(states, region)
            diagnostics.evaluations += len(states)
            log_likelihood = evaluator.log_weights(costs, 1.0)
            beta = scheduled_beta(config, l)
            if config.annealing == "survival":
                beta = survival_beta(log_likelihood, config.survival_target, beta)
            weights = normalise(beta * log_likelihood)
            diagnostics.survival.append(float(survival_rate(weights)))
            diagnostics.betas.append(float(beta))
            if ik is not None:
                self._adapt_ik_share(l, weights, ik, guidance, diagnostics)
            layer_estimates.append(self._layer_estimate(layer, states, weights, likelihood))
        result = ParticleSet(states, weights)
        estimate = result.mean()
        if config.layer_estimates:
            for layer, layer_estimate in zip(config.layers, layer_estimates):
                estimate[list(layer.dofs)] = layer_estimate[list(layer.dofs)]
        if config.local_opt and likelihood.available:
            optimised, used = self.local_optimisation(estimate, likelihood)
            diagnostics.evaluations += used
            result = ParticleSet(np.clip(states + (optimised - estimate), self.lower, self.upper), weights)
            estimate = optimised
        return result, estimate, diagnostics

    def _layer_estimate(self, layer, states, weights, likelihood):
        """A layer's posterior mean (eq. 3.11); with ``mode_joints``, over the particles whose joints
        lie within ``mode_radius`` of the heaviest particle's (None unless ``layer_estimates``).

        An arm's posterior is often bimodal — IK particles at a wrong detection against regular
        particles at the arm, or an arm in front of against beside the chest — and the mean of two
        modes' joint angles is a pose in neither (measured: a 0.25 m hand error in one frame of
        the upper-body punches).  The particles themselves keep both modes for the next frame.
        """
        if not self.config.layer_estimates:
            return None
        if not layer.mode_joints:
            return weights @ states
        joints = likelihood.joint_positions(states)[:, list(layer.mode_joints)]
        best = joints[np.argmax(weights)]
        near = np.all(np.linalg.norm(joints - best, axis=-1) <= self.config.mode_radius, axis=1)
        return (weights[near] / weights[near].sum()) @ states[near]

    def _detector_driven(self, l, layer, states, likelihood, guidance, rng, diagnostics):
        """IK particles and the refinement cost of one layer: (states, IK mask or None, likelihood)."""
        ik, evaluator, note = None, likelihood, ""
        if guidance is None:
            note = "no detector (κ = 0)" if layer.refine else "no detector (plain HPF)"
        else:
            if layer.effectors:
                share = guidance.share(l, self.config.ik_share)
                states, ik, note = guidance.propose(layer, states, share, rng)
                states = np.clip(states, self.lower, self.upper)
            if layer.refine:
                evaluator, note = guidance.refinement(likelihood, self.config.kappa)
        if note:
            diagnostics.notes.append(f"{layer.name}: {note}")
        return states, ik, evaluator

    def _adapt_ik_share(self, l, weights, ik, guidance, diagnostics):
        """IK survival rate (weight on IK particles) and the share of IK particles it sets for the next frame."""
        config = self.config
        rate = float(weights[ik].sum())
        share = guidance.share(l, config.ik_share) + (config.ik_share_step if rate > 0.5 else -config.ik_share_step)
        diagnostics.ik_survival[l] = rate
        diagnostics.ik_share[l] = float(np.clip(share, config.ik_min_share, 1 - config.ik_min_share))

    def local_optimisation(self, start, likelihood):
        """Local optimisation from the posterior mean (§3.4.5), in σ-scaled coordinates: a compass
        search whose coordinate steps are evaluated together, as one population per round, instead
        of Powell's serial line searches (the renderer draws a batch for little more than one pose).

        Each round tries ±s along every diffused DOF from the current point, then the move that
        takes every improving step at once and half of it; the best pose of the round becomes the
        current point, and s halves after a round without improvement (s starts at 0.5 σ).
        Rounds run while ``local_opt_evaluations`` allows a whole one.  Returns the best pose
        evaluated (never worse than the start) and the evaluations used.
        """
        sigma = self.config.sigma
        active = np.flatnonzero(sigma > 0)
        region = likelihood.region(None, start, True)

        def evaluate(offsets):
            poses = start + offsets
            poses = np.clip(poses, self.lower, self.upper)
            return poses, likelihood.cost(poses, region)

        poses, costs = evaluate(np.zeros((1, len(start))))
        pose, cost, used = poses[0], float(costs[0]), 1
        per_round = 2 * len(active) + 2
        step = 0.5
        steps = np.zeros((2 * len(active), len(start)))
        steps[np.arange(len(active)), active] = sigma[active]
        steps[len(active) + np.arange(len(active)), active] = -sigma[active]
        while used + per_round <= self.config.local_opt_evaluations:
            offset = pose - start
            trials, trial_costs = evaluate(offset + step * steps)
            better = trial_costs < cost
            move = (better[:len(active), None] * steps[:len(active)] + better[len(active):, None] * steps[len(active):])
            both = better[:len(active)] & better[len(active):]  # both directions improve: the better one
            move[both] = np.where((trial_costs[:len(active)] <= trial_costs[len(active):])[both, None],
                                  steps[:len(active)][both], steps[len(active):][both])
            combined, combined_costs = evaluate(offset + step * np.stack([move.sum(axis=0), 0.5 * move.sum(axis=0)]))
            used += per_round
            candidates = np.concatenate([trials, combined])
            candidate_costs = np.concatenate([trial_costs, combined_costs])
            best = int(np.argmin(candidate_costs))
            if candidate_costs[best] < cost:
                pose, cost = candidates[best], float(candidate_costs[best])
            else:
                step *= 0.5
        return pose, used

    def _constant_velocity(self, states, velocity, rng):
        """Move a ``velocity_share`` of the particles by the damped last displacement (constant velocity)."""
        chosen = rng.random(len(states)) < self.config.velocity_share
        states = states.copy()
        states[chosen] += self.config.velocity_damping * np.asarray(velocity, dtype=float)
        return np.clip(states, self.lower, self.upper)

    def _propagate(self, states, l, rng, widen=1.0):
        """Gaussian diffusion with Σ_l of Alg. 4 (× ``widen`` in a widened pass), or the adaptive
        covariance of eq. 3.20.

        Adaptive diffusion refines within a frame (layers l ≥ 1); the first layer keeps the
        Gaussian prediction Σ_0, or a particle set concentrated by the previous frame could not
        follow the motion (the sample covariance shrinks by α every layer).
        """
        sigma = self.sigmas[l] * widen
        active = np.flatnonzero(sigma > 0)
        if self.config.diffusion == "adaptive" and l > 0 and len(states) > 1:
            x = states[:, active]
            centred = x - x.mean(axis=0)
            cov = self.config.adaptive_alpha / (len(x) - 1) * (
                self.config.adaptive_rho * np.eye(len(active)) + centred.T @ centred)
            noise = rng.standard_normal((len(x), len(active))) @ np.linalg.cholesky(cov).T
        else:
            noise = rng.standard_normal((len(states), len(active))) * sigma[active]
        states = states.copy()
        states[:, active] += noise
        return np.clip(states, self.lower, self.upper)

    def _mirror_hypotheses(self, states, layer, rng):
        """Give a share of particles the mirrored configuration of the opposite limbs."""
        dofs = np.array(layer.mirror_dofs or layer.dofs)
        chosen = rng.random(len(states)) < layer.mirror_share
        states = states.copy()
        source = self.mirror_permutation[dofs]
        states[np.ix_(chosen, dofs)] = states[np.ix_(chosen, source)] * self.mirror_sign[dofs]
        return np.clip(states, self.lower, self.upper)

    def _facing_hypotheses(self, states, layer, rng):
        """Give a ``turn_share`` of particles the front/back reflection of their pose: the left/right
        mirror (x → −x), then the turn about the vertical through the pelvis that makes it the
        reflection through the body's coronal plane (Rz(2θ) ∘ mirror, θ the facing direction's angle)."""
        chosen = np.flatnonzero(rng.random(len(states)) < layer.turn_share)
        if not len(chosen):
            return states
        states = states.copy()
        pose = states[chosen]
        mirrored = pose[:, self.mirror_permutation] * self.mirror_sign
        forward = rotation_vector_to_matrix(pose[:, 3:6]) @ np.array([0.0, -1.0, 0.0])
        theta = np.arctan2(forward[:, 1], forward[:, 0])
        turn = rotation_vector_to_matrix(np.outer(2 * theta, [0.0, 0.0, 1.0]))
        mirrored[:, 3:6] = matrix_to_rotation_vector(turn @ rotation_vector_to_matrix(mirrored[:, 3:6]))
        mirrored[:, :3] = pose[:, :3]
        states[chosen] = mirrored
        return np.clip(states, self.lower, self.upper)
