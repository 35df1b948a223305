"""The filter variants of §3.7.1 at the thesis' budgets, and TOML configuration files.

All variants spend 3500 likelihood evaluations per frame (Table 3.1): SIR 1×3500, APF and
APF-AD 14×250, HPF 7×500, APO-HPF 8×437 (the 7 hierarchical layers plus the full-body
re-weighting layer); ``+LocalOpt`` adds a local optimisation from the posterior mean (§3.4.5; a
batched compass search in place of the thesis' Powell, which runs to convergence).  A +LocalOpt
frame spends E + 300 evaluations (E = 3500 or ``evaluations``): the local search takes 2/7 of E,
at least 300 — 1000 of 3800 at the thesis' budget, the filter the other 2800 — since on
benchmarks/bench_mismatch.py (a body that is not the tracker's, seed 0) the true pose cost less
than the estimate in 12–18 of 20 frames with 300 (the search, not the model, missed it) and the
split 2800 + 1000 gave 38.8 mm against 44.7 for 3500 + 300, every take better on average over 6–9
runs (README, *Search or model*); the tracker's own body stayed at 40.5 against 40.8.
Annealing: APF/APF-AD adapt β_l to a survival rate of 0.5 (Deutscher's α_target = 0.5, decay
ν = 0.8 over 14 layers; APF-AD α = 0.2 as in §3.7.1); the hierarchical variants adapt β_l to 0.3
instead of Alg. 5's β = 1, since our cost → weight scale λ is arbitrary; SIR uses β = 1.
Hierarchical layers (§3.7.1): 0 global translation and rotation (with the spine and neck of our
model), 1 upper legs, 2 lower legs (knees and ankles), 3 upper right arm, 4 upper left arm,
5 lower right arm, 6 lower left arm.

Detector-driven variants (§3.5.2, §3.7.2) on the same hierarchy: DD-HPF (7 layers × 500) mixes
IK particles towards the assigned detections into the global (head), leg (feet) and arm (hands)
layers; DD-HPF+ adds the refinement layer (C_fg + κ·C_dd, §3.6.5) at 8 × 437 (the thesis' 7+1 × 500
is ``evaluations=4000``); DD-HPF+5+1 filters each arm's shoulder and elbow in one layer, 6 × 583
(the thesis' 6 × 500 is ``evaluations=3000``).  κ = 2 per metre: every detection 5 cm from its
nearest end-effector costs as much as an XOR of a tenth of one view's silhouette; 0 and 5 gave
no better joints on benchmarks/bench_detection.py, and the effector error was lowest at 2.

The upper-body depth preset (App. B.1, :func:`upper_body_config`): torso, right arm, left arm at
100/70/70 particles, for one range sensor (:func:`addon.tracking.upper_body.track_upper_body`).

Every preset registers here once (:func:`register`): :data:`PRESETS` maps its name to how it is
built and which observations it tracks, and everything that lists presets (the CLI's choices,
the add-on's filter menu) reads :func:`preset_names`.
"""

import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..body.errors import InputError
from .filter import FilterConfig, Layer

LOCAL_OPT = "+LocalOpt"
EVALUATIONS = 3500
# +LocalOpt: E + LOCAL_OPT_EXTRA evaluations per frame (E the preset's or --evaluations), of which the
# local search takes LOCAL_OPT_SHARE × E, at least LOCAL_OPT_EXTRA (module docstring)
LOCAL_OPT_EXTRA = 300
LOCAL_OPT_SHARE = 2 / 7
OBSERVATIONS = ("silhouettes", "depth")

HIERARCHY = (
    ("global", ("pelvis", "spine", "neck")),
    ("upper legs", ("lhip", "rhip")),
    ("lower legs", ("lknee", "rknee", "lankle", "rankle")),
    ("upper right arm", ("rshoulder",)),
    ("upper left arm", ("lshoulder",)),
    ("lower right arm", ("relbow",)),
    ("lower left arm", ("lelbow",)),
)

# limb chains swapped wholesale in the mirrored hypotheses of the upper-limb layers
MIRRORED_LIMBS = {"upper legs": ("lhip", "lknee", "lankle", "rhip", "rknee", "rankle"),
                  "upper right arm": ("rshoulder", "relbow"), "upper left arm": ("lshoulder", "lelbow")}
# the end-effectors whose detections drive each hierarchical layer (IK particles, eq. 3.23)
LAYER_EFFECTORS = {"global": ("head",), "upper legs": ("lfoot", "rfoot"), "lower legs": ("lfoot", "rfoot"),
                   "upper right arm": ("rhand",), "upper left arm": ("lhand",), "lower right arm": ("rhand",),
                   "lower left arm": ("lhand",), "right arm": ("rhand",), "left arm": ("lhand",)}
MIRROR_SHARE = 0.0  # off by default: on the synthetic walk 2 % of swapped legs/arms cost ~10 mm (see bench)

# base diffusion σ per joint (radians; the root: metres for translation, radians for rotation)
BASE_SIGMA = {"root_t": 0.04, "root_r": 0.06, "spine": 0.06, "neck": 0.08, "shoulder": 0.2, "elbow": 0.2,
              "hip": 0.15, "knee": 0.2, "ankle": 0.15}


@dataclass(frozen=True)
class Preset:
    """A registered preset: ``build(skeleton, mirror_share) → FilterConfig`` at ``evaluations``
    per frame, for ``observations`` (multi-view ``silhouettes`` or one camera's ``depth``)."""

    name: str
    build: object
    evaluations: int = EVALUATIONS
    observations: str = "silhouettes"


PRESETS = {}


def register(name, evaluations=EVALUATIONS, observations="silhouettes"):
    """Decorator: register ``build(skeleton, mirror_share) → FilterConfig`` as preset ``name``."""
    if observations not in OBSERVATIONS:
        raise ValueError(f"observations must be one of {OBSERVATIONS}, got {observations!r}")

    def decorate(build):
        if name in PRESETS or name.endswith(LOCAL_OPT):
            raise ValueError(f"preset name {name!r} is taken or ends with {LOCAL_OPT!r}")
        PRESETS[name] = Preset(name, build, evaluations, observations)
        return build

    return decorate


def preset_names(observations="silhouettes"):
    """Every preset for ``observations``, with and without local optimisation (registration order)."""
    return [name + suffix for name, entry in PRESETS.items() if entry.observations == observations
            for suffix in ("", LOCAL_OPT)]


def base_sigma(skeleton):
    """Diffusion σ (D,) of the base layer for every DOF (Alg. 4's σ_n)."""
    sigma = np.empty(skeleton.n_dofs)
    sigma[:3], sigma[3:6] = BASE_SIGMA["root_t"], BASE_SIGMA["root_r"]
    for k in range(6, skeleton.n_dofs):
        joint = skeleton.joint_names[skeleton.dof_joint[k - 6]]
        kind = joint[1:] if joint[:1] in "lr" and joint[1:] in BASE_SIGMA else joint
        sigma[k] = BASE_SIGMA.get(kind, 0.1)
    return sigma


def hierarchical_layers(skeleton, particles, apo, mirror_share=MIRROR_SHARE):
    """The 7 layers of §3.7.1 (DOF subsets by joint); with ``apo`` each limb layer gets its region.

    The upper-limb layers (upper legs, upper arms) swap whole limbs — the joint and everything
    below — for ``mirror_share`` of the particles: left/right hypotheses (see :data:`MIRRORED_LIMBS`).
    """
    layers = []
    for l, (name, joints) in enumerate(HIERARCHY):
        present = [j for j in joints if j in skeleton.joint_index]
        dofs = tuple(int(d) for j in present for d in skeleton.joint_dofs(j))
        region = tuple(skeleton.joint_index[j] for j in present) if apo and l > 0 else None
        limbs = [j for j in MIRRORED_LIMBS.get(name, ()) if j in skeleton.joint_index]
        mirror = tuple(int(d) for j in limbs for d in skeleton.joint_dofs(j)) if skeleton.mirror_pairs else ()
        layers.append(Layer(name, dofs, particles, region, mirror_share=mirror_share if mirror else 0.0,
                            mirror_dofs=mirror))
    covered = {d for layer in layers for d in layer.dofs}
    rest = tuple(d for d in range(skeleton.n_dofs) if d not in covered)
    if rest:  # DOFs of joints outside the named hierarchy join the global layer
        layers[0] = replace(layers[0], dofs=layers[0].dofs + rest)
    return layers


def detector_driven_layers(skeleton, name, mirror_share=MIRROR_SHARE):
    """The layers of DD-HPF, DD-HPF+ and DD-HPF+5+1 (see the module docstring)."""
    particles = {"DD-HPF": 500, "DD-HPF+": 437, "DD-HPF+5+1": 583}[name]
    layers = hierarchical_layers(skeleton, particles, False, mirror_share)
    if name == "DD-HPF+5+1":  # shoulder and elbow of one arm in one layer
        by_name = {layer.name: layer for layer in layers}
        arms = [replace(by_name[f"upper {side} arm"], name=f"{side} arm",
                        dofs=by_name[f"upper {side} arm"].dofs + by_name[f"lower {side} arm"].dofs)
                for side in ("right", "left")]
        layers = [layer for layer in layers if "arm" not in layer.name] + arms
    layers = [replace(layer, effectors=tuple(e for e in LAYER_EFFECTORS.get(layer.name, ()) if e in skeleton.effectors))
              for layer in layers]
    if name != "DD-HPF":
        layers.append(Layer("refinement", (), particles, propagate=False, refine=True))
    return layers


@register("SIR")
def _sir(skeleton, mirror_share):
    return FilterConfig((Layer("all", tuple(range(skeleton.n_dofs)), 3500),), base_sigma(skeleton))


def _annealed(skeleton, adaptive):
    layers = (Layer("annealing 0", tuple(range(skeleton.n_dofs)), 250),) + tuple(
        Layer(f"annealing {l}", (), 250) for l in range(1, 14))
    return FilterConfig(layers, base_sigma(skeleton), decay=0.8, annealing="survival", survival_target=0.5,
                        diffusion="adaptive" if adaptive else "gaussian", adaptive_alpha=0.2)


@register("APF")
def _apf(skeleton, mirror_share):
    return _annealed(skeleton, False)


@register("APF-AD")
def _apf_ad(skeleton, mirror_share):
    return _annealed(skeleton, True)


def _hierarchical(layers, skeleton):
    return FilterConfig(tuple(layers), base_sigma(skeleton), decay=0.5, annealing="survival", survival_target=0.3)


@register("HPF")
def _hpf(skeleton, mirror_share):
    return _hierarchical(hierarchical_layers(skeleton, 500, False, mirror_share), skeleton)


@register("APO-HPF")
def _apo_hpf(skeleton, mirror_share):
    return _hierarchical(hierarchical_layers(skeleton, 437, True, mirror_share)
                         + [Layer("full body", (), 437, propagate=False)], skeleton)


@register("DD-HPF")
def _dd_hpf(skeleton, mirror_share):
    return _hierarchical(detector_driven_layers(skeleton, "DD-HPF", mirror_share), skeleton)


@register("DD-HPF+")
def _dd_hpf_refined(skeleton, mirror_share):
    return _hierarchical(detector_driven_layers(skeleton, "DD-HPF+", mirror_share), skeleton)


@register("DD-HPF+5+1")
def _dd_hpf_arms(skeleton, mirror_share):
    return _hierarchical(detector_driven_layers(skeleton, "DD-HPF+5+1", mirror_share), skeleton)


# --------------------------------------------------------------------------------------- upper body, depth
# (layer, joints whose DOFs it brings in, joints whose boxes it evaluates: the torso's own joints —
# the box of B.1, about a quarter of the image — and each arm's subtree)
UPPER_BODY_LAYERS = (("torso", ("pelvis", "spine", "neck"), ("pelvis", "spine", "neck", "head_top", "lshoulder",
                                                             "rshoulder")),
                     ("right arm", ("rshoulder", "relbow"), ("rshoulder",)),
                     ("left arm", ("lshoulder", "lelbow"), ("lshoulder",)))
UPPER_BODY_EFFECTORS = {"right arm": "rhand", "left arm": "lhand"}
UPPER_BODY_PARTICLES = (100, 70, 70)
ARM_SIGMA = 0.2  # radians per frame for shoulders and elbows (the presets' base σ)
MODE_RADIUS = 0.1  # metres: an arm's estimate averages the particles this close to the heaviest one (elbow, hand)


def upper_body_config(skeleton, particles=UPPER_BODY_PARTICLES, survival_target=0.3, decay=0.3, arm_sigma=ARM_SIGMA):
    """The three layers of App. B (torso, right arm, left arm) as a :class:`FilterConfig`.

    Torso: global translation and rotation, spine and neck; the legs' DOFs join it with σ = 0
    (not tracked), and it evaluates the box of its own joints and the head (not the arms).  Each
    arm: shoulder and elbow (σ = ``arm_sigma``), its subtree's box, IK particles towards its hand
    (eq. 3.23; share ±0.1 per frame within [0.25, 0.75]), and the estimate from the particles
    near its heaviest elbow and hand (``mode_joints``).  β adapts to a survival rate of
    ``survival_target`` as the HPF presets; the arm layers go on diffusing the torso by ν =
    ``decay`` times its σ (Alg. 4), but never the other arm (``frozen``): the arms are siblings
    below the torso, and diffusing one where only the other's box is evaluated would only blur
    its posterior (measured: the waving hand lost in the left-arm layer).  Each DOF's estimate
    comes from the layer that brings it in (``layer_estimates``).
    """
    missing = [j for _, joints, _ in UPPER_BODY_LAYERS for j in joints if j not in skeleton.joint_index]
    if missing:
        raise InputError(f"the upper-body mode needs the joints {', '.join(missing)}", source="skeleton")
    if len(particles) != len(UPPER_BODY_LAYERS) or min(particles) < 1:
        raise InputError(f"give one positive particle count per layer ({len(UPPER_BODY_LAYERS)}), got {particles}",
                         source="upper-body config", where="particles")
    index = skeleton.joint_index
    sigma = base_sigma(skeleton)
    dofs = [[int(d) for j in joints for d in skeleton.joint_dofs(j)] for _, joints, _ in UPPER_BODY_LAYERS]
    for arm in dofs[1:]:
        sigma[arm] = arm_sigma
    rest = [d for d in range(skeleton.n_dofs) if not any(d in layer for layer in dofs)]
    sigma[rest] = 0.0
    dofs[0] += rest
    layers = [Layer("torso", tuple(dofs[0]), int(particles[0]), tuple(index[j] for j in UPPER_BODY_LAYERS[0][2]),
                    region_descendants=False)]
    for l, (name, _, region) in enumerate(UPPER_BODY_LAYERS[1:], start=1):
        hand, other_arm = UPPER_BODY_EFFECTORS[name], dofs[3 - l]  # layers 1 and 2 are the two arms
        layers.append(Layer(name, tuple(dofs[l]), int(particles[l]), tuple(index[j] for j in region),
                            effectors=(hand,), frozen=tuple(other_arm),
                            mode_joints=(index[f"{hand[0]}elbow"], index[hand])))
    return FilterConfig(tuple(layers), sigma, decay=decay, annealing="survival", survival_target=survival_target,
                        ik_share=0.5, ik_share_step=0.1, ik_min_share=0.25, layer_estimates=True,
                        mode_radius=MODE_RADIUS)


@register("UB-Depth", evaluations=sum(UPPER_BODY_PARTICLES), observations="depth")
def _upper_body_depth(skeleton, mirror_share):
    return upper_body_config(skeleton)


def preset(name, skeleton, evaluations=None, mirror_share=MIRROR_SHARE):
    """A :class:`FilterConfig` for a registered preset name (``"HPF"``, ``"APO-HPF+LocalOpt"`` …) at
    ``evaluations`` per frame (None: the preset's own budget); ``mirror_share`` of the particles
    carry swapped limbs in the hierarchical upper-limb layers."""
    base, local = (name[:-len(LOCAL_OPT)], True) if name.endswith(LOCAL_OPT) else (name, False)
    if base not in PRESETS:
        known = [n for observations in OBSERVATIONS for n in preset_names(observations)]
        raise InputError(f"unknown preset {name!r}; known: {', '.join(known)}", source="preset")
    entry = PRESETS[base]
    config = replace(entry.build(skeleton, mirror_share), local_opt=local)
    budget = entry.evaluations if evaluations is None else evaluations
    if local:  # the frame's E + 300, the local search's share taken from the filter's E
        search = local_search_evaluations(budget)
        config, budget = replace(config, local_opt_evaluations=search), budget + LOCAL_OPT_EXTRA - search
    return config if budget == entry.evaluations else config.with_budget(budget)


def local_search_evaluations(evaluations):
    """The local search's share of a +LocalOpt frame of ``evaluations`` (module docstring): 1000 of the
    3800 at the thesis' 3500, 300 (the floor) at 1050 and below."""
    return max(LOCAL_OPT_EXTRA, round(LOCAL_OPT_SHARE * evaluations))


def with_motion(config, velocity_share=0.0, widen_ratio=0.0, turn_share=0.0, velocity_damping=0.8):
    """``config`` with the motion model, the widened search and the facing hypotheses of
    :mod:`addon.tracking.filter` (not in the thesis): ``velocity_share`` of the particles predicted
    with constant velocity (``velocity_damping`` × the last displacement), a second pass at twice Σ when the fit exceeds ``widen_ratio`` × the recent
    fit (0: off), and ``turn_share`` of the first layer's particles given the front/back reflection."""
    layers = (replace(config.layers[0], turn_share=turn_share),) + tuple(config.layers[1:])
    return replace(config, layers=layers, velocity_share=velocity_share, widen_ratio=widen_ratio,
                   velocity_damping=velocity_damping)


def load_config(path, skeleton):
    """A :class:`FilterConfig` from a TOML file: a ``preset`` to start from, then overrides.

    Keys: ``preset``, ``evaluations``, ``mirror_share``, ``decay``, ``diffusion``, ``adaptive_alpha``,
    ``adaptive_rho``, ``annealing``, ``beta``, ``beta_rate``, ``survival_target``, ``local_opt``,
    ``local_opt_evaluations``; a ``[sigma]`` table of DOF name → σ; ``[[layers]]`` tables with
    ``name``, ``joints`` or ``dofs`` (names), ``particles``, ``region`` (joint names),
    ``propagate``, ``mirror_share``, ``effectors`` (names), ``refine`` replace the preset's layers.
    Detector-driven keys: ``ik_share``, ``ik_share_step``, ``ik_min_share``, ``kappa``.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"cannot read the configuration: {exc}", source=path) from None
    evaluations = data.pop("evaluations", None)
    config = preset(data.pop("preset", "HPF"), skeleton, None if evaluations is None else int(evaluations),
                    float(data.pop("mirror_share", MIRROR_SHARE)))
    sigma = config.sigma.copy()
    for dof, value in data.pop("sigma", {}).items():
        sigma[_dof(skeleton, dof, path)] = float(value)
    layers = config.layers
    if "layers" in data:
        layers = tuple(_layer(skeleton, entry, i, path) for i, entry in enumerate(data.pop("layers")))
    fields = {"decay", "diffusion", "adaptive_alpha", "adaptive_rho", "annealing", "beta", "beta_rate",
              "survival_target", "local_opt", "local_opt_evaluations", "ik_share", "ik_share_step", "ik_min_share",
              "kappa"}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise InputError(f"unknown keys {unknown}; known: preset, evaluations, mirror_share, sigma, layers, "
                         f"{', '.join(sorted(fields))}",
                         source=path)
    try:
        return replace(config, layers=layers, sigma=sigma, **data)
    except InputError as exc:
        raise InputError(exc.problem, source=path, where=exc.where) from None


def _dof(skeleton, name, path):
    if name not in skeleton.dof_names:
        raise InputError(f"unknown DOF {name!r}", source=path, where="sigma")
    return skeleton.dof_names.index(name)


def _layer(skeleton, entry, i, path):
    where = f"layers[{i}]"
    try:
        dofs = [_dof(skeleton, d, path) for d in entry.get("dofs", [])]
        for joint in entry.get("joints", []):
            dofs.extend(int(d) for d in skeleton.joint_dofs(skeleton.joint_index[joint]))
        region = entry.get("region")
        region = None if region is None else tuple(skeleton.joint_index[j] for j in region)
        effectors = tuple(str(e) for e in entry.get("effectors", []))
        unknown = [e for e in effectors if e not in skeleton.effectors]
        if unknown:
            raise InputError(f"unknown effectors {unknown}; known: {', '.join(skeleton.effectors)}", source=path,
                             where=where)
        return Layer(str(entry.get("name", f"layer {i}")), tuple(dofs), int(entry["particles"]), region,
                     bool(entry.get("propagate", True)), float(entry.get("mirror_share", 0.0)),
                     effectors=effectors, refine=bool(entry.get("refine", False)))
    except KeyError as exc:
        raise InputError(f"unknown joint or missing field {exc.args[0]!r}", source=path, where=where) from None
