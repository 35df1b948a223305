"""Labelled mocap for metric learning and evaluation: ASF/AMC with per-frame action labels.

The mocap6 set (../shared/data/mocap6, Fox et al. 2014) labels CMU captures at 10 fps: label
``n`` covers the 120-Hz frames [12n, 12n + 12), the blocks its data were averaged over.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..body.errors import InputError, reading
from .motion import BodyMotion, motion_features, read_body_motion
from .pipeline import LabelledSequence

MOCAP6_ACTIONS = ("JumpJack", "Jog", "Squat", "KneeRaise", "ArmCircle", "Twist", "SideReach", "Box", "UpDown",
                  "ToeTouchOneHand", "SideBend", "ToeTouchTwoHands")


@dataclass
class LabelledMotion:
    """A motion on the body model (:class:`BodyMotion`) with one label per frame."""

    name: str
    motion: BodyMotion
    labels: np.ndarray

    @property
    def fps(self):
        return self.motion.fps

    def features(self, space=None, mirror=False):
        """Features of the one feature path (:func:`motion_features`) and the labels of their frames."""
        found = motion_features(self.motion, space, mirror=mirror)
        return LabelledSequence(found.features, self.labels[found.frames],
                                self.name + (" (mirrored)" if mirror else ""), found.space)


def read_label_file(path, frame_count, label_fps, fps):
    """Per-frame labels (frame_count,) from a whitespace-separated label file at ``label_fps``."""
    with reading(path):
        text = Path(path).read_text(encoding="utf-8")
    try:
        values = np.array(text.split(), dtype=int)
    except (ValueError, OverflowError):
        raise InputError("labels must be whitespace-separated integers", source=path) from None
    block = fps / label_fps
    index = np.floor(np.arange(frame_count) / block).astype(int)
    if len(values) == 0 or index[-1] >= len(values) + 1:
        raise InputError(f"{len(values)} labels at {label_fps:g} fps do not cover {frame_count} frames at {fps:g}",
                         source=path)
    return values[np.minimum(index, len(values) - 1)]


def load_labelled_amc(asf_path, amc_path, labels_path, label_fps=10.0):
    """An ASF/AMC capture on the body model (:func:`read_body_motion`) with its per-frame labels."""
    motion = read_body_motion(amc_path, skeleton_path=asf_path)
    labels = read_label_file(labels_path, len(motion.poses), label_fps, motion.fps)
    return LabelledMotion(Path(amc_path).stem, motion, labels)


def mocap6_motions(root):
    """The mocap6 captures that have raw AMC (13_29, 13_30, 13_31, 14_14, 14_20), subject 13's ASF for all."""
    root = Path(root)
    asf = root / "cmu_asf" / "13.asf"
    return [load_labelled_amc(asf, amc, root / "mocap6" / "truelabels" / f"{amc.stem}.txt")
            for amc in sorted((root / "mocap6" / "amc").glob("*.amc"))]
