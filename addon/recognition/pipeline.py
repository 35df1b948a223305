"""From files (or Blender) to trained recognisers and back: what the runner and the UI share.

Inputs are motions — ``.bvh``/``.amc`` (retargeted onto the body model), ``.npz`` with ``poses``
(``import-motion --poses``) or with a generic ``features`` T×Ξ array (any time series; optional
``names`` (Ξ,) and ``fps``) — or single-view silhouettes: a folder of mask images or a mask video
(foreground > 127), reduced to shape features (:func:`silhouette_features`: §4.6.2's 11, the extremities and the reach points) —
and per-frame labels (a JSON interval list or a text file with one
label per frame).  Channels constant over the training data are dropped (their MI is
undefined) and the kept names stored in the model, with the feature settings and the frame
rate; at recognition time a motion at another rate is resampled to the model's.
"""

import inspect
import json
from pathlib import Path

import numpy as np

from ..body.errors import InputError, quote, reading
from ..body.fileio import load_npz
from ..body.intervals import Interval, labels_from_intervals
from .datasets import cut_segments
from .features import FeatureSpec, pose_features, silhouette_features
from .methods import make_classifier

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")
SILHOUETTE_FPS = 25.0  # silhouette folders have no frame rate of their own (Weizmann's)


def poses_features(poses, skeleton, spec, bone_lengths=None):
    """(values, names, groups) of a pose sequence."""
    features = pose_features(poses, skeleton, spec, bone_lengths)
    return features.values, features.names, features.groups


def motion_features(path, skeleton_path=None, spec=FeatureSpec(), fps=None):
    """Features of one motion file: ``(values T×Ξ, names, groups, fps)``."""
    from ..body.skeleton import default_skeleton

    path = Path(path)
    suffix = path.suffix.lower()
    if not path.exists():
        raise InputError("no such file or folder", source=path)
    if is_silhouette_input(path):
        return (*silhouette_file_features(path), float(fps or SILHOUETTE_FPS))
    if suffix == ".npz":
        contents = load_npz(path)
        with reading(path):
            return _archive_features(contents, path, spec, fps)
    if suffix in (".bvh", ".amc"):
        from ..body.motion_io import read_motion
        from ..body.retarget import retarget

        options = {"fps": fps} if fps and suffix == ".amc" else {}
        result = retarget(read_motion(path, skeleton_path=skeleton_path, **options), default_skeleton())
        return (*poses_features(result.poses, result.skeleton, spec, result.bone_lengths), float(result.fps))
    raise InputError(f"unknown motion type {path.suffix!r} (expected .npz, .bvh, .amc, a silhouette folder or "
                     f"a mask video {'/'.join(VIDEO_SUFFIXES)})", source=path)


def is_silhouette_input(path):
    """Whether ``path`` is a silhouette folder or a mask video (by its kind, not its contents)."""
    path = Path(path)
    return path.is_dir() or path.suffix.lower() in VIDEO_SUFFIXES


def silhouette_file_features(path):
    """(values T×Ξ, names, groups) of the silhouettes in a mask folder or video (:func:`silhouette_features`)."""
    from ..tracking.observations import read_silhouettes

    masks = read_silhouettes(path)
    try:
        features = silhouette_features(masks)
    except InputError as error:
        raise InputError(error.problem, source=path) from None
    return features.values, features.names, features.groups


def _archive_features(contents, path, spec, fps):
    from ..body.skeleton import default_skeleton

    rate = float(contents.get("fps", fps or 30.0))
    if not 0 < rate < 1e6:
        raise InputError(f"fps must be positive and finite, not {rate:g}", source=path, where="fps")
    if "features" in contents:
        values = np.asarray(contents["features"], dtype=float)
        if values.ndim != 2:
            raise InputError(f"'features' must be T×Ξ (got shape {values.shape})", source=path, where="features")
        if not np.all(np.isfinite(values)):
            raise InputError("contains NaN or infinite values", source=path, where="features")
        names = [str(n) for n in contents["names"]] if "names" in contents else \
            [f"feature {i}" for i in range(values.shape[1])]
        if len(names) != values.shape[1]:
            raise InputError(f"{len(names)} names for {values.shape[1]} features", source=path, where="names")
        return values, names, [1] * values.shape[1], rate
    if "poses" in contents:
        skeleton = default_skeleton()
        poses = np.asarray(contents["poses"], dtype=float)
        if not np.all(np.isfinite(poses)):
            raise InputError("contains NaN or infinite values", source=path, where="poses")
        lengths = contents.get("bone_lengths")
        return (*poses_features(poses, skeleton, spec, lengths), rate)
    raise InputError("the archive holds neither 'poses' nor 'features'", source=path)


def read_frame_labels(path, n_frames):
    """Per-frame label strings ('' = unlabelled) from a JSON interval list, a synthetic take's
    ``ground_truth.json`` (its ``segments``) or a per-frame text file."""
    path = Path(path)
    with reading(path):
        text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        try:
            items = json.loads(text)
            if isinstance(items, dict) and "segments" in items:
                items = items["segments"]
            intervals = [Interval(str(d["label"]), int(d["start"]), int(d["end"])) for d in items]
        except RecursionError:
            raise InputError("invalid JSON: nested too deeply", source=path) from None
        except (ValueError, KeyError, TypeError, OverflowError) as error:
            raise InputError(f"expected a list of {{label, start, end}} objects ({quote(error, 60)})",
                             source=path) from None
        codes, names = labels_from_intervals(intervals, n_frames)
        return np.array([names[c] if c >= 0 else "" for c in codes])
    tokens = text.split()
    if len(tokens) != n_frames:
        raise InputError(f"{len(tokens)} labels for {n_frames} frames", source=path)
    return np.array(tokens)


def resample(values, fps, target_fps):
    """Linear resampling of a T×Ξ series from ``fps`` to ``target_fps``."""
    if abs(fps - target_fps) < 1e-6:
        return values
    t = np.arange(len(values)) / fps
    new_t = np.arange(0, t[-1] + 1e-9, 1.0 / target_fps)
    return np.column_stack([np.interp(new_t, t, values[:, k]) for k in range(values.shape[1])])


def training_segments(takes, min_frames=2, names=None):
    """Cut (values, per-frame labels) takes into labelled segments (unlabelled '' frames skipped).

    Returns ``(segments, labels, sources)``: each segment's source reads "<take name>, frames a–b"
    (``names``: one per take, e.g. its file; default "take i").
    """
    segments, labels, sources = [], [], []
    for i, (values, frame_labels) in enumerate(takes):
        seg, lab, starts = cut_segments(values, np.asarray(frame_labels), min_frames)
        take = names[i] if names is not None else f"take {i}"
        for s, label, start in zip(seg, lab, starts):
            if label != "":
                segments.append(s)
                labels.append(label)
                sources.append(f"{take}, frames {start}–{start + len(s) - 1} ({label})")
    if not segments:
        raise InputError("no labelled segments to train on", source="training data")
    return segments, np.array(labels), sources


def tracker_like_copies(poses, labels, fps, copies, seed=0, noise=None):
    """The labelled take ``(poses, labels)`` and ``copies`` versions of it as a markerless tracker
    would report them (:class:`~addon.recognition.datasets.TrackerNoise`: white and drifting
    angle errors, slips, pelvis and tilt noise), for training a recogniser that labels tracked motion."""
    from .datasets import TrackerNoise

    noise = noise or TrackerNoise()
    rng = np.random.default_rng(seed)
    return [(poses, labels)] + [(noise.apply(poses, fps, rng), labels) for _ in range(int(copies))]


def informative_channels(segments, names):
    """Mask of the channels that vary over the training segments."""
    stacked = np.concatenate(segments)
    keep = np.ptp(stacked, axis=0) > 1e-9 * np.maximum(1.0, np.abs(stacked).max(0))
    if not keep.any():
        raise InputError("every channel is constant over the training data", source="training data")
    return keep


def train(segments, labels, names, groups, method="forest", spec=None, fps=30.0, sources=None, **options):
    """Train a recogniser on labelled segments (``sources``: their names in messages, see
    :func:`training_segments`); returns ``(classifier, feature settings)``."""
    keep = informative_channels(segments, names)
    kept_groups, column = [], 0
    for width in groups:
        if keep[column:column + width].all():
            kept_groups.append(width)
        else:
            keep[column:column + width] = False
        column += width
    classifier = make_classifier(method, groups=tuple(kept_groups) if any(w > 1 for w in kept_groups) else None, **options)
    named = {"sources": sources} if "sources" in inspect.signature(classifier.fit).parameters else {}
    classifier.fit([s[:, keep] for s in segments], labels, **named)  # a registered fit(X, y) may not name them
    settings = {"spec": None if spec is None else spec.to_dict(), "names": [n for n, k in zip(names, keep) if k],
                "all_names": list(names), "fps": float(fps), "window": int(np.median([len(s) for s in segments])),
                "method": method}
    return classifier, settings


def select(values, names, settings, source="motion"):
    """The model's channels of a feature matrix, by name."""
    missing = [n for n in settings["names"] if n not in names]
    if missing:
        raise InputError(f"the motion lacks the model's channels {missing[:5]}", source=source)
    return values[:, [names.index(n) for n in settings["names"]]]
