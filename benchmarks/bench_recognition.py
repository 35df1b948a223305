"""Action recognition benchmark (thesis §4.6): every method and the DTW-1NN baseline, side by side.

Sets:
* ``mocap6`` — ../shared/data/mocap6: the 38 labelled segments (12 exercises, 12 channels,
  10 fps), leave-one-sequence-out;
* ``silhouettes`` — :func:`addon.recognition.silhouette_set.silhouette_action_set` (seed 0, cached
  in bench_out/cache): 12 Weizmann-like classes × 9 subjects × 2 takes of 35–75 frames at 25 fps,
  one camera, the silhouette features (default: the 11 of §4.6.2, the extremity measures and the
  reach points beyond them; ``--silhouette-features thesis`` for the 11 alone, ``extremities``
  without the reach points), leave-one-subject-out,
  class-average accuracy; ``--ablation`` scores the forest's settings on the development set (seed 1, nine
  other subjects, three folds of three);
* ``synthetic`` — :func:`addon.recognition.datasets.procedural_action_set` (seed 0): 20 actions
  × 5 subjects × 2 takes of 1.5–2.6 s at 30 fps, view-invariant angles + tilt + height (27
  channels), leave-one-subject-out.

The synthetic set.  Ten periodic procedural actions with per-take jitter and white noise put
every method at the ceiling (forest 0.975, its m = 1 variant 1.000): one template per class,
told apart by posture alone.  What makes real sets hard was modelled, each ingredient decided
before measuring (none tuned to a method):

* performers — each subject has a size and trunk / arm / leg proportions, a habitual tempo and
  amplitude, posture offsets and per-joint movement gains, and for every action a manner of
  its own (more offsets and gains); a left-out subject is new in all of them;
* takes — tempo ×0.9–1.1 about the subject's and drifting ±15 % within the take, any heading;
  periodic actions cut at any phase, one-shot ones with 0.1–0.5 s annotator margins; wave,
  pick up and put down done left-handed in 30 % of the takes;
* the tracker — 5° white and 6° drifting (0.5 s) angle errors, slips of 20–60° lasting 2–8
  frames starting at 3 % of the frames — about 8° RMS, a markerless tracker's order of error;
* classes that differ mainly in their dynamics, the pairs of UTD-MHAD and KTH: sit down / stand
  up, pick up / put down, swipe left / right, draw a circle clockwise / counter-clockwise (same
  postures, other order and velocity profile), walk forwards / backwards and arm circles
  either way (time-reversed), jog / run (cadence and stride) — beside walk, jump, wave, punch,
  kick, crouch and clap.

The former ``synthetic-reversed`` set (every take also played backwards as its own class) is
gone: whether a method reads the dynamics is now asked by the realistic pairs above.

Forest settings.  mocap6 keeps L = 9, τ ≤ 2 (17-frame segments), Cao's m and 200 tests per
node (with 500 tests it scores 0.842).  On the synthetic set L, m, the tests per node and the
vote were chosen by leave-one-subject-out accuracy on a development set of other subjects,
``procedural_action_set(seed=1)``, never on the benchmark's folds (DTW-1NN there: 0.805):

    L (200 tests)        5      9      15                   21
    m = 1              0.775  0.795  0.845 (seeds 1, 2: 0.855, 0.855)  0.850
    m = 3              0.795  0.805  0.825 (seeds 1, 2: 0.825, 0.800)  0.845
    Cao's m = 6        0.755  0.785  0.745
    L = 15, 500 tests: m = 1 0.880, m = 2 0.840, m = 3 0.845; m = 1 with the summed-probability
    vote 0.880, Parzen σ = 14 0.880, 20 trees 0.870.  L = 15, 200 tests, m = 3: depth 15
    0.820, per-sequence delays 0.745, scalar tests only 0.830, delays from the training set's
    mean MI curve (5–10 frames instead of 2–4) 0.795; m = 2: 0.830.

Hence L = 15, m = 3 (Cao's rule gives m = 6, whose (m − 1)·τ frames eat much of a 45-frame
segment; the thesis also lets m be chosen by cross-validation) and 500 tests per node.  The
m = 1 variant keeps winning by 0.03–0.05: the m = 3 forest restricted to scalar tests already
loses 0.015 (the embedding drops (m − 1)·τ_max frames of every sequence), and delay vectors of
τ = 2–4 frames (the MI minimum of tracker-noisy 30 fps series) add nothing that a 15-frame
patch's input-space tests do not see.  Neither lost frames nor fewer tests of each kind explain
the gap: padding the end of each sequence so the embedding keeps every frame gives m = 3 0.840
(L = 15, 500 tests), and 1000 tests per node give m = 3 0.830 against m = 1 0.880; embedded
tests restricted to two delay vectors of the same variable (two points of one reconstructed
space, not of two) give m = 3 0.835, m = 2 0.840.  Both forests lose most on the
time-reversed pairs (circles drawn either way, arm circles forwards / backwards; m = 3 also on
swipes), and there delay vectors cannot help: eq. 4.15's distance between two delay vectors
is the same for the series played backwards (both vectors reversed), so only the order of t1
and t2 in the patch — which the m = 1 tests have too — tells the pair apart.  The
embedding pays where patches are short against the motion: L = 5 (m = 3 0.795 vs m = 1 0.775)
and mocap6 at 10 fps.

Forest seeds (session 4).  Ten trees vary with the forest's random_state by more than the
m = 1 / m = 3 gap, so single runs mislead; ``--seeds N`` repeats both forests over random_state
0 … N − 1.  Overall accuracy, mean ± sd:

    set (seeds)                  forest (m as above)        forest m=1
    mocap6 (0–4)                 0.847 ± 0.022              0.821 ± 0.022
                                 0.868 0.816 0.842 0.842 0.868   0.789 0.816 0.842 0.816 0.842
    synthetic (0–2)              0.848 ± 0.003              0.862 ± 0.018
                                 0.850 0.845 0.850          0.880 0.845 0.860
    development (0–2)            0.838: 0.845 0.840 0.830   0.848: 0.880 0.820 0.845
    development, 30 trees (0–1)  0.840: 0.850 0.830         0.858: 0.870 0.845

The forest is at or above its m = 1 variant in every mocap6 seed and at or below it in every
synthetic one; DTW-1NN (0.789, 0.825) is below every run of the forest.  More trees do not
close the synthetic gap.  Three more changes were tried on the development set and dropped
(L = 15, 500 tests, seeds 0–2 unless said):

* tests on mean-centred delay vectors, a fourth mode (the delay vector less its own mean: the
  local trajectory's shape, free of the posture offsets that differ between subjects):
  0.860 0.825 0.825 — no gain; with m = 2 0.845, m = 4 0.840, and replacing the plain
  embedded mode 0.845 (seed 0);
* the second variable of a test drawn from the first one's joint half of the time: m = 3 0.845
  (with the centred mode), m = 1 0.825 (seed 0);
* joint positions as 3-D points beside the angles: m = 3 0.825 (with the centred mode),
  m = 1 0.845 (seed 0).

What no method here sees: draw-a-circle clockwise vs counter-clockwise stays at chance for both
forests and DTW-1NN (at most 6 of 10 right either way), although one global quantity, the
signed area of the right shoulder's (rz, ry) loop, separates 18 of the 20 development takes
(20 of 20 without tracker noise).  Eq. 4.15's tests are Euclidean distances, and the
distances within a point configuration do not change under a reflection, which is what
reverses a loop's orientation; only tests across two variables can see it, and neither the
centred mode nor drawing both variables from one joint made the forests find such tests.

The silhouette set (issue 21).  The development set's ablation over forest seeds 0–4
(``--ablation --sets --seeds 5``) and the diagnosis of the reversed pairs are in
docs/recognition.md.  In short, the hand's height is nearly absent from the 11 silhouette
measures, so the drawn circle is seen almost as a line.  The area tests were drawn but lost at
the nodes to distance tests that fit the training subjects' posture offsets.  A 15-frame patch
sees less than half of the circle.  Chosen there: L = 25 (23 where τ = 4 meets 35-frame takes), area tests,
mean vote (``SILHOUETTE_FOREST``), 0.817 ± 0.028 against 0.716 ± 0.023 with the thesis'
settings.

Benchmark set (seed 0), leave-one-subject-out, class-average accuracy, reversed pairs (arm
circles, circle cw/ccw; chance 0.5), test CPU ms per input frame.  With the reach points (the
default since session 9: the extremities and each upper quadrant's farthest sideways point as a
2-D point, whose own (x, y) half the area tests take; development set: A+X 0.861 ± 0.019 → A+R
0.899 ± 0.010, circles 0.56 → 0.83):

    forest A+R (L = 25, m = 4, area tests, mean vote) 0.963 0.977 0.972 0.954 0.972 = 0.968 ± 0.009
      (seeds 0–4)                                   reversed 1.00 / 0.97–1.00        0.018 ms
    bodv ward                                       0.852            0.64 0.56   0.17 ms
    dtw-1nn                                         0.843            0.97 0.33   0.12 ms
    bodv k-means                                    0.829            0.61 0.44   0.17 ms
    trajectory svm (δ = 5)                          0.829            0.56 0.64   7.0 ms
    trajectory weighted (δ = 5)                     0.773            0.83 0.94   6.4 ms

The forest is above every other method in every seed; the 0.97 target is missed by the mean
(0.968; three seeds reach it).  At seed 0 its 8 errors are mostly the gaits (walk ↔ skip,
skip → jump, run → walk), one circle and one wave2 (docs/recognition.md).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_recognition.py --sets silhouettes \
        --methods forest "bodv k-means" "bodv ward" dtw-1nn "trajectory svm" "trajectory weighted" \
        --exact --seeds 5 --seeded forest

With the extremity features (``--silhouette-features extremities``, the default in session 8;
development set: A 0.817 ± 0.028 → 0.861 ± 0.019):

    forest A (L = 25, m = 4, area tests, mean vote)  0.912 0.917 0.935 0.954 0.921 = 0.928 ± 0.017
      (seeds 0–4)                                   reversed 0.92–1.00 / 0.72–0.78   0.017–0.024 ms
    bodv k-means                                    0.838            0.64 0.47   0.151 ms
    bodv ward                                       0.856            0.61 0.58   0.152 ms
    dtw-1nn                                         0.810            0.94 0.22   0.111 ms
    (trajectory matching was not run on these features)

With the thesis' 11 features (``--silhouette-features thesis``):

    forest (L = 25, m = 4, area tests, mean vote)   0.889 0.917 0.894 0.921 0.870 = 0.898 ± 0.021
      (seeds 0–4)                                   reversed 0.92–1.00 / 0.67–0.83   0.014 ms
    the same forest without area tests (seed 0)     0.806   reversed 0.69 0.39       0.011 ms
    earlier runs (before the L = 25 choice and the float32 split fix):
    forest L = 15, area tests, mean vote (0–4)      0.857 ± 0.015   reversed 0.86–0.94 / 0.25–0.53
    the same forest with m = 1 (seed 0)             0.806   reversed 0.89 0.36
    forest, thesis §4.6.2 settings                  0.681   reversed 0.39 0.28   0.022 ms
    bodv k-means                                    0.745            0.50 0.44   0.051 ms
    bodv ward                                       0.741            0.47 0.47   0.054 ms
    dtw-1nn                                         0.727            0.56 0.28   0.043 ms
    trajectory svm (δ = 5)                          0.653            0.47 0.36   1.6 ms
    trajectory weighted (δ = 5)                     0.556            0.53 0.67   1.3 ms

The forest is above every other method, but below 0.97.  At seed 0 it makes 24 errors: 7 are
circle cw ↔ ccw (0.78 of those takes right), 3 are arm circles, and on the other ten classes the
class average is 0.911 (walk 14 of 18).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_recognition.py --sets silhouettes \
        --methods forest "forest without area tests" --exact --seeds 5 --seeded forest

Results (2-core shared machine, OMP_NUM_THREADS=1; overall accuracy (class average), training
seconds per fold, test milliseconds per input frame, wall clock):

    method                 mocap6                        synthetic
    forest                 0.868 (0.583)  4.9 s  0.016   0.850  45 s  0.014
    forest m=1             0.789 (0.488)  5.3 s  0.015   0.880  58 s  0.017
    trajectory svm         0.789 (0.479)  0.9 s  0.32    0.765  62 s  9.4
    trajectory weighted    0.737 (0.451)  0.8 s  0.26    0.685  48 s  7.6
    trajectory m=1 (DTW)   0.816 (0.528)  0.1 s  0.089   0.790  3.7 s 0.61
    bodv k-means           0.763 (0.465)  1.0 s  0.078   0.750  14 s  0.15
    bodv ward              0.789 (0.479)  1.3 s  0.078   0.745  21 s  0.15
    dtw-1nn                0.789 (0.488)  0 s    0.013   0.825  0 s   0.12

(synthetic classes are balanced: class average = overall.)  The forest beats DTW-1NN and its
m = 1 variant on mocap6, and DTW-1NN but not its m = 1 variant on the synthetic set.

For each method: overall and class-average accuracy, mean training seconds per fold and test
milliseconds per input frame, wall clock and process CPU (on a shared machine the wall clock is
noisy; run with OMP_NUM_THREADS=1 so that CPU time is one core's).  Writes
``results.json`` and PNGs (confusion of the forest, E1 curve, forest accuracy vs m, how often
the forest picks each channel and mode) to ``--out``.  The full run takes about 75 minutes on
the shared machine (trajectory matching on the synthetic set most of it).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_recognition.py --out bench_out/recognition
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_recognition.py --sets mocap6 --methods forest dtw-1nn
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_recognition.py --methods forest --seeds 3
"""

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from addon.body.skeleton import default_skeleton
from addon.recognition.baselines import DTWNearestNeighbor
from addon.recognition.bodv import BagOfDelayVectorsClassifier
from addon.recognition.datasets import (
    load_mocap6,
    mocap6_segments,
    procedural_action_set,
)
from addon.recognition.embedding import Embedder
from addon.recognition.evaluation import (
    accuracy_vs_dimension,
    evaluate,
    leave_one_group_out,
    plot_bars,
    plot_confusion,
    plot_curve,
)
from addon.recognition.features import (
    DEFAULT_SILHOUETTE_FEATURES,
    SILHOUETTE_FEATURE_SETS,
    FeatureSpec,
    pose_features,
)
from addon.recognition.forest import MODES, ORIENTED, PhaseSpaceForest
from addon.recognition.pipeline import informative_channels
from addon.recognition.trajectory import TrajectoryMatchingClassifier

MOCAP6 = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap6" / "mocap6.mat"


def mocap6_set():
    segments, labels, groups = mocap6_segments(MOCAP6)
    return segments, labels, groups, load_mocap6(MOCAP6)["channels"], None


def synthetic_set(subjects=5):
    skeleton = default_skeleton()
    poses, labels, groups, lengths = procedural_action_set(skeleton, subjects=subjects, seed=0)
    features = [pose_features(p, skeleton, FeatureSpec(), bl) for p, bl in zip(poses, lengths)]
    values = [f.values for f in features]
    keep = informative_channels(values, features[0].names)
    return [v[:, keep] for v in values], labels, groups, [n for n, k in zip(features[0].names, keep) if k], None


CACHE = Path(__file__).resolve().parents[1] / "bench_out" / "cache"


def rendered_silhouettes(seed, feature_set=None):
    """:func:`addon.recognition.silhouette_set.silhouette_action_set` (9 subjects × 12 classes × 2
    takes), rendered once per seed (masks cached in ``bench_out/cache``) and reduced to the named
    silhouette features (:data:`~addon.recognition.features.SILHOUETTE_FEATURE_SETS`):
    ``(sequences, labels, subjects, channel names, point widths)``."""
    from addon.recognition.features import silhouette_features
    from addon.recognition.silhouette_set import silhouette_action_set

    path = CACHE / f"silhouette_masks_seed{seed}.npz"
    if not path.exists():
        _, labels, groups, masks = silhouette_action_set(seed=seed, return_masks=True)
        CACHE.mkdir(parents=True, exist_ok=True)
        np.savez(path, packed=np.packbits(np.concatenate(masks), axis=-1), lengths=[len(m) for m in masks],
                 labels=labels, groups=groups, width=masks[0].shape[2])
    with np.load(path) as data:
        masks = np.unpackbits(data["packed"], axis=-1)[..., :int(data["width"])].astype(bool)
        takes = np.split(masks, np.cumsum(data["lengths"])[:-1])
        labels, groups = data["labels"], data["groups"]
    features = [silhouette_features(take, feature_set) for take in takes]
    return [f.values for f in features], labels, groups, features[0].names, features[0].groups


def silhouettes_set(feature_set=None):
    return rendered_silhouettes(0, feature_set)


SETS = {"mocap6": mocap6_set, "synthetic": synthetic_set, "silhouettes": silhouettes_set}
# The thesis' Weizmann forest (§4.6.2): 10 trees of depth 8, 5-frame patches, m = 4, scalar and embedded tests.
THESIS_WEIZMANN = {"n_trees": 10, "max_depth": 8, "patch_length": 5, "m": 4, "modes": ("scalar", "embedded")}
_T = THESIS_WEIZMANN
_A = {**_T, "patch_length": 25, "vote": "mean", "modes": ORIENTED}  # L = 25 (23 where τ = 4 meets 35-frame takes)
_B = {**_A, "patch_length": 15}
SILHOUETTE_FOREST = _A  # chosen on the development subjects (ABLATION, docs/recognition.md)
ABLATION = {  # each row one change from the thesis' settings, from the row before, or from A
    "thesis §4.6.2 (10 trees, D = 8, L = 5, m = 4)": _T,
    "L = 15": {**_T, "patch_length": 15},
    "L = 25": {**_T, "patch_length": 25},
    "L = 25, mean vote": {**_T, "patch_length": 25, "vote": "mean"},
    "L = 25, mean vote, area tests (A)": _A,
    "A with L = 15 (B)": _B,
    "A with per-sequence scaling": {**_A, "sequence_scaling": True},
    "A with 20 trees": {**_A, "n_trees": 20},
    "A with majority vote": {**_A, "vote": "majority"},
    "A with scalar and area tests only": {**_A, "modes": ("scalar", "area")},
    "A on the extremity features (A+X)": {**_A, "features": "extremities"},
    "A+X with L = 15": {**_A, "features": "extremities", "patch_length": 15},
    "A+X without area tests": {**_A, "features": "extremities", "modes": MODES},
    "A on the reach points (A+R)": {**_A, "features": "reach"},
    "A+R, reach points as scalars only": {**_A, "features": "reach", "point_groups": False},
    "A+R with the ground measures (A+R+G)": {**_A, "features": "ground"},
    "A+R+G with 20 trees": {**_A, "features": "ground", "n_trees": 20},
    "A+R+G with 1000 patches per class": {**_A, "features": "ground", "patches_per_class": 1000},
    "A+R+G with depth 12": {**_A, "features": "ground", "max_depth": 12},
    "A+R+G with 500 tests per node": {**_A, "features": "ground", "n_tests": 500},
}  # "features": the silhouette feature set of a row (default: the thesis' 11 measures); "point_groups": False
#    gives the reach points' channels to the forest as scalars (no point tests, no paired area tests)
# Forest settings per set (the module docstring says how each was chosen).
FOREST = {"mocap6": {"patch_length": 9, "max_delay": 2}, "synthetic": {"patch_length": 15, "m": 3, "n_tests": 500},
          "silhouettes": SILHOUETTE_FOREST}


def methods(set_name, point_groups=None):
    """Per-set settings: mocap6 at 10 fps has segments of 17 frames, hence L = 9, τ ≤ 2 and δ = 5;
    the silhouettes take the thesis' δ = 5 (§4.6.2).  ``point_groups``: the features' input point
    widths, given to the forests where a point is wider than one channel (the reach points).

    The m = 1 variant of the forest is the same forest with the input space only.
    """
    forest = FOREST[set_name]
    if point_groups is not None and any(w > 1 for w in point_groups):
        forest = {**forest, "groups": tuple(point_groups)}
    delta = 10 if set_name == "synthetic" else 5
    chosen = {
        "forest": PhaseSpaceForest(random_state=0, **forest),
        "forest m=1": PhaseSpaceForest(random_state=0, **{**forest, "m": 1}),
    }
    if set_name == "silhouettes":
        chosen["forest thesis §4.6.2"] = PhaseSpaceForest(random_state=0, **THESIS_WEIZMANN)
        chosen["forest without area tests"] = PhaseSpaceForest(random_state=0, **{**forest, "modes": MODES})
    return {
        **chosen,
        "trajectory svm": TrajectoryMatchingClassifier("svm", delta=delta),
        "trajectory weighted": TrajectoryMatchingClassifier("weighted", delta=delta),
        "trajectory m=1 (DTW)": TrajectoryMatchingClassifier("svm", m=1),
        "bodv k-means": BagOfDelayVectorsClassifier(clustering="kmeans", random_state=0),
        "bodv ward": BagOfDelayVectorsClassifier(clustering="ward", random_state=0),
        "dtw-1nn": DTWNearestNeighbor(),
    }


def reversed_pair_accuracy(result):
    """Share of each reversed pair's takes given their own class (chance 0.5 between the two)."""
    from addon.recognition.silhouette_set import REVERSED_PAIRS

    classes, confusion = list(result["classes"]), result["confusion"]
    out = {}
    for a, b in REVERSED_PAIRS:
        i, j = classes.index(a), classes.index(b)
        out[f"{a}/{b}"] = float((confusion[i, i] + confusion[j, j]) / (confusion[i].sum() + confusion[j].sum()))
    return out


def ablation(out, seeds=1, rows=None):
    """The forest's settings on the development set (seed 1: nine other subjects, three folds of
    three subjects) over forest random_state 0 … seeds − 1: class average (mean ± sd) and the
    reversed pairs' accuracy (mean over seeds); ``rows``: a subset of ABLATION's names."""
    table, cached = {}, {}
    print(f"== ablation on the development silhouettes (seed 1): 3 subject folds, forest seeds 0–{seeds - 1}",
          flush=True)
    for name, settings in ABLATION.items():
        if rows and name not in rows:
            continue
        settings = dict(settings)
        feature_set = settings.pop("features", "thesis")
        paired = settings.pop("point_groups", True)
        if feature_set not in cached:
            cached[feature_set] = rendered_silhouettes(1, feature_set)
        sequences, labels, groups, _, widths = cached[feature_set]
        if paired and any(w > 1 for w in widths):
            settings["groups"] = tuple(widths)
        folds = groups % 3
        runs = [evaluate(PhaseSpaceForest(random_state=seed, **settings), sequences, labels,
                         leave_one_group_out(folds)) for seed in range(seeds)]
        scores = [r["class_average"] for r in runs]
        pairs = [reversed_pair_accuracy(r) for r in runs]
        table[name] = {"class_average_per_seed": scores, "reversed_per_seed": pairs,
                       "cpu_ms_per_frame": float(np.mean([r["cpu_ms_per_frame"] for r in runs]))}
        spread = f" ± {np.std(scores, ddof=1):.3f}" if seeds > 1 else ""
        mean_pairs = "  ".join(f"{np.mean([p[k] for p in pairs]):.2f}" for k in pairs[0])
        print(f"{name:44s} class-avg {np.mean(scores):.3f}{spread} {[round(a, 3) for a in scores]}  "
              f"reversed pairs {mean_pairs}  test {table[name]['cpu_ms_per_frame']:.3f} cpu ms/frame", flush=True)
    return table


def run(set_name, chosen, out, curves, seeds=1, seeded=None, exact=False, silhouette_features=None):
    sequences, labels, groups, names, widths = SETS[set_name](silhouette_features) if set_name == "silhouettes" \
        else SETS[set_name]()
    print(f"== {set_name}: {len(sequences)} sequences, {len(set(labels))} classes, {len(names)} channels, "
          f"{sum(map(len, sequences))} frames", flush=True)
    results = {}
    for name, model in methods(set_name, widths).items():
        if chosen and name not in chosen and (exact or name.split()[0] not in chosen):
            continue
        r = evaluate(model, sequences, labels, leave_one_group_out(groups))
        results[name] = {k: r[k] for k in ("overall", "class_average", "train_seconds", "train_cpu_seconds",
                                           "ms_per_frame", "cpu_ms_per_frame")}
        pairs = ""
        if set_name == "silhouettes":
            results[name]["reversed"] = reversed_pair_accuracy(r)
            pairs = "  reversed " + " ".join(f"{v:.2f}" for v in results[name]["reversed"].values())
        print(f"{name:22s} overall {r['overall']:.3f}  class-avg {r['class_average']:.3f}{pairs}  "
              f"train {r['train_seconds']:6.2f} s (cpu {r['train_cpu_seconds']:6.2f})  "
              f"test {r['ms_per_frame']:.3f} ms/frame (cpu {r['cpu_ms_per_frame']:.3f})", flush=True)
        if name == "forest":
            plot_confusion(out / f"{set_name}_forest_confusion.png", r["confusion"], r["classes"])
        if name.startswith("forest") and seeds > 1 and (not seeded or name in seeded):
            reseeded = (PhaseSpaceForest(**{**model.get_params(), "random_state": seed}) for seed in range(1, seeds))
            runs = [r] + [evaluate(forest, sequences, labels, leave_one_group_out(groups)) for forest in reseeded]
            for key in ("overall", "class_average"):
                values = [run_[key] for run_ in runs]
                results[name][f"{key}_per_seed"] = values
                print(f"{name:22s} {key} over random_state 0–{seeds - 1}: {np.mean(values):.3f} ± "
                      f"{np.std(values, ddof=1):.3f}  {[round(a, 3) for a in values]}", flush=True)
            if set_name == "silhouettes":
                results[name]["reversed_per_seed"] = [reversed_pair_accuracy(run_) for run_ in runs]
    forest = methods(set_name, widths)["forest"].fit(sequences, labels)
    cao = Embedder(max_delay=forest.max_delay, max_dim=forest.max_dim).fit(sequences)  # E1 also where m is fixed
    e1 = cao.e1_
    plot_curve(out / f"{set_name}_e1.png", np.arange(1, len(e1) + 1), e1, f"{set_name}: mean E1 (Cao)", "m", "E1")
    counts = forest.selection_counts(names)
    plot_bars(out / f"{set_name}_forest_channels.png", list(counts["channels"]), list(counts["channels"].values()),
              f"{set_name}: forest tests per channel")
    plot_bars(out / f"{set_name}_forest_modes.png", list(counts["modes"]), list(counts["modes"].values()),
              f"{set_name}: forest tests per mode")
    summary = {"methods": results, "m": int(forest.embedder_.m_), "m_cao": int(cao.m_),
               "delays": forest.embedder_.delays_.tolist(),
               "e1": np.asarray(e1).tolist(), "forest_selection": counts}
    if curves:
        params = methods(set_name, widths)["forest"].get_params()
        curve = accuracy_vs_dimension(lambda m: PhaseSpaceForest(**{**params, "m": m}), sequences, labels,
                                      lambda: leave_one_group_out(groups), range(1, 6))
        plot_curve(out / f"{set_name}_forest_accuracy_vs_m.png", list(curve), list(curve.values()),
                   f"{set_name}: forest class-average accuracy", "m", "accuracy")
        summary["forest_accuracy_vs_m"] = curve
        print("forest class-average accuracy vs m:", curve, flush=True)
    return summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="*", default=list(SETS), choices=list(SETS))
    parser.add_argument("--methods", nargs="*", help="subset: forest, trajectory, bodv, dtw-1nn, or full names")
    parser.add_argument("--exact", action="store_true", help="--methods are full names only (no families)")
    parser.add_argument("--curves", action="store_true", help="also forest accuracy vs m = 1 … 5 (slow)")
    parser.add_argument("--seeds", type=int, default=1,
                        help="also the forests' accuracies over random_state 0 … N − 1 (mean ± sd)")
    parser.add_argument("--seeded", nargs="*", help="with --seeds: only these forests (full names; default all)")
    parser.add_argument("--ablation", action="store_true",
                        help="also the forest's ablation table on the development silhouettes (seed 1)")
    parser.add_argument("--rows", nargs="*", help="with --ablation: only these rows (ABLATION's names)")
    parser.add_argument("--silhouette-features", choices=list(SILHOUETTE_FEATURE_SETS),
                        help=f"the silhouette set's features (default {DEFAULT_SILHOUETTE_FEATURES!r})")
    parser.add_argument("--out", type=Path, default=Path("bench_out/recognition"))
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message="classes with a single training example")
    args.out.mkdir(parents=True, exist_ok=True)
    report = {}
    if args.ablation:
        report["ablation"] = ablation(args.out, args.seeds, args.rows)
    for set_name in args.sets:
        if set_name == "mocap6" and not MOCAP6.exists():
            print(f"skipping mocap6: {MOCAP6} is absent")
            continue
        start = time.perf_counter()
        report[set_name] = run(set_name, args.methods, args.out, args.curves, args.seeds, args.seeded, args.exact,
                                 args.silhouette_features)
        report[set_name]["seconds"] = time.perf_counter() - start
    (args.out / "results.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
