"""Behaviour segmentation figures (thesis §5.4, layout of Tables 5.1–5.2) with naive baselines.

Across subjects through the CLI, as users run it (``--only cli``): ``learn-segmentation-metric
--mirror`` on one subject's mocap6 captures, then ``segment --metric`` (and Euclidean) on the other
subject's (13 → 14, 14 → 13); five seed sets, set k = metric ``--seed k`` and HDP ``--seed 3k
--seeds 3``; mean ± sd over the seed sets of the per-set mean over the scored captures.  Scored
at the captures' 120 Hz with their per-frame labels.  Nothing is tuned on the scored captures:
two settings rows — the defaults (thesis window and words; ``min_behaviour_s`` = 2 s, fixed), and
window, words and shortest behaviour chosen from :data:`CV_GRID` by leave-one-capture-out
cross-validation inside the training subject (:func:`cv_settings`, passed to ``segment`` as
``--window --primitives --min-behaviour``); the change-point baselines' penalty and threshold are
chosen on the training subject's captures.  Baselines get the method's features (eq. 5.1 on the
body model, the one feature path) and the joint angles.

mocap6 (../shared/data/mocap6, the five captures with raw AMC): the ITML metric is learned on
some captures and the others are clustered — leave one capture out, and across subjects
(13 → 14, 14 → 13).  Rows: Euclidean (I), learned metric (normal, mirror, mirror + align),
equal time chunks, ruptures change points + distance-threshold clustering (its penalty and
threshold tuned on the training captures).  Columns: M1, M2, M3 (%), Error k (§5.4.2).
Synthetic: concatenations of procedural actions with known boundaries, the metric learned on
other procedural sequences (other subjects' sizes, other orders).  Then seconds per 10 000
input frames.

Run: .venv/bin/python benchmarks/bench_segmentation.py [--quick] [--only cli|mocap6|synthetic|speed] [--out DIR]
     [--cli-settings defaults|cv|both] [--direction 13-14|14-13|both]
"""

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from addon.body.procedural import ACTIONS, scaled_lengths, sequence  # noqa: E402
from addon.body.skeleton import default_skeleton  # noqa: E402
from addon.segmentation.baselines import change_point_clusters, equal_chunks  # noqa: E402
from addon.segmentation.datasets import LabelledMotion, load_labelled_amc, mocap6_motions  # noqa: E402
from addon.segmentation.metrics import evaluate  # noqa: E402
from addon.segmentation.motion import BodyMotion, FeatureSpace, motion_features  # noqa: E402
from addon.segmentation.pipeline import (SegmentationSettings, learn_metric, segment_features,  # noqa: E402
                                         segment_motion)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
FPS = 30.0
ANGLES = FeatureSpace(kind="angles")
CLI_SEED_SETS = 5
VARIANTS = {"normal": (False, False), "mirror": (True, False), "mirror+align": (True, True)}
CPD_GRID = tuple(itertools.product((5.0, 10.0, 20.0), (0.1, 0.2, 0.35)))
SEED_SETS = ((0, 1, 2), (3, 4, 5), (6, 7, 8))
# settings tried by the cross-validation on the training subject (the defaults first): windows of
# 0.5–2 s at 30 Hz, 10–21 words, the shortest behaviour 2 or 4 s; fixed before any capture was scored
CV_GRID = tuple({"window": w, "n_primitives": p, "min_behaviour_s": b}
                for w in (15, 30, 45, 60) for p in (21, 15, 10) for b in (2.0, 4.0))
CV_SEED_SETS = 2


def tuned_change_points(training):
    """(penalty, threshold quantile) of the change-point baseline with the best mean M3 on training."""
    def score(params):
        penalty, quantile = params
        return np.mean([evaluate(change_point_clusters(s.features, penalty=penalty, threshold_quantile=quantile),
                                 s.labels, FPS)["M3"] for s in training])
    return max(CPD_GRID, key=score)


def run_protocol(name, train_motions, test_motions, args, table):
    train = [m.features() for m in train_motions]
    mirrored = [m.features(mirror=True) for m in train_motions]
    metrics = {}
    for variant, (mirror, align) in VARIANTS.items():
        start = time.perf_counter()
        metrics[variant] = learn_metric(train, mirrored if mirror else [], alignment=align, slacks=args.slacks,
                                        n_triplets=args.triplets, random_state=0)
        print(f"  [{name}] metric {variant}: λ = {metrics[variant].slack:g} "
              f"({time.perf_counter() - start:.0f} s)", flush=True)
    cpd = tuned_change_points(train)
    for motion in test_motions:
        test = motion.features()
        rows = {"I (Euclidean)": None, **{f"A {variant}": metric for variant, metric in metrics.items()}}
        for row, metric in rows.items():  # every HDP seed set counts as one run
            for seeds in SEED_SETS[:args.seed_sets]:
                labels = segment_features(test.features, metric, SegmentationSettings(seeds=seeds)).labels
                table.setdefault(row, []).append(evaluate(labels, test.labels, FPS))
        table.setdefault("equal chunks (10)", []).append(evaluate(equal_chunks(len(test.labels), 10), test.labels, FPS))
        table.setdefault("change points (tuned on training)", []).append(
            evaluate(change_point_clusters(test.features, penalty=cpd[0], threshold_quantile=cpd[1]), test.labels,
                     FPS))
        print(f"  [{name}] {motion.name}: true k {len(np.unique(test.labels))}, change points pen {cpd[0]:g} "
              f"q {cpd[1]:g}; M3 " + ", ".join(f"{row.split(' (')[0]} {100 * scores[-1]['M3']:.0f}"
                                               for row, scores in table.items()), flush=True)



def cli(*args):
    """The headless runner as a user runs it (a subprocess); its stderr on failure."""
    done = subprocess.run([sys.executable, "-m", "headless_runner", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True)
    if done.returncode != 0:
        raise RuntimeError(f"headless_runner {' '.join(map(str, args[:2]))} failed:\n{done.stderr}")
    return done.stdout


def per_frame_baseline(motion, space, params):
    """Change-point labels at the motion's own frames from features of ``space``."""
    found = motion_features(motion.motion, space)
    return found.to_source_frames(change_point_clusters(found.features, penalty=params[0],
                                                        threshold_quantile=params[1]))


def cv_settings(train, name, seed_sets=CV_SEED_SETS):
    """Segmentation settings for the learned metric and for Euclidean, each by leave-one-capture-out
    cross-validation inside the training subject (mean M3 over folds and seed sets; the first of a tie).

    A fold learns the metric as ``learn-segmentation-metric --mirror --seed k`` does on the other
    training captures and segments the held-out one as ``segment`` does (the API route, whose labels
    are the CLI's: tests/test_segmentation_blender.py).  The scored subject is never seen.
    """
    folds = [(held, [m for m in train if m is not held]) for held in train]
    plain = {m.name: m.features() for m in train}
    mirrored = {m.name: m.features(mirror=True) for m in train}
    metrics = {(k, held.name): learn_metric([plain[m.name] for m in rest], [mirrored[m.name] for m in rest],
                                            random_state=k) for k in range(seed_sets) for held, rest in folds}
    chosen, lines = {}, []
    for row in ("learned", "euclidean"):
        means = []
        for grid in CV_GRID:
            scores = [evaluate(segment_motion(held.motion, metrics[k, held.name] if row == "learned" else None,
                                              SegmentationSettings(seeds=(3 * k, 3 * k + 1, 3 * k + 2), **grid))[0],
                               held.labels, held.fps) for k in range(seed_sets) for held, _ in folds]
            means.append(np.mean([s["M3"] for s in scores]))
            lines.append(f"    {row:9} {grid}: CV M2 {100 * np.nanmean([s['M2'] for s in scores]):.1f}, "
                         f"M3 {100 * means[-1]:.1f}, Error k {np.mean([s['error_k'] for s in scores]):.2f}")
        chosen[row] = CV_GRID[int(np.argmax(means))]
    print(f"  [{name}] settings by leave-one-capture-out CV on the training subject:\n" + "\n".join(lines)
          + f"\n  chosen: {chosen}", flush=True)
    return chosen


def cli_flags(grid):
    """``segment`` options for a settings dict of :data:`CV_GRID`."""
    return ("--window", grid["window"], "--primitives", grid["n_primitives"], "--min-behaviour",
            grid["min_behaviour_s"])


def cross_subject_cli(args):
    """Learn on one subject, segment the other (13 ↔ 14) through the CLI; 5 seed sets; the defaults and
    settings chosen by cross-validation on the training subject."""
    data = SHARED / "data"
    asf, labels = data / "cmu_asf" / "13.asf", data / "mocap6" / "truelabels"
    amcs = sorted((data / "mocap6" / "amc").glob("*.amc"))
    by_subject = {s: [a for a in amcs if a.stem.startswith(s + "_")] for s in ("13", "14")}
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    motions = {a.stem: load_labelled_amc(asf, a, labels / f"{a.stem}.txt") for a in amcs}
    seed_sets = range(2 if args.quick else CLI_SEED_SETS)
    runs = {}  # row -> seed set -> [scores per scored capture]
    defaults = CV_GRID[0]  # the thesis window and words, the fixed 2 s

    def score(row, k, found, name):
        runs.setdefault(row, {}).setdefault(k, []).append(evaluate(found, motions[name].labels, motions[name].fps))

    def segment(amc, k, grid, tag, metric=None):
        result = out / f"{amc.stem}_{metric.stem if metric else 'euclidean'}_{tag}_set{k}.json"
        cli("segment", amc, "--asf", asf, *(("--metric", metric) if metric else ()), "--seed", 3 * k,
            "--seeds", 3, *cli_flags(grid), "--json", result)
        return np.array(json.loads(result.read_text())["frame_labels"])

    directions = (("13", "14"), ("14", "13")) if args.direction == "both" else (tuple(args.direction.split("-")),)
    for train_subject, test_subject in directions:
        train = [motions[a.stem] for a in by_subject[train_subject]]
        cpd = {"pose": tuned_change_points([m.features() for m in train]),
               "angles": tuned_change_points([m.features(ANGLES) for m in train])}
        print(f"  [{train_subject} → {test_subject}] change points tuned on {train_subject}: {cpd}", flush=True)
        settings = {}
        if args.cli_settings in ("defaults", "both"):
            settings["defaults"] = {"learned": defaults, "euclidean": defaults}
        if args.cli_settings in ("cv", "both"):
            settings["CV on training subject"] = cv_settings(train, f"{train_subject} → {test_subject}")
        for k in seed_sets:
            metric = out / f"metric_{train_subject}_set{k}.npz"
            cli("learn-segmentation-metric", *by_subject[train_subject], "--asf", asf, "--labels", labels, "--mirror",
                "--seed", k, "--out", metric)
            for amc in by_subject[test_subject]:
                for tag, chosen in settings.items():
                    key = tag.split()[0]
                    score(f"A mirror (learned, CLI), {tag}", k, segment(amc, k, chosen["learned"], key, metric),
                          amc.stem)
                    score(f"I (Euclidean, CLI), {tag}", k, segment(amc, k, chosen["euclidean"], key), amc.stem)
                motion = motions[amc.stem]
                score("equal chunks (10)", k, equal_chunks(len(motion.labels), 10), amc.stem)
                score("change points, eq. 5.1 features", k, per_frame_baseline(motion, None, cpd["pose"]), amc.stem)
                score("change points, joint angles", k, per_frame_baseline(motion, ANGLES, cpd["angles"]), amc.stem)
                print(f"  [{train_subject} → {test_subject}] set {k} {amc.stem}: M3 " + ", ".join(
                    f"{row.split(' (')[0]}{'/cv' if 'CV' in row else ''} {100 * sets[k][-1]['M3']:.0f}"
                    for row, sets in runs.items() if k in sets), flush=True)
    lines = [(f"cross-subject through the CLI (13 ↔ 14, {len(seed_sets)} seed sets; mean ± sd over seed sets of "
              f"the mean over the {sum(len(by_subject[test]) for _, test in directions)} scored captures)"), "",
             "| method | M1 % | M2 % | M3 % | Error k |", "|---|---|---|---|---|"]
    for row, sets in runs.items():
        per_set = {key: [np.nanmean([s[key] for s in scores]) for scores in sets.values()]
                   for key in ("M1", "M2", "M3", "error_k")}
        cells = [f"{100 * np.mean(v):.1f} ± {100 * np.std(v):.1f}" for v in (per_set[m] for m in ("M1", "M2", "M3"))]
        lines.append(f"| {row} | {' | '.join(cells)} | {np.mean(per_set['error_k']):.2f} ± "
                     f"{np.std(per_set['error_k']):.2f} |")
    text = "\n".join(lines)
    (out / "cross_subject_cli.md").write_text(text + "\n")
    print("\n" + text, flush=True)


def print_table(title, table):
    print(f"\n{title}\n")
    print("| method | M1 % | M2 % | M3 % (± sd over runs) | Error k |\n|---|---|---|---|---|")
    for row, scores in table.items():
        mean = {k: np.nanmean([s[k] for s in scores]) for k in scores[0]}
        sd = np.std([s["M3"] for s in scores])
        print(f"| {row} | {100 * mean['M1']:.1f} | {100 * mean['M2']:.1f} | {100 * mean['M3']:.1f} ± {100 * sd:.1f} | "
              f"{mean['error_k']:.2f} |")
    runs = {row: len(scores) for row, scores in table.items()}
    print(f"\n(means over runs: {runs[next(iter(runs))]} per HDP row — test sequences × seed sets — and "
          f"{runs[list(runs)[-1]]} per baseline row)", flush=True)


def mocap6(args):
    motions = mocap6_motions(SHARED / "data")
    if args.quick:
        motions = motions[1:4]
    by_name = {m.name: m for m in motions}
    loo = {}
    for held in motions:
        run_protocol(f"leave {held.name} out", [m for m in motions if m is not held], [held], args, loo)
    print_table("mocap6, leave one capture out (metric learned on the other captures)", loo)
    cross = {}
    subject13 = [m for n, m in by_name.items() if n.startswith("13_")]
    subject14 = [m for n, m in by_name.items() if n.startswith("14_")]
    if subject13 and subject14:
        run_protocol("13 → 14", subject13, subject14, args, cross)
        run_protocol("14 → 13", subject14, subject13, args, cross)
        print_table("mocap6, across subjects (learned on 13, clustered 14, and back)", cross)
    return motions


def synthetic_motion(name, segments, seed, skeleton, scale):
    rng = np.random.default_rng(seed)
    lengths = scaled_lengths(skeleton, scale)
    poses, labels = sequence(skeleton, segments, fps=FPS, rng=rng, bone_lengths=lengths)
    codes = np.array([sorted(ACTIONS).index(label) for label in labels])
    return LabelledMotion(name, BodyMotion(skeleton, poses, lengths, FPS, name), codes)


def synthetic(args):
    skeleton = default_skeleton()
    actions = sorted(ACTIONS)
    rng = np.random.default_rng(42)
    n_train, n_test = (2, 2) if args.quick else (4, 5)

    def random_segments():
        chosen = rng.choice(actions, size=5, replace=False)
        return [(str(a), int(rng.integers(90, 200))) for a in chosen]

    train = [synthetic_motion(f"train {i}", [(a, int(rng.integers(90, 150))) for a in rng.permutation(actions)],
                              100 + i, skeleton, rng.uniform(0.9, 1.1)) for i in range(n_train)]
    test = [synthetic_motion(f"test {i}", random_segments(), 200 + i, skeleton, rng.uniform(0.9, 1.1))
            for i in range(n_test)]
    table = {}
    run_protocol("synthetic", train, test, args, table)
    print_table("synthetic procedural concatenations (5 actions of 10, 3–7 s each; metric from other subjects)",
                table)


def speed(motions):
    print("\nspeed (seconds per 10 000 input frames; a shared 2-core machine, so timings are noisy)\n")
    first = motions[0].motion
    joined = BodyMotion(first.skeleton, np.concatenate([m.motion.poses for m in motions]), first.bone_lengths,
                        first.fps, "all captures")
    labelled = [m.features() for m in motions[:2]]
    metric = learn_metric(labelled, slacks=(10.0,), n_triplets=3000)
    for name, chosen in (("Euclidean", None), ("learned metric", metric)):
        start = time.perf_counter()
        segment_motion(joined, chosen, SegmentationSettings())
        seconds = time.perf_counter() - start
        print(f"| {name} | {len(joined.poses)} frames at {first.fps:g} Hz | {seconds:.2f} s | "
              f"{1e4 * seconds / len(joined.poses):.2f} s per 10 000 frames |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer sequences (a smoke run)")
    parser.add_argument("--only", choices=("cli", "mocap6", "synthetic", "speed"))
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench20"),
                        help="metrics, segment JSON and the CLI table (default /tmp/bench20)")
    parser.add_argument("--cli-settings", choices=("defaults", "cv", "both"), default="both",
                        help="--only cli: the default settings, those chosen by CV on the training subject, or both")
    parser.add_argument("--direction", choices=("13-14", "14-13", "both"), default="both",
                        help="--only cli: learn on the first subject, segment the second (default both ways)")
    parser.add_argument("--triplets", type=int, default=3000)
    parser.add_argument("--slacks", type=float, nargs="+", default=(1.0, 10.0, 100.0))
    parser.add_argument("--seed-sets", type=int, default=3, choices=(1, 2, 3),
                        help="HDP seed sets per method and sequence, averaged (default 3)")
    args = parser.parse_args()
    have_data = (SHARED / "data" / "mocap6").is_dir()
    motions = None
    if args.only in (None, "cli") and have_data:
        cross_subject_cli(args)
    if args.only in (None, "mocap6") and have_data:
        motions = mocap6(args)
    if args.only in (None, "synthetic"):
        synthetic(args)
    if args.only in (None, "speed") and have_data:
        speed(motions or mocap6_motions(SHARED / "data"))
    if not have_data:
        print("../shared/data/mocap6 is absent: mocap6 tables and the speed figure skipped")


if __name__ == "__main__":
    main()
