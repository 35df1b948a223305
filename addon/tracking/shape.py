"""The subject's shape: bone lengths and limb / torso widths, estimated from silhouettes (thesis §3.7, [ACP10]).

The anthropometric layer of §3.7 runs the same layered particle filter as the tracker, over
anthropometric variables at known poses instead of pose variables: here the scale factors of
:data:`LENGTH_GROUPS` (of the start lengths) and the width factors of :data:`WIDTH_PARAMETERS`
(of the default body's cross-sections; 1 everywhere is the default body), jointly over the
silhouettes of several frames (issue 18, item 2).

A width factor widens the cross-section of the bones its joints name (a bone is named after its
head joint), radially about the bone's axis: the torso has a width (left–right, the rest frame's
x) and a depth (front–back), every limb group one factor for both.  Left and right share a
factor.  Renderers take them through ``with_widths`` (:class:`addon.tracking.render.CapsuleRenderer`
scales its capsule radii, :class:`addon.tracking.render.MeshRenderer` the skinned mesh's
cross-sections through :func:`addon.body.skinning.rest_fit`); a joint added to the skeleton (a
clavicle, a chest) joins a group with one line in these tables.

:func:`fit_shape` is the whole procedure of ``track --estimate-shape``: the shape at the first
pose, the first K frames tracked with it, the shape again over those K frames at their tracked
poses; :func:`addon.tracking.track.track` then tracks every frame (those K again) with it.
"""

from dataclasses import dataclass

import numpy as np

from ..body.errors import InputError
from .filter import FilterConfig, Layer, LayeredParticleFilter

# anthropometric groups: a scale factor per group multiplies the default lengths of its joints
LENGTH_GROUPS = (
    ("torso", ("spine", "neck", "lshoulder", "rshoulder", "lhip", "rhip")),
    ("head", ("head_top",)),
    ("upper arms", ("lelbow", "relbow")),
    ("forearms", ("lwrist", "rwrist", "lhand", "rhand")),
    ("thighs", ("lknee", "rknee")),
    ("shins", ("lankle", "rankle", "ltoe", "rtoe")),
)

TORSO_BONES = ("pelvis", "spine")
# width parameters: name, the joints whose bones (mesh) and capsules starting there it widens, and
# the cross-section axis it scales ("width": the bone's lateral axis, "depth": the other, "both")
WIDTH_PARAMETERS = (
    ("torso width", TORSO_BONES, "width"),
    ("torso depth", TORSO_BONES, "depth"),
    ("head", ("neck",), "both"),
    ("upper arms", ("lshoulder", "rshoulder"), "both"),
    ("forearms", ("lelbow", "relbow", "lwrist", "rwrist"), "both"),
    ("thighs", ("lhip", "rhip"), "both"),
    ("shins", ("lknee", "rknee", "lankle", "rankle"), "both"),
)
WIDTH_NAMES = tuple(name for name, _, _ in WIDTH_PARAMETERS)
WIDTH_BOUNDS = (0.5, 1.6)
WIDTH_SIGMA = 0.15  # the diffusion of the width factors in the first layer (decays by 0.7 a layer)
LENGTH_BOUNDS = (0.8, 1.25)
SHAPE_FRAMES = 5  # the first K frames the shape is fitted over


def validate_widths(widths, source="widths"):
    """Width factors as an array (W,) or (P×W), finite and positive; an InputError otherwise."""
    widths = np.asarray(widths, dtype=float)
    if widths.shape[-1:] != (len(WIDTH_NAMES),) or widths.ndim > 2 or not np.all(np.isfinite(widths)) or \
            np.any(widths <= 0):
        raise InputError(f"expected {len(WIDTH_NAMES)} positive width factors ({', '.join(WIDTH_NAMES)}) per row, "
                         f"got shape {widths.shape}", source=source)
    return widths


def cross_factors(names, widths):
    """Cross-section factors (…×N×2: lateral, other axis) of the bones or capsules starting at the
    joints ``names`` for width factors (…×W); 1 where no parameter names the joint."""
    index = np.full((len(names), 2), len(WIDTH_NAMES))
    for p, (_, joints, axis) in enumerate(WIDTH_PARAMETERS):
        for n, name in enumerate(names):
            if name in joints:
                index[n, [0, 1] if axis == "both" else [0] if axis == "width" else [1]] = p
    widths = np.asarray(widths, dtype=float)
    padded = np.concatenate([widths, np.ones(widths.shape[:-1] + (1,))], axis=-1)
    return padded[..., index]


@dataclass(frozen=True)
class Shape:
    """An anthropometric estimate: bone lengths (J,, m), width factors (W,, :data:`WIDTH_NAMES`; None:
    the body's own) and, for a mesh, the fitted surface's offsets (V,, m; :mod:`addon.tracking.surface_fit`)."""

    bone_lengths: np.ndarray
    widths: np.ndarray | None
    surface: np.ndarray | None = None


class _AnthropometricLikelihood:
    """The silhouette cost, averaged over frames at fixed poses, as a function of anthropometric
    factors (P×(G+W): the length factors of :data:`LENGTH_GROUPS` of the ``start`` lengths, then,
    with a ``renderer``, the width factors): a :class:`addon.tracking.likelihood.Likelihood` over them.
    ``likelihoods`` are per frame; with a renderer, ``frame_likelihood(k, renderer)`` rebuilds frame
    k's on the renderer widened to each particle's factors."""

    def __init__(self, likelihoods, poses, skeleton, start=None, renderer=None, frame_likelihood=None):
        self.likelihoods, self.poses, self.skeleton = likelihoods, np.atleast_2d(poses), skeleton
        self.renderer, self.frame_likelihood = renderer, frame_likelihood
        self.default = skeleton.default_lengths if start is None else np.asarray(start, dtype=float)
        self.available = any(likelihood.available for likelihood in likelihoods)
        self.members = np.zeros((len(LENGTH_GROUPS), skeleton.n_joints))
        for g, (_, joints) in enumerate(LENGTH_GROUPS):
            for joint in joints:
                if joint in skeleton.joint_index:
                    self.members[g, skeleton.joint_index[joint]] = 1.0
        self.untouched = 1.0 - self.members.sum(axis=0)

    def lengths(self, factors):
        """Bone lengths (P×J) for factors (P×…): each group's joints scaled, the rest at the start lengths."""
        return self.default * (np.atleast_2d(factors)[:, :len(LENGTH_GROUPS)] @ self.members + self.untouched)

    def cost(self, factors, region=None):
        factors = np.atleast_2d(factors)
        lengths = self.lengths(factors)
        likelihoods = self.likelihoods
        if self.renderer is not None:
            widened = self.renderer.with_widths(factors[:, len(LENGTH_GROUPS):])
            likelihoods = [self.frame_likelihood(k, widened) for k in range(len(likelihoods))]
        costs = [likelihood.cost_at_lengths(np.broadcast_to(pose, (len(factors), len(pose))), lengths)
                 for likelihood, pose in zip(likelihoods, self.poses) if likelihood.available]
        return np.mean(costs, axis=0)

    def log_weights(self, costs, beta=1.0):
        return self.likelihoods[0].log_weights(costs, beta)

    def region(self, joints, mean, descendants=True):
        """The whole image (None): the subject's extent changes with the factors."""

    def joint_positions(self, factors):
        """Joint positions (P×J×3) of the first pose at the factors' lengths."""
        factors = np.atleast_2d(factors)
        return self.skeleton.joint_positions(np.broadcast_to(self.poses[0], (len(factors), self.poses.shape[1])),
                                             self.lengths(factors))


def anthropometric_search(target, start, lower, upper, sigma, rng, particles=300, layers=10):
    """The annealed layered filter of §3.7 over anthropometric factors: one layer over every factor
    from ``start``, then annealing layers (β adapted to a survival rate of 0.5); the posterior mean."""
    dims = len(start)
    config = FilterConfig((Layer("anthropometry", tuple(range(dims)), particles),)
                          + tuple(Layer(f"annealing {l}", (), particles) for l in range(1, layers)),
                          np.asarray(sigma, dtype=float), decay=0.7, annealing="survival", survival_target=0.5)
    engine = LayeredParticleFilter(config, np.asarray(lower, dtype=float), np.asarray(upper, dtype=float))
    _, estimate, _ = engine.step(engine.initial_set(np.asarray(start, dtype=float), rng), target, rng)
    return estimate


def estimate_shape(skeleton, poses, likelihoods, rng, renderer=None, frame_likelihood=None, start=None,
                   widths=None, lengths=True, particles=300, layers=10, length_bounds=LENGTH_BOUNDS,
                   width_bounds=WIDTH_BOUNDS):
    """A :class:`Shape` from K frames jointly (``poses`` K×D held fixed, ``likelihoods`` per frame):
    the length factors of the ``start`` lengths (``lengths`` False: kept) and, with a ``renderer``
    (one with ``with_widths``) and ``frame_likelihood(k, renderer)``, the width factors from
    ``widths`` (default 1), by :func:`anthropometric_search` (§3.7)."""
    G, W = len(LENGTH_GROUPS), len(WIDTH_NAMES)
    start = skeleton.default_lengths if start is None else np.asarray(start, dtype=float)
    widths = np.ones(W) if widths is None else validate_widths(widths)
    if renderer is not None and not hasattr(renderer, "with_widths"):
        raise InputError(f"the {type(renderer).__name__} cannot draw other widths (no with_widths)", source="track",
                         where="estimate shape")
    target = _AnthropometricLikelihood(likelihoods, poses, skeleton, start, renderer, frame_likelihood)
    length_span = (1.0, 1.0) if not lengths else length_bounds
    if renderer is None:
        factors = anthropometric_search(target, np.ones(G), np.full(G, length_span[0]), np.full(G, length_span[1]),
                                        np.full(G, 0.06), rng, particles, layers)
        return Shape(target.lengths(factors)[0], widths)
    lower = np.concatenate([np.full(G, length_span[0]), np.full(W, width_bounds[0])])
    upper = np.concatenate([np.full(G, length_span[1]), np.full(W, width_bounds[1])])
    sigma = np.concatenate([np.full(G, 0.06 if lengths else 0.0), np.full(W, WIDTH_SIGMA)])
    factors = anthropometric_search(target, np.concatenate([np.ones(G), np.clip(widths, *width_bounds)]), lower,
                                    upper, sigma, rng, particles, layers)
    return Shape(target.lengths(factors)[0] if lengths else start, factors[G:])


def fit_shape(silhouettes, skeleton, rig, renderer, initial_pose, config, bone_lengths, seed=0, lengths=False,
              frames=SHAPE_FRAMES, likelihood_options=None, particles=300, layers=10):
    """The subject's :class:`Shape` from the first ``frames`` frames (issue 18, item 2; §3.7).  A mesh
    renderer (one with ``with_surface``) gets its surface fitted instead (:func:`fit_mesh_shape`);
    limb capsules their width factors:

    1. at the first pose, on frame 0 (the widths, and with ``lengths`` the length factors of ``bone_lengths``);
    2. the first ``frames`` frames tracked with that shape (``config``);
    3. again over those frames jointly, from the first estimate, at the first pose for frame 0 and
       the tracked poses for the others (the observed ones).

    Every random number comes from generators seeded by ``seed``: the same inputs give the same shape.
    """
    from .likelihood import SilhouetteLikelihood
    from .track import track

    options = likelihood_options or {}
    K = max(1, min(int(frames), len(silhouettes)))

    def frame_likelihood(k, drawn):
        return SilhouetteLikelihood(np.asarray(silhouettes[k]), skeleton, bone_lengths, drawn, rig, **options)

    if hasattr(renderer, "with_surface"):
        return fit_mesh_shape(silhouettes, skeleton, rig, renderer, initial_pose, bone_lengths, frame_likelihood, seed,
                              lengths, particles, layers)

    first = estimate_shape(skeleton, np.asarray(initial_pose)[None], [frame_likelihood(0, renderer)],
                           np.random.default_rng([seed, K, 1]), renderer, frame_likelihood, bone_lengths,
                           lengths=lengths, particles=particles, layers=layers)
    if K == 1:
        return first
    tracked = track([silhouettes[k] for k in range(K)], skeleton, rig, renderer.with_widths(first.widths),
                    initial_pose, config, bone_lengths=first.bone_lengths, seed=seed, likelihood_options=options)
    observed = np.flatnonzero(tracked.observed)
    if len(observed) == 0:
        return first
    poses = tracked.poses[observed]
    poses[observed == 0] = initial_pose  # frame 0 at the given pose: the filter's estimate of it drifts from it

    def tracked_likelihood(k, drawn):
        return frame_likelihood(observed[k], drawn)

    likelihoods = [tracked_likelihood(k, renderer) for k in range(len(observed))]
    return estimate_shape(skeleton, poses, likelihoods, np.random.default_rng([seed, K, 2]),
                          renderer, tracked_likelihood, first.bone_lengths, first.widths, lengths=lengths,
                          particles=particles, layers=layers)


def fit_mesh_shape(silhouettes, skeleton, rig, renderer, initial_pose, bone_lengths, frame_likelihood, seed=0,
                   lengths=False, particles=300, layers=10):
    """The :class:`Shape` of a mesh renderer's body: with ``lengths`` the length factors at the first
    pose (§3.7, on ``frame_likelihood(0, renderer)``), then the mesh's surface fitted to frame 0's
    outlines at the first pose (:func:`addon.tracking.surface_fit.fit_surface`; the widths stay the
    renderer's).  On the model-mismatch benchmark's development clip the surface lifts the frame-0
    fit's IoU from 0.72–0.73 to 0.80–0.81 on the clip's other frames, where the width factors
    fitted by the filter did not move it (README, *The surface fit*)."""
    from .surface_fit import fit_surface

    if lengths:
        bone_lengths = estimate_shape(skeleton, np.asarray(initial_pose)[None], [frame_likelihood(0, renderer)],
                                      np.random.default_rng([seed, 1, 1]), particles=particles, layers=layers,
                                      start=bone_lengths).bone_lengths
    offsets, _ = fit_surface(renderer.mesh, skeleton, bone_lengths, np.asarray(initial_pose)[None],
                             np.asarray(silhouettes[0])[None], rig, getattr(renderer, "widths", None))
    return Shape(np.asarray(bone_lengths, dtype=float), None, offsets)
