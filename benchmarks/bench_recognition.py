"""Action recognition benchmark (thesis §4.6): every method and the DTW-1NN baseline, side by side.

Sets:
* ``mocap6`` — ../shared/data/mocap6: the 38 labelled segments (12 exercises, 12 channels,
  10 fps), leave-one-sequence-out;
* ``synthetic`` — procedural actions on the body model (10 actions × 4 subjects × 2 takes of
  1–1.7 s at 30 fps, random heading, tempo, amplitude and size, 8° angle noise, 5 % tracking
  slips), view-invariant angles + tilt + height, leave-one-subject-out;
* ``synthetic-reversed`` — 3 subjects of that set, each take also played backwards as its own
  class (20 classes with the same postures: only the dynamics tell them apart).

For each method: overall and class-average accuracy, mean training seconds per fold and test
milliseconds per input frame, wall clock and process CPU (on a shared machine the wall clock is
noisy; run with OMP_NUM_THREADS=1 so that CPU time is one core's).  Writes
``results.json`` and PNGs (confusion of the forest, E1 curve, forest accuracy vs m, how often
the forest picks each channel and mode) to ``--out``.

    .venv/bin/python benchmarks/bench_recognition.py --out bench_out/recognition
    .venv/bin/python benchmarks/bench_recognition.py --sets mocap6 --methods forest dtw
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
from addon.recognition.evaluation import (
    accuracy_vs_dimension,
    evaluate,
    leave_one_group_out,
    plot_bars,
    plot_confusion,
    plot_curve,
)
from addon.recognition.features import FeatureSpec, pose_features
from addon.recognition.forest import PhaseSpaceForest
from addon.recognition.pipeline import informative_channels
from addon.recognition.trajectory import TrajectoryMatchingClassifier

MOCAP6 = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap6" / "mocap6.mat"


def mocap6_set():
    segments, labels, groups = mocap6_segments(MOCAP6)
    return segments, labels, groups, load_mocap6(MOCAP6)["channels"]


def synthetic_set(subjects=5):
    skeleton = default_skeleton()
    poses, labels, groups, lengths = procedural_action_set(skeleton, subjects=subjects, seed=0)
    features = [pose_features(p, skeleton, FeatureSpec(), bl) for p, bl in zip(poses, lengths)]
    values = [f.values for f in features]
    keep = informative_channels(values, features[0].names)
    return [v[:, keep] for v in values], labels, groups, [n for n, k in zip(features[0].names, keep) if k]


def reversed_set():
    """Dynamics only: 3 subjects' takes played forwards and backwards (20 classes, same postures)."""
    values, labels, groups, names = synthetic_set(subjects=3)
    return (values + [v[::-1].copy() for v in values], np.r_[labels, [f"{label} reversed" for label in labels]],
            np.r_[groups, groups], names)


SETS = {"mocap6": mocap6_set, "synthetic": synthetic_set, "synthetic-reversed": reversed_set}


def methods(set_name):
    """Per-set settings: mocap6 at 10 fps has segments of 17 frames, hence L = 9 and τ ≤ 2."""
    forest = dict(patch_length=9, max_delay=2) if set_name == "mocap6" else dict(patch_length=15)
    delta = 5 if set_name == "mocap6" else 10
    return {
        "forest": PhaseSpaceForest(random_state=0, **forest),
        "forest m=1": PhaseSpaceForest(m=1, random_state=0, **forest),
        "trajectory svm": TrajectoryMatchingClassifier("svm", delta=delta),
        "trajectory weighted": TrajectoryMatchingClassifier("weighted", delta=delta),
        "trajectory m=1 (DTW)": TrajectoryMatchingClassifier("svm", m=1),
        "bodv k-means": BagOfDelayVectorsClassifier(clustering="kmeans", random_state=0),
        "bodv ward": BagOfDelayVectorsClassifier(clustering="ward", random_state=0),
        "dtw-1nn": DTWNearestNeighbor(),
    }


def run(set_name, chosen, out, curves):
    sequences, labels, groups, names = SETS[set_name]()
    print(f"== {set_name}: {len(sequences)} sequences, {len(set(labels))} classes, {len(names)} channels, "
          f"{sum(map(len, sequences))} frames", flush=True)
    results = {}
    for name, model in methods(set_name).items():
        if chosen and name.split()[0] not in chosen and name not in chosen:
            continue
        r = evaluate(model, sequences, labels, leave_one_group_out(groups))
        results[name] = {k: r[k] for k in ("overall", "class_average", "train_seconds", "train_cpu_seconds",
                                           "ms_per_frame", "cpu_ms_per_frame")}
        print(f"{name:22s} overall {r['overall']:.3f}  class-avg {r['class_average']:.3f}  "
              f"train {r['train_seconds']:6.2f} s (cpu {r['train_cpu_seconds']:6.2f})  "
              f"test {r['ms_per_frame']:.3f} ms/frame (cpu {r['cpu_ms_per_frame']:.3f})", flush=True)
        if name == "forest":
            plot_confusion(out / f"{set_name}_forest_confusion.png", r["confusion"], r["classes"])
    forest = methods(set_name)["forest"].fit(sequences, labels)
    e1 = forest.embedder_.e1_
    plot_curve(out / f"{set_name}_e1.png", np.arange(1, len(e1) + 1), e1, f"{set_name}: mean E1 (Cao)", "m", "E1")
    counts = forest.selection_counts(names)
    plot_bars(out / f"{set_name}_forest_channels.png", list(counts["channels"]), list(counts["channels"].values()),
              f"{set_name}: forest tests per channel")
    plot_bars(out / f"{set_name}_forest_modes.png", list(counts["modes"]), list(counts["modes"].values()),
              f"{set_name}: forest tests per mode")
    summary = {"methods": results, "m": int(forest.embedder_.m_), "delays": forest.embedder_.delays_.tolist(),
               "e1": np.asarray(e1).tolist(), "forest_selection": counts}
    if curves:
        params = methods(set_name)["forest"].get_params()
        curve = accuracy_vs_dimension(lambda m: PhaseSpaceForest(**{**params, "m": m}), sequences, labels,
                                      lambda: leave_one_group_out(groups), range(1, 6))
        plot_curve(out / f"{set_name}_forest_accuracy_vs_m.png", list(curve), list(curve.values()),
                   f"{set_name}: forest class-average accuracy", "m", "accuracy")
        summary["forest_accuracy_vs_m"] = curve
        print("forest class-average accuracy vs m:", curve, flush=True)
    return summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    parser.add_argument("--methods", nargs="*", help="subset: forest, trajectory, bodv, dtw-1nn, or full names")
    parser.add_argument("--curves", action="store_true", help="also forest accuracy vs m = 1 … 5 (slow)")
    parser.add_argument("--out", type=Path, default=Path("bench_out/recognition"))
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message="classes with a single training example")
    args.out.mkdir(parents=True, exist_ok=True)
    report = {}
    for set_name in args.sets:
        if set_name == "mocap6" and not MOCAP6.exists():
            print(f"skipping mocap6: {MOCAP6} is absent")
            continue
        start = time.perf_counter()
        report[set_name] = run(set_name, args.methods, args.out, args.curves)
        report[set_name]["seconds"] = time.perf_counter() - start
    (args.out / "results.json").write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
