"""One layered particle filter engine; its configuration selects SIR, APF, APF-AD, HPF, APO-HPF (§3.4).

Per frame and layer l (Alg. 3 and 5): resample the variables filtered so far (systematic,
Alg. 2), propagate with Gaussian diffusion (covariances of Alg. 4 with decay ν, or adaptive
diffusion eq. 3.20), evaluate the annealed likelihood ``p(z|x)^β_l`` (β fixed, geometric or
logarithmic schedules, or adapted to a target survival rate, eq. 3.17), normalise.  The estimate
is the posterior mean (eq. 3.11), optionally refined by Powell's method: layered optimisation
(§3.4.5).  Layers are DOF subsets χ_l whose union is the state (eq. 3.13); overlap is allowed.

The likelihood is any object with ``cost(states, region) → (P,)``, ``log_weights(costs, β)``,
``region(joints or None, mean_state)`` and ``available``; the engine holds no global state and draws every
random number from the generator it is given.
"""

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import minimize

from ..body.errors import InputError

ANNEALING = ("fixed", "geometric", "logarithmic", "survival")
DIFFUSION = ("gaussian", "adaptive")


@dataclass(frozen=True)
class Layer:
    """One layer: the variables χ_l it brings in, its particle count and its observation region.

    ``region_joints`` (joint indices) restrict the likelihood to boxes around those joints
    (approximate partitioning, eq. 3.33); None evaluates the whole body.  ``propagate`` False
    makes a re-weighting layer (the full-body layer of APO-HPF, §3.6.4).  ``mirror_share`` is the
    fraction of particles whose ``mirror_dofs`` (default χ_l) take the mirrored configuration of
    the opposite limbs: left/right hypotheses kept alive in the particle set.
    """

    name: str
    dofs: tuple
    particles: int
    region_joints: tuple | None = None
    propagate: bool = True
    mirror_share: float = 0.0
    mirror_dofs: tuple = ()


@dataclass(frozen=True)
class FilterConfig:
    """Everything that makes a variant: layers, diffusion, annealing, local optimisation."""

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
        covered = set()
        for layer in self.layers:
            if layer.particles < 1:
                raise InputError(f"layer {layer.name!r} needs at least one particle", source="filter config",
                                 where="particles")
            bad = [d for d in layer.dofs if not 0 <= d < len(sigma)]
            if bad:
                raise InputError(f"layer {layer.name!r}: DOF indices {bad} outside the {len(sigma)}-D state",
                                 source="filter config", where="dofs")
            covered.update(layer.dofs)
        missing = sorted(set(range(len(sigma))) - covered)
        if missing:
            raise InputError(f"layers must cover every variable (eq. 3.13); missing {missing}",
                             source="filter config", where="layers")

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
    """Per layer: survival rate (eq. 3.10), annealing exponent β; plus the evaluation count."""

    survival: list = field(default_factory=list)
    betas: list = field(default_factory=list)
    evaluations: int = 0
    observed: bool = True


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
    recent layer that includes it); variables of later layers get 0.
    """
    D = len(config.sigma)
    out = np.zeros((len(config.layers), D))
    last = np.full(D, -1)
    for l, layer in enumerate(config.layers):
        last[list(layer.dofs)] = l
        seen = last >= 0
        out[l, seen] = config.sigma[seen] * config.decay ** (l - last[seen])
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


class LayeredParticleFilter:
    """The layered particle filter of §3.4.2 on a D-dimensional box-bounded state."""

    def __init__(self, config, lower, upper, mirror_permutation=None, mirror_sign=None):
        self.config = config
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.sigmas = layer_sigmas(config)
        self.mirror_permutation = mirror_permutation
        self.mirror_sign = mirror_sign
        if any(layer.mirror_share > 0 for layer in config.layers) and mirror_permutation is None:
            raise InputError("mirror_share needs the skeleton's mirror map", source="filter config",
                             where="mirror_share")

    def initial_set(self, state, rng, spread=1.0):
        """N particles around a known state: Gaussian with the base σ·spread, clipped to the limits."""
        n = self.config.layers[0].particles
        states = state + rng.standard_normal((n, len(state))) * self.config.sigma * spread
        states[0] = state
        return ParticleSet(np.clip(states, self.lower, self.upper), np.full(n, 1.0 / n))

    def step(self, particles, likelihood, rng):
        """Filter one frame: returns the new particle set, the estimate and diagnostics."""
        config = self.config
        diagnostics = FrameDiagnostics(observed=bool(likelihood.available))
        filtered = np.ones(len(config.sigma), dtype=bool)  # at l = 0 the previous frame filtered all
        states, weights = particles.states, particles.weights
        for l, layer in enumerate(config.layers):
            mean = weights @ states
            index = systematic_resample(weights, layer.particles, rng)
            resampled = states.copy() if len(states) == layer.particles else states[index]
            resampled[:, filtered] = states[index][:, filtered]
            states = resampled
            if layer.mirror_share > 0:
                states = self._mirror_hypotheses(states, layer, rng)
            if layer.propagate:
                states = self._propagate(states, l, rng)
            if not likelihood.available:
                weights = np.full(len(states), 1.0 / len(states))
                diagnostics.survival.append(1.0)
                diagnostics.betas.append(0.0)
                filtered = self.sigmas[l] > 0
                continue
            region = likelihood.region(layer.region_joints, mean)
            costs = likelihood.cost(states, region)
            diagnostics.evaluations += len(states)
            log_likelihood = likelihood.log_weights(costs, 1.0)
            beta = scheduled_beta(config, l)
            if config.annealing == "survival":
                beta = survival_beta(log_likelihood, config.survival_target, beta)
            weights = normalise(beta * log_likelihood)
            diagnostics.survival.append(float(survival_rate(weights)))
            diagnostics.betas.append(float(beta))
            filtered = self.sigmas[l] > 0
        result = ParticleSet(states, weights)
        estimate = result.mean()
        if config.local_opt and likelihood.available:
            optimised, used = self.local_optimisation(estimate, likelihood)
            diagnostics.evaluations += used
            result = ParticleSet(np.clip(states + (optimised - estimate), self.lower, self.upper), weights)
            estimate = optimised
        return result, estimate, diagnostics

    def local_optimisation(self, start, likelihood):
        """Powell's conjugate directions from the posterior mean, in σ-scaled coordinates (§3.4.5).

        Returns the best pose evaluated (never worse than the start) and the evaluations used.
        """
        scale = np.where(self.config.sigma > 0, self.config.sigma, 1.0)
        region = likelihood.region(None, start)
        best = {"cost": np.inf, "pose": start, "count": 0}

        def objective(z):
            pose = np.clip(start + z * scale, self.lower, self.upper)
            cost = float(likelihood.cost(pose[None], region)[0])
            best["count"] += 1
            if cost < best["cost"]:
                best.update(cost=cost, pose=pose)
            return cost

        bounds = list(zip((self.lower - start) / scale, (self.upper - start) / scale))
        minimize(objective, np.zeros_like(start), method="Powell", bounds=bounds,
                 options={"maxfev": self.config.local_opt_evaluations, "xtol": 1e-2, "ftol": 1e-4})
        return best["pose"], best["count"]

    def _propagate(self, states, l, rng):
        """Gaussian diffusion with Σ_l of Alg. 4, or the adaptive covariance of eq. 3.20.

        Adaptive diffusion refines within a frame (layers l ≥ 1); the first layer keeps the
        Gaussian prediction Σ_0, or a particle set concentrated by the previous frame could not
        follow the motion (the sample covariance shrinks by α every layer).
        """
        sigma = self.sigmas[l]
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
