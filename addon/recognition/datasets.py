"""Labelled action sets: cutting labelled timelines into segments, and the mocap6 set."""

from pathlib import Path

import numpy as np

from ..body.errors import InputError
from ..body.intervals import label_runs


def cut_segments(Z, labels, min_length=1):
    """Runs of equal per-frame labels of a T×Ξ sequence → (segments, segment labels, starts).

    Negative integer labels (unlabelled frames) and runs shorter than ``min_length`` are skipped.
    """
    labels = np.asarray(labels)
    segments, names, starts = [], [], []
    for a, b in zip(*label_runs(labels)):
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


def procedural_action_set(skeleton, actions=None, subjects=4, takes=2, frames=(45, 75), fps=30.0,
                          noise_degrees=2.0, glitch_rate=0.0, seed=0):
    """A synthetic labelled set from :mod:`addon.body.procedural`: one pose sequence per take.

    Each subject has its own size (×0.85–1.15); each take its own tempo (×0.75–1.3), amplitude
    (×0.75–1.2), heading (any), start phase and length, plus Gaussian noise on every angle
    (``noise_degrees``) and 1 cm on the pelvis — a tracker's output rather than clean mocap;
    ``glitch_rate`` of the frames also get one joint angle off by ±40° (a tracking slip).
    Returns ``(poses list, labels, subject of each take, bone lengths of each take)``.
    """
    from ..body import procedural

    rng = np.random.default_rng(seed)
    actions = list(actions or procedural.ACTIONS)
    poses, labels, groups, lengths = [], [], [], []
    for subject in range(subjects):
        bone_lengths = procedural.scaled_lengths(skeleton, rng.uniform(0.85, 1.15))
        for name in actions:
            for _ in range(takes):
                n = int(rng.integers(frames[0], frames[1] + 1))
                offset = int(rng.integers(0, int(fps)))
                motion = procedural.ACTIONS[name](skeleton, frames=n + offset, fps=fps,
                                                  speed=rng.uniform(0.75, 1.3), amplitude=rng.uniform(0.75, 1.2),
                                                  bone_lengths=bone_lengths, rng=rng)[offset:]
                heading = rng.uniform(-np.pi, np.pi)
                c, s = np.cos(heading), np.sin(heading)
                motion[:, :2] = motion[:, :2] @ np.array([[c, s], [-s, c]])
                motion[:, 5] += heading
                motion[:, 6:] += np.radians(noise_degrees) * rng.standard_normal(motion[:, 6:].shape)
                motion[:, :3] += 0.01 * rng.standard_normal(motion[:, :3].shape)
                slips = np.flatnonzero(rng.random(len(motion)) < glitch_rate)
                motion[slips, rng.integers(6, motion.shape[1], len(slips))] += np.radians(40) * rng.choice(
                    [-1, 1], len(slips))
                poses.append(motion)
                labels.append(name)
                groups.append(subject)
                lengths.append(bone_lengths)
    return poses, np.array(labels), np.array(groups), lengths
