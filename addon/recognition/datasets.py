"""Labelled action sets: cutting labelled timelines into segments, and the mocap6 set."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..body import procedural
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


# The synthetic benchmark set (§4.6 on generated motion).  Each ingredient models a source of
# variation that real recordings of segmented actions have; see :func:`procedural_action_set`.
BENCHMARK_ACTIONS = ("walk", "walk_backward", "jog", "run", "jump", "wave", "punch", "kick", "crouch", "clap",
                     "arm_circles", "arm_circles_backward", "sit_down", "stand_up", "pick_up", "put_down",
                     "swipe_left", "swipe_right", "draw_circle_clockwise", "draw_circle_counterclockwise")
SEGMENTS = {"trunk": ("spine", "neck", "head_top"), "arms": ("shoulder", "elbow", "wrist", "hand"),
            "legs": ("hip", "knee", "ankle", "toe")}
ONE_HANDED = ("wave", "pick_up", "put_down")  # right-handed in the library; mirrored for a left-handed take
LEFT_HANDED_TAKES = 0.3


@dataclass(frozen=True)
class TrackerNoise:
    """What a markerless tracker adds to the true angles (degrees, seconds, metres).

    White noise per frame; a slowly drifting error per DOF (first-order autoregressive with
    correlation time ``drift_seconds``); slips — a DOF off by ``slip_degrees`` for
    ``slip_frames`` frames (a limb locked onto the wrong image evidence), starting at
    ``slip_rate`` of the frames; noise on the pelvis position and on the root tilt.  Optional:
    ``offset_degrees``, a constant error per DOF and take (the tracker settled in a wrong pose),
    ``tilt_offset_degrees`` the same for the root tilt, and ``dof_gains`` (one per DOF after the
    root's six) scaling the drifting and constant errors per DOF.
    """

    white_degrees: float = 5.0
    drift_degrees: float = 6.0
    drift_seconds: float = 0.5
    slip_rate: float = 0.03
    slip_frames: tuple = (2, 8)
    slip_degrees: tuple = (20.0, 60.0)
    pelvis_metres: float = 0.01
    tilt_degrees: float = 1.5
    offset_degrees: float = 0.0
    tilt_offset_degrees: float = 0.0
    dof_gains: tuple | None = None

    def apply(self, motion, fps, rng):
        """The T×D poses ``motion`` (at ``fps``) as the tracker reports them."""
        out = motion.copy()
        T, K = len(out), out.shape[1] - 6
        gains = np.ones(K) if self.dof_gains is None else np.asarray(self.dof_gains, dtype=float)
        if gains.shape != (K,):
            raise InputError(f"dof_gains needs {K} values, one per DOF after the root's six (got {gains.size})",
                             source="tracker noise")
        out[:, 6:] += np.radians(self.white_degrees) * rng.standard_normal((T, K))
        if self.drift_degrees > 0:
            a = np.exp(-1.0 / (self.drift_seconds * fps))
            shocks = np.sqrt(1 - a * a) * rng.standard_normal((T, K))
            drift = np.empty((T, K))
            drift[0] = rng.standard_normal(K)
            for t in range(1, T):
                drift[t] = a * drift[t - 1] + shocks[t]
            out[:, 6:] += np.radians(self.drift_degrees) * gains * drift
        for start in np.flatnonzero(rng.random(T) < self.slip_rate):
            length = int(rng.integers(self.slip_frames[0], self.slip_frames[1] + 1))
            out[start:start + length, 6 + rng.integers(K)] += np.radians(
                rng.uniform(*self.slip_degrees)) * rng.choice([-1.0, 1.0])
        out[:, :3] += self.pelvis_metres * rng.standard_normal((T, 3))
        out[:, 3:5] += np.radians(self.tilt_degrees) * rng.standard_normal((T, 2))
        if self.offset_degrees > 0:
            out[:, 6:] += np.radians(self.offset_degrees) * gains * rng.standard_normal(K)
        if self.tilt_offset_degrees > 0:
            out[:, 3:5] += np.radians(self.tilt_offset_degrees) * rng.standard_normal(2)
        return out


def tracked_motion_noise(skeleton, arm_gain=3.0):
    """:class:`TrackerNoise` as measured on the demo's tracked take (HPF+LocalOpt at 900 evaluations,
    four 640×480 cameras; docs/recognition.md): errors that drift with a correlation time of about
    0.25 s and a constant part per take, 10° on the trunk and legs and ``arm_gain`` times that on the
    shoulders and elbows (the silhouettes constrain the arms least), a 6° constant tilt, 2 cm on the
    pelvis, no slips."""
    arms = [any(part in name for part in ("shoulder", "elbow")) for name in skeleton.dof_names[6:]]
    return TrackerNoise(white_degrees=3.0, drift_degrees=10.0, drift_seconds=0.25, slip_rate=0.0, pelvis_metres=0.02,
                        tilt_degrees=3.0, offset_degrees=10.0, tilt_offset_degrees=6.0,
                        dof_gains=tuple(np.where(arms, arm_gain, 1.0)))


@dataclass
class SubjectStyle:
    """One performer: anthropometry, habitual tempo and amplitude, and for each action the
    subject's manner of performing it — posture offsets and per-DOF movement gains."""

    bone_lengths: np.ndarray
    tempo: float
    amplitude: float
    manners: dict  # action → (posture offsets (K,) in radians, gains (K,) × each DOF's excursion)

    @classmethod
    def draw(cls, skeleton, actions, rng):
        """Size ×0.88–1.12 with trunk, arm and leg proportions ×0.94–1.06 each; tempo ×0.8–1.2,
        amplitude ×0.8–1.15; subject-wide posture offsets N(0, 4°) (within ±8°) and gains
        N(1, 0.1) (within 0.8–1.2), and per action N(0, 3°) more offset (within ±6°) and
        × N(1, 0.15) gains (within 0.7–1.3)."""
        lengths = skeleton.default_lengths * rng.uniform(0.88, 1.12)
        sided = skeleton.joint_mirror != np.arange(skeleton.n_joints)
        parts = [name[1:] if s else name for name, s in zip(skeleton.joint_names, sided)]
        for members in SEGMENTS.values():
            lengths = lengths * np.where(np.isin(parts, members), rng.uniform(0.94, 1.06), 1.0)
        tempo, amplitude = rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.15)
        K = skeleton.n_dofs - 6
        posture = np.radians(np.clip(4.0 * rng.standard_normal(K), -8.0, 8.0))
        gains = np.clip(1.0 + 0.1 * rng.standard_normal(K), 0.8, 1.2)
        manners = {action: (posture + np.radians(np.clip(3.0 * rng.standard_normal(K), -6.0, 6.0)),
                            gains * np.clip(1.0 + 0.15 * rng.standard_normal(K), 0.7, 1.3)) for action in actions}
        return cls(lengths, tempo, amplitude, manners)


def _tempo_drift(n, fps, rng, depth=0.15):
    """A monotone time map (n,) from 0 to n − 1: the tempo swings ±``depth`` over 1.5–3 s cycles."""
    t = np.arange(n) / fps
    rate = np.exp(depth * np.sin(2 * np.pi * t / rng.uniform(1.5, 3.0) + rng.uniform(0, 2 * np.pi)))
    clock = np.concatenate([[0.0], np.cumsum(rate[:-1])])
    return clock * (n - 1) / max(clock[-1], 1e-12)


def _styled(motion, posture, gains, skeleton, bone_lengths):
    """A take in a subject's manner: ``gains`` about the take's mean posture plus ``posture``
    offsets, the pelvis height moved with the feet so that the contacts (and any flight) stay."""
    feet = [skeleton.joint_index[n] for n in procedural.FEET]
    before = skeleton.joint_positions(motion, bone_lengths)[:, feet, 2].min(axis=1)
    angles = motion[:, 6:]
    mean = angles.mean(axis=0)
    out = motion.copy()
    out[:, 6:] = mean + gains * (angles - mean) + posture
    out = skeleton.clip_to_limits(out)
    after = skeleton.joint_positions(out, bone_lengths)[:, feet, 2].min(axis=1)
    out[:, 2] += before - after
    return out


def _take(skeleton, name, style, fps, seconds, rng):
    """One segmented take of an action: crop, tempo drift, style; poses before tracker noise."""
    action = procedural.ACTIONS.get(name) or procedural.DYNAMIC_ACTIONS[name]
    speed = style.tempo * rng.uniform(0.9, 1.1)
    amplitude = style.amplitude * rng.uniform(0.9, 1.1)
    if name in procedural.TRANSITIONS:  # 0.1–0.4 s still before, 0.1–0.5 s after
        offset = round(rng.uniform(0.0, 0.3) * fps)
        n = round((procedural.TRANSITION_LEAD + procedural.TRANSITION_SECONDS / speed
                   + rng.uniform(0.1, 0.5)) * fps) - offset
    else:  # any start phase, any length in ``seconds``
        offset = int(rng.integers(0, int(fps)))
        n = round(rng.uniform(*seconds) * fps)
    motion = action(skeleton, frames=n + offset, fps=fps, speed=speed, amplitude=amplitude,
                    bone_lengths=style.bone_lengths, rng=rng)[offset:]
    if name in ONE_HANDED and rng.random() < LEFT_HANDED_TAKES:
        motion = skeleton.mirror_poses(motion)
    clock = _tempo_drift(n, fps, rng)
    motion = np.column_stack([np.interp(clock, np.arange(n), column) for column in motion.T])
    return _styled(motion, *style.manners[name], skeleton, style.bone_lengths)


def procedural_action_set(skeleton, actions=BENCHMARK_ACTIONS, subjects=5, takes=2, seconds=(1.5, 2.5), fps=30.0,
                          noise=TrackerNoise(), seed=0):
    """A synthetic labelled set of segmented actions on the body model, as a tracker would deliver them.

    The variation real sets have, each drawn with ``np.random.default_rng(seed)``:

    * subjects (:class:`SubjectStyle`): size and body proportions, habitual tempo and
      amplitude, posture offsets and how much each joint moves — a left-out subject is new in
      all of these;
    * takes: tempo and amplitude ×0.9–1.1 around the subject's, a tempo drifting ±15 % within
      the take (:func:`_tempo_drift`), any heading; periodic actions start at any phase and last
      ``seconds``, one-shot transitions (sit down, pick up, …) keep 0.1–0.4 s of stillness
      before and 0.1–0.5 s after (an annotator's margins); :data:`ONE_HANDED` actions are done
      with the left hand in :data:`LEFT_HANDED_TAKES` of the takes;
    * the default classes (:data:`BENCHMARK_ACTIONS`) pair actions that differ mainly in their
      dynamics, as UTD-MHAD and KTH do — sit down / stand up, pick up / put down, swipe left /
      right, draw a circle clockwise / counter-clockwise (same postures, other order and velocity
      profile), walk forwards / backwards and arm circles either way (time-reversed motions),
      jog / run — beside the other actions of :data:`addon.body.procedural.ACTIONS` (``sit``, a
      sit-down-and-stand-up, is left out: it contains two of them);
    * tracker noise (:class:`TrackerNoise`): white and drifting angle errors, multi-frame slips.

    Returns ``(poses list, labels, subject of each take, bone lengths of each take)``.
    """
    unknown = [a for a in actions if a not in procedural.ACTIONS and a not in procedural.DYNAMIC_ACTIONS]
    if unknown:
        raise InputError(f"unknown actions {unknown}", source="procedural_action_set")
    rng = np.random.default_rng(seed)
    poses, labels, groups, lengths = [], [], [], []
    for subject in range(subjects):
        style = SubjectStyle.draw(skeleton, actions, rng)
        for name in actions:
            for _ in range(takes):
                motion = _take(skeleton, name, style, fps, seconds, rng)
                heading = rng.uniform(-np.pi, np.pi)
                c, s = np.cos(heading), np.sin(heading)
                motion[:, :2] = motion[:, :2] @ np.array([[c, s], [-s, c]])
                motion[:, 5] += heading  # every action's root rotation is a pure heading
                poses.append(noise.apply(motion, fps, rng))
                labels.append(name)
                groups.append(subject)
                lengths.append(style.bone_lengths)
    return poses, np.array(labels), np.array(groups), lengths
