"""Evaluation protocols and figures (thesis §4.6): splits, accuracies, confusion, curves, PNGs.

Protocols yield (train, test) index arrays: leave-one-out, leave-one-group-out (a subject or a
recording), and repeated random 2/3–1/3 splits.  :func:`evaluate` runs a classifier over a
protocol and reports overall accuracy (correct / all), class-average accuracy (mean per-class
recall over the classes present in the tests), the confusion matrix and timings: training
seconds and test milliseconds per input frame.  Plots are drawn with OpenCV (no matplotlib).
"""

import time

import numpy as np
from sklearn.base import clone
from sklearn.metrics import confusion_matrix

from ..body.errors import InputError


def leave_one_out(n):
    for i in range(n):
        yield np.setdiff1d(np.arange(n), [i]), np.array([i])


def leave_one_group_out(groups):
    groups = np.asarray(groups)
    for g in np.unique(groups):
        yield np.flatnonzero(groups != g), np.flatnonzero(groups == g)


def random_splits(labels, n_splits=10, test_fraction=1 / 3, random_state=None):
    """Repeated random splits, stratified: ⌈fraction⌉ of each class (with ≥ 2 examples) to test."""
    labels = np.asarray(labels)
    rng = np.random.default_rng(random_state)
    for _ in range(n_splits):
        test = []
        for c in np.unique(labels):
            members = rng.permutation(np.flatnonzero(labels == c))
            if len(members) >= 2:
                test += members[:max(1, int(round(test_fraction * len(members))))].tolist()
        test = np.sort(test)
        yield np.setdiff1d(np.arange(len(labels)), test), test


def overall_accuracy(truth, predicted):
    return float(np.mean(np.asarray(truth) == np.asarray(predicted)))


def class_average_accuracy(truth, predicted):
    truth, predicted = np.asarray(truth), np.asarray(predicted)
    return float(np.mean([np.mean(predicted[truth == c] == c) for c in np.unique(truth)]))


def evaluate(classifier, sequences, labels, splits):
    """Cross-validate a classifier; returns accuracies, confusion (over all labels) and timings."""
    labels = np.asarray(labels)
    predicted = np.empty(len(labels), dtype=labels.dtype)
    tested = np.zeros(len(labels), bool)
    train_seconds, train_cpu, test_seconds, test_cpu, test_frames = [], [], 0.0, 0.0, 0
    for train, test in splits:
        if len(np.unique(labels[train])) < 2:
            raise InputError("a training split holds fewer than 2 classes", source="evaluate")
        model = clone(classifier)
        start, cpu = time.perf_counter(), time.process_time()
        model.fit([sequences[i] for i in train], labels[train])
        train_seconds.append(time.perf_counter() - start)
        train_cpu.append(time.process_time() - cpu)
        start, cpu = time.perf_counter(), time.process_time()
        predicted[test] = model.predict([sequences[i] for i in test])
        test_seconds += time.perf_counter() - start
        test_cpu += time.process_time() - cpu
        test_frames += sum(len(sequences[i]) for i in test)
        tested[test] = True
    truth, guess = labels[tested], predicted[tested]
    names = np.unique(labels)
    return {"overall": overall_accuracy(truth, guess), "class_average": class_average_accuracy(truth, guess),
            "confusion": confusion_matrix(truth, guess, labels=names), "classes": names.tolist(),
            "predicted": guess, "truth": truth, "train_seconds": float(np.mean(train_seconds)),
            "train_cpu_seconds": float(np.mean(train_cpu)), "ms_per_frame": 1000.0 * test_seconds / max(test_frames, 1),
            "cpu_ms_per_frame": 1000.0 * test_cpu / max(test_frames, 1)}


def accuracy_vs_dimension(make_classifier, sequences, labels, splits_factory, dimensions):
    """Class-average accuracy for each embedding dimension m (Figs. 4.10a, 4.12a, 4.20a)."""
    return {int(m): evaluate(make_classifier(m), sequences, labels, splits_factory())["class_average"]
            for m in dimensions}


# ---------------------------------------------------------------------- PNG figures
def _canvas(width, height):
    return np.full((height, width, 3), 255, np.uint8)


def _write(path, image):
    import cv2

    from ..body.fileio import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise InputError("cannot write the PNG", source=path)
    return path


def curve_image(xs, ys, title, xlabel, ylabel, width=480, height=320):
    """A line plot with dots (E1 curves, accuracy vs embedding dimension), as an H×W×3 image."""
    import cv2

    img = _canvas(width, height)
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    left, right, top, bottom = 60, width - 20, 40, height - 50
    y_lo, y_hi = min(0.0, np.nanmin(ys)), max(1.0, np.nanmax(ys))
    x_lo, x_hi = xs.min(), max(xs.max(), xs.min() + 1)
    px = left + (xs - x_lo) / (x_hi - x_lo) * (right - left)
    py = bottom - (ys - y_lo) / (y_hi - y_lo) * (bottom - top)
    cv2.rectangle(img, (left, top), (right, bottom), (0, 0, 0), 1)
    for value in np.linspace(y_lo, y_hi, 5):
        y = int(bottom - (value - y_lo) / (y_hi - y_lo) * (bottom - top))
        cv2.putText(img, f"{value:.2f}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for x, value in zip(px, xs):
        cv2.putText(img, f"{value:g}", (int(x) - 5, bottom + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    points = np.stack([px, py], 1)[np.isfinite(py)].astype(np.int32)
    cv2.polylines(img, [points], False, (200, 80, 0), 2)
    for x, y in points:
        cv2.circle(img, (int(x), int(y)), 4, (200, 80, 0), -1)
    cv2.putText(img, title, (left, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, xlabel, ((left + right) // 2 - 30, height - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, ylabel, (5, top - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return img


def bars_image(names, values, title, width=640, height=360):
    """A bar chart (how often the forest picks each joint, feature or mode: Figs. 4.7–4.9), as an image."""
    import cv2

    img = _canvas(width, height)
    values = np.asarray(values, float)
    left, right, top, bottom = 40, width - 10, 40, height - 110
    step = (right - left) / max(len(values), 1)
    peak = max(values.max(), 1e-12) if len(values) else 1.0
    for i, (name, value) in enumerate(zip(names, values)):
        x0 = int(left + i * step + 2)
        x1 = int(left + (i + 1) * step - 2)
        cv2.rectangle(img, (x0, int(bottom - value / peak * (bottom - top))), (x1, bottom), (60, 140, 220), -1)
        label = np.full((14, 100, 3), 255, np.uint8)
        cv2.putText(label, str(name)[:16], (0, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
        rotated = cv2.rotate(label, cv2.ROTATE_90_COUNTERCLOCKWISE)
        xc = max(0, min(width - 14, (x0 + x1) // 2 - 7))
        img[bottom + 5:bottom + 105, xc:xc + 14] = np.minimum(img[bottom + 5:bottom + 105, xc:xc + 14], rotated)
    cv2.putText(img, f"{title} (max {peak:g})", (left, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    return img


def confusion_image(matrix, names, cell=36):
    """A confusion matrix as a heat map with counts (rows: truth, columns: prediction), as an image."""
    import cv2

    matrix = np.asarray(matrix)
    n = len(names)
    margin = 120
    img = _canvas(margin + n * cell + 10, margin + n * cell + 10)
    rows = matrix.sum(1, keepdims=True)
    share = matrix / np.maximum(rows, 1)
    for i in range(n):
        for j in range(n):
            shade = int(255 * (1 - share[i, j]))
            x, y = margin + j * cell, margin + i * cell
            cv2.rectangle(img, (x, y), (x + cell, y + cell), (255, shade, shade), -1)
            cv2.rectangle(img, (x, y), (x + cell, y + cell), (180, 180, 180), 1)
            if matrix[i, j]:
                cv2.putText(img, str(matrix[i, j]), (x + 8, y + cell // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            (0, 0, 0) if share[i, j] < 0.6 else (255, 255, 255), 1)
        cv2.putText(img, str(names[i])[:14], (2, margin + i * cell + cell // 2 + 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.35, (0, 0, 0), 1)
        label = np.full((14, margin - 10, 3), 255, np.uint8)
        cv2.putText(label, str(names[i])[:14], (0, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
        rotated = cv2.rotate(label, cv2.ROTATE_90_COUNTERCLOCKWISE)
        x = margin + i * cell + cell // 2 - 7
        img[5:margin - 5, x:x + 14] = np.minimum(img[5:margin - 5, x:x + 14], rotated)
    return img


def plot_curve(path, *args, **kwargs):
    """Write :func:`curve_image` to a PNG file."""
    return _write(path, curve_image(*args, **kwargs))


def plot_bars(path, *args, **kwargs):
    """Write :func:`bars_image` to a PNG file."""
    return _write(path, bars_image(*args, **kwargs))


def plot_confusion(path, *args, **kwargs):
    """Write :func:`confusion_image` to a PNG file."""
    return _write(path, confusion_image(*args, **kwargs))
