"""The filter variants of §3.7.1 at the thesis' budgets, and TOML configuration files.

All variants spend 3500 likelihood evaluations per frame (Table 3.1): SIR 1×3500, APF and
APF-AD 14×250, HPF 7×500, APO-HPF 8×437 (the 7 hierarchical layers plus the full-body
re-weighting layer); ``+LocalOpt`` adds Powell's method from the posterior mean (§3.4.5).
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
"""

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..body.errors import InputError
from .filter import FilterConfig, Layer

PRESETS = ("SIR", "APF", "APF-AD", "HPF", "APO-HPF", "DD-HPF", "DD-HPF+", "DD-HPF+5+1")
LOCAL_OPT = "+LocalOpt"
EVALUATIONS = 3500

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


def preset_names():
    """Every preset, with and without local optimisation."""
    return [name + suffix for name in PRESETS for suffix in ("", LOCAL_OPT)]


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


def preset(name, skeleton, evaluations=EVALUATIONS, mirror_share=MIRROR_SHARE):
    """A :class:`FilterConfig` for a preset name (``"HPF"``, ``"APO-HPF+LocalOpt"`` …);
    ``mirror_share`` of the particles carry swapped limbs in the hierarchical upper-limb layers."""
    base, local = (name[:-len(LOCAL_OPT)], True) if name.endswith(LOCAL_OPT) else (name, False)
    if base not in PRESETS:
        raise InputError(f"unknown preset {name!r}; known: {', '.join(preset_names())}", source="preset")
    every = tuple(range(skeleton.n_dofs))
    sigma = base_sigma(skeleton)
    if base == "SIR":
        config = FilterConfig((Layer("all", every, 3500),), sigma)
    elif base in ("APF", "APF-AD"):
        layers = (Layer("annealing 0", every, 250),) + tuple(Layer(f"annealing {l}", (), 250) for l in range(1, 14))
        config = FilterConfig(layers, sigma, decay=0.8, annealing="survival", survival_target=0.5,
                              diffusion="adaptive" if base == "APF-AD" else "gaussian", adaptive_alpha=0.2)
    elif base == "HPF":
        config = FilterConfig(tuple(hierarchical_layers(skeleton, 500, False, mirror_share)), sigma, decay=0.5,
                              annealing="survival", survival_target=0.3)
    elif base.startswith("DD-"):
        config = FilterConfig(tuple(detector_driven_layers(skeleton, base, mirror_share)), sigma, decay=0.5,
                              annealing="survival", survival_target=0.3)
    else:
        layers = hierarchical_layers(skeleton, 437, True, mirror_share) + [Layer("full body", (), 437, propagate=False)]
        config = FilterConfig(tuple(layers), sigma, decay=0.5, annealing="survival", survival_target=0.3)
    config = replace(config, local_opt=local)
    return config if evaluations == EVALUATIONS else config.with_budget(evaluations)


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
    config = preset(data.pop("preset", "HPF"), skeleton, int(data.pop("evaluations", EVALUATIONS)),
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
