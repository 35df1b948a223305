"""Labelled action sets: cutting labelled timelines into segments, and the mocap6 set."""

from pathlib import Path

import numpy as np

from ..body.errors import InputError


def cut_segments(Z, labels, min_length=1):
    """Runs of equal per-frame labels of a T×Ξ sequence → (segments, segment labels, starts).

    Negative integer labels (unlabelled frames) and runs shorter than ``min_length`` are skipped.
    """
    labels = np.asarray(labels)
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    bounds = np.concatenate([[0], change, [len(labels)]])
    segments, names, starts = [], [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        value = labels[a]
        if (np.issubdtype(labels.dtype, np.integer) and value < 0) or b - a < min_length:
            continue
        segments.append(np.asarray(Z[a:b], dtype=float))
        names.append(value)
        starts.append(int(a))
    return segments, np.array(names), np.array(starts)


def load_mocap6(path):
    """``mocap6.mat`` → dict of sequences (T×12 at 10 fps), per-frame label names, file names, channels."""
    from scipy.io import loadmat

    path = Path(path)
    try:
        mat = loadmat(path, squeeze_me=True, struct_as_record=False)
    except (OSError, ValueError) as error:
        raise InputError(f"cannot read the MAT file ({error})", source=path) from None
    if "DataBySeq" not in mat:
        raise InputError("not the mocap6 layout (no DataBySeq)", source=path)
    actions = [str(a) for a in mat["ActionNames"]]
    sequences, labels, files = [], [], []
    for seq in mat["DataBySeq"]:
        sequences.append(np.asarray(seq.X, dtype=float))
        labels.append(np.array([actions[int(z) - 1] for z in np.ravel(seq.TrueZ)]))
        files.append(str(seq.filename))
    return {"sequences": sequences, "labels": labels, "files": files, "actions": actions,
            "channels": [str(c) for c in mat["ChannelNames"]], "fps": 10.0}


def mocap6_segments(path):
    """The labelled segments of mocap6: (segments, labels, sequence index of each segment)."""
    data = load_mocap6(path)
    segments, labels, groups = [], [], []
    for i, (Z, lab) in enumerate(zip(data["sequences"], data["labels"])):
        seg, names, _ = cut_segments(Z, lab)
        segments += seg
        labels += list(names)
        groups += [i] * len(seg)
    return segments, np.array(labels), np.array(groups)
