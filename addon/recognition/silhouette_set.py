"""A Weizmann-like silhouette action set rendered from the procedural body (thesis §4.6.2 on synthetic data).

Twelve classes seen by one fixed camera, each sequence reduced to silhouette features
(:func:`~addon.recognition.features.silhouette_features`: the 11 of §4.6.2 and, by default, the
extremity measures and the reach points beyond them):

* the Weizmann near pairs — ``wave1`` / ``wave2`` (one hand, both hands), ``jump`` (forwards
  on two legs, leaning and tucking) / ``pjump`` (in place), ``skip`` (a step-hop gait) / ``run``
  — beside ``walk`` and ``jack`` (jumping jacks);
* reversed pairs — ``arm_circles`` / ``arm_circles_backward`` (the exact time reversal) and
  ``circle_cw`` / ``circle_ccw`` (one circle drawn with the right hand either way): the same
  postures in the other order, so only the dynamics' orientation tells them apart.

Every subject (:class:`~addon.recognition.datasets.SubjectStyle`) has its own size and
proportions, tempo, amplitude and, per action, posture offsets and joint gains; every take its
own tempo drift, start phase, length and a heading ±15° about the camera's oblique view (45°
off the front on the subject's right, so the frontal and the sagittal motions both show and the
right hand's gestures are not hidden behind the body).  Masks are rendered at
180×144 (Weizmann's size; the subject about 85 pixels tall) and their boundary is eroded or
dilated by a pixel in a third of the frames each (a background subtractor's ragged edge).

Nothing is tuned to a method: the classes and ingredients were fixed before any method was
compared, except the camera's side, moved from the subject's left (where the drawn circle is
hidden behind the body) to the right after a first look at the development set
(docs/recognition.md).  :func:`silhouette_action_set` renders a set; the benchmark caches it.
"""

import numpy as np

from ..body import procedural
from ..body.errors import InputError
from .datasets import SubjectStyle, _styled, _tempo_drift
from .features import silhouette_features

FPS = 25.0
WIDTH, HEIGHT = 180, 144
VIEW_AZIMUTH = np.radians(-45.0)  # the camera: 45° off the front, on the right-hand side
HEADING_JITTER = np.radians(15.0)
EDGE_NOISE = 1 / 3  # share of frames eroded, and of frames dilated, by one pixel


def _arm(skeleton, poses, side, swing, lift, twist, elbow):
    procedural._arm(skeleton, poses, side, swing, lift, twist, elbow)


def _pelvis_on_floor(skeleton, poses, bone_lengths, lift=0.0):
    return procedural._stand(skeleton, poses, bone_lengths, lift)


def wave2(skeleton, frames=90, fps=FPS, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Both hands wave above the shoulders: :func:`procedural.wave` on the right, its mirror on the left."""
    right = procedural.wave(skeleton, frames, fps, speed, amplitude, bone_lengths, rng)
    left = skeleton.mirror_poses(right)
    dofs = list(skeleton.joint_dofs("lshoulder")) + [skeleton.dof_index("lelbow_rz")]
    right[:, dofs] = left[:, dofs]
    return _pelvis_on_floor(skeleton, right, bone_lengths)


def jack(skeleton, frames=90, fps=FPS, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Jumping jacks, one per 0.8 s: arms from hanging to overhead in the frontal plane while the
    legs spread 15°·amplitude each, a 4 cm hop at every change."""
    speed, amplitude = procedural._jitter(rng, speed, amplitude)
    p = 2 * np.pi * (speed / 0.8) * np.arange(frames) / fps
    spread = 0.5 * (1 - np.cos(p))  # 0 closed … 1 open
    poses = np.zeros((frames, skeleton.n_dofs))
    for side, s in (("l", -1.0), ("r", 1.0)):
        _arm(skeleton, poses, side, 0.0, np.radians(80) - np.radians(150) * amplitude * spread, 0.0, np.radians(-10))
        poses[:, skeleton.dof_index(f"{side}hip_ry")] = s * np.radians(15) * amplitude * spread
    return _pelvis_on_floor(skeleton, poses, bone_lengths, 0.04 * np.abs(np.sin(p)))


def jump_forward(skeleton, frames=90, fps=FPS, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Jumps forwards on two legs, one per second: :func:`procedural.jump` with the trunk leaning
    20° more, the arms swinging forward and the legs tucked (hips 40°, knees 50°) in the flight."""
    poses = procedural.jump(skeleton, frames, fps, 1.2 * speed, amplitude, bone_lengths, rng)
    still = _pelvis_on_floor(skeleton, poses.copy(), bone_lengths)
    flight = np.clip((poses[:, 2] - still[:, 2]) / max(0.3 * amplitude, 1e-6), 0, 1)
    idx = skeleton.dof_index
    poses[:, idx("spine_rx")] += np.radians(20)
    for side in "lr":
        poses[:, idx(f"{side}hip_rx")] -= np.radians(40) * flight
        poses[:, idx(f"{side}knee_rx")] += np.radians(50) * flight
        sign = 1.0 if side == "l" else -1.0
        poses[:, idx(f"{side}shoulder_rz")] -= sign * np.radians(70) * flight
    return _pelvis_on_floor(skeleton, poses, bone_lengths, 0.3 * amplitude * flight)


def skip(skeleton, frames=90, fps=FPS, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Skipping: a step and a hop on each leg, the swing knee lifted high (80°), straight arms
    swinging wide (±45°), the pelvis bouncing 8 cm twice per step — a cycle of 0.9 s."""
    speed, amplitude = procedural._jitter(rng, speed, amplitude)
    p = 2 * np.pi * (speed / 0.9) * np.arange(frames) / fps
    poses = np.zeros((frames, skeleton.n_dofs))
    idx = skeleton.dof_index
    for side, shift in (("l", 0.0), ("r", np.pi)):
        q = p + shift
        poses[:, idx(f"{side}hip_rx")] = -np.radians(35) * amplitude * (np.sin(q) + 0.35 * np.sin(2 * q))
        poses[:, idx(f"{side}knee_rx")] = np.radians(10) + np.radians(80) * amplitude * np.maximum(0, np.sin(q)) ** 2
        poses[:, idx(f"{side}ankle_rx")] = np.radians(15) * np.sin(q + 0.5)
        s = 1.0 if side == "l" else -1.0
        _arm(skeleton, poses, side, -s * np.radians(45) * amplitude * np.sin(q + np.pi), np.radians(75), 0.0,
             np.radians(-25))
    poses[:, idx("spine_rx")] = np.radians(5)
    return _pelvis_on_floor(skeleton, poses, bone_lengths, 0.08 * amplitude * np.abs(np.sin(2 * p)))


ACTIONS = {
    "walk": lambda sk, frames, fps, speed, amplitude, bone_lengths, rng: procedural.walk(
        sk, frames, fps, 1.2 * speed, amplitude, 0.0, bone_lengths, rng),
    "run": lambda sk, frames, fps, speed, amplitude, bone_lengths, rng: procedural.run(
        sk, frames, fps, 3.0 * speed, amplitude, 0.0, bone_lengths, rng),
    "skip": skip,
    "jump": jump_forward,
    "pjump": procedural.jump,
    "jack": jack,
    "wave1": procedural.wave,
    "wave2": wave2,
    "arm_circles": procedural.arm_circles,
    "arm_circles_backward": procedural.arm_circles_backward,
    "circle_cw": procedural.draw_circle_clockwise,
    "circle_ccw": procedural.draw_circle_counterclockwise,
}
CLASSES = tuple(ACTIONS)
NEAR_PAIRS = (("wave1", "wave2"), ("jump", "pjump"), ("skip", "run"))
REVERSED_PAIRS = (("arm_circles", "arm_circles_backward"), ("circle_cw", "circle_ccw"))
ONE_SHOT = ("circle_cw", "circle_ccw")


def _take(skeleton, name, style, fps, seconds, rng):
    """One take's poses: subject tempo and amplitude ×0.9–1.1, any start phase and length in
    ``seconds`` (one-shot circles: the whole gesture with 0.1–0.5 s margins), tempo drift, style."""
    speed = style.tempo * rng.uniform(0.9, 1.1)
    amplitude = style.amplitude * rng.uniform(0.9, 1.1)
    if name in ONE_SHOT:
        offset = round(rng.uniform(0.0, 0.3) * fps)
        n = round((procedural.TRANSITION_LEAD + procedural.TRANSITION_SECONDS / speed + rng.uniform(0.1, 0.5)) * fps)
        n -= offset
    else:
        offset = int(rng.integers(0, int(fps)))
        n = round(rng.uniform(*seconds) * fps)
    motion = ACTIONS[name](skeleton, frames=n + offset, fps=fps, speed=speed, amplitude=amplitude,
                           bone_lengths=style.bone_lengths, rng=rng)[offset:]
    clock = _tempo_drift(n, fps, rng)
    motion = np.column_stack([np.interp(clock, np.arange(n), column) for column in motion.T])
    return _styled(motion, *style.manners[name], skeleton, style.bone_lengths)


def _camera():
    from ..body.cameras import Camera, CameraRig

    distance = 7.0
    position = (distance * np.sin(VIEW_AZIMUTH), -distance * np.cos(VIEW_AZIMUTH), 1.0)
    return CameraRig([Camera.look_at("weizmann", position, (0.0, 0.0, 0.95), width=WIDTH, height=HEIGHT,
                                     fov_deg=30.0)])


def _ragged(masks, rng):
    """Erode or dilate a third of the frames each by one pixel (3×3 cross)."""
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    out = masks.astype(np.uint8)
    draw = rng.random(len(out))
    for t in range(len(out)):
        if draw[t] < EDGE_NOISE:
            eroded = cv2.erode(out[t], kernel)
            out[t] = eroded if eroded.any() else out[t]
        elif draw[t] < 2 * EDGE_NOISE:
            out[t] = cv2.dilate(out[t], kernel)
    return out.astype(bool)


def silhouette_action_set(subjects=9, takes=2, classes=CLASSES, seconds=(1.4, 3.0), seed=0, renderer=None,
                          return_masks=False, feature_set=None):
    """Render the set: ``(features list of T×Ξ, labels, subject of each take[, masks list])``.

    ``feature_set``: the silhouette features (:data:`~addon.recognition.features.SILHOUETTE_FEATURE_SETS`;
    default :data:`~addon.recognition.features.DEFAULT_SILHOUETTE_FEATURES`).
    ``renderer``: a render backend (default :class:`~addon.tracking.render.FastRenderer`);
    everything random is drawn from ``np.random.default_rng(seed)``.
    """
    from ..body.body_mesh import default_body_mesh
    from ..body.skeleton import default_skeleton

    unknown = [c for c in classes if c not in ACTIONS]
    if unknown:
        raise InputError(f"unknown classes {unknown}; known: {', '.join(ACTIONS)}", source="silhouette_action_set")
    if renderer is None:
        from ..tracking.render import FastRenderer

        renderer = FastRenderer()
    skeleton = default_skeleton()
    rig = _camera()
    rng = np.random.default_rng(seed)
    features, labels, groups, all_masks = [], [], [], []
    for subject in range(subjects):
        style = SubjectStyle.draw(skeleton, classes, rng)
        mesh = default_body_mesh(skeleton, style.bone_lengths)
        for name in classes:
            for _ in range(takes):
                motion = _take(skeleton, name, style, FPS, seconds, rng)
                motion[:, :2] = 0.0  # the camera follows the subject (the features are centroid-aligned)
                motion[:, 5] += rng.uniform(-HEADING_JITTER, HEADING_JITTER)
                masks = renderer.render(motion, style.bone_lengths, mesh, skeleton, rig, depth=False).silhouettes[:, 0]
                masks = _ragged(masks, rng)
                features.append(silhouette_features(masks, feature_set).values)
                labels.append(name)
                groups.append(subject)
                if return_masks:
                    all_masks.append(masks)
    out = (features, np.array(labels), np.array(groups))
    return (*out, all_masks) if return_masks else out
