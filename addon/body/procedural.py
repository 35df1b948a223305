"""Built-in procedural motions on the body model (no capture data needed).

A walk cycle, parameterised by speed, stride (amplitude) and cadence; the pelvis height keeps
the lowest ankle or toe 4 cm above the floor (the joints sit inside the foot).  Poses respect the skeleton's limits.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputError


def walk(skeleton, frames=120, fps=30.0, speed=1.2, amplitude=1.0, heading=0.0, bone_lengths=None):
    """A straight walk (T×D poses) along the subject's facing direction (−Y turned by ``heading``).

    One gait cycle spans two steps at a cadence of ``speed``/stride; hips swing ±25°·amplitude,
    knees flex on the swing phase, arms hang and swing against the legs.
    """
    if frames < 1 or fps <= 0 or speed < 0:
        raise InputError("frames must be ≥ 1, fps > 0 and speed ≥ 0", source="walk")
    idx = skeleton.dof_index
    rest = skeleton.rest_positions(bone_lengths)
    leg = rest[skeleton.joint_index["lhip"], 2] - rest[:, 2].min()  # hip height when standing
    stride = max(0.5 * leg * amplitude + 0.35, 0.4)  # metres per step
    t = np.arange(frames) / fps
    phase = 2 * np.pi * (speed / (2 * stride)) * t if speed > 0 else 2 * np.pi * 0.8 * t
    poses = np.zeros((frames, skeleton.n_dofs))
    a = np.radians(25) * amplitude
    for side, shift in (("l", 0.0), ("r", np.pi)):
        p = phase + shift
        poses[:, idx(f"{side}hip_rx")] = -a * np.sin(p)
        poses[:, idx(f"{side}knee_rx")] = np.radians(8) + np.radians(55) * amplitude * np.maximum(0, np.sin(p - 1.2))
        poses[:, idx(f"{side}ankle_rx")] = np.radians(10) * np.sin(p + 0.5)
        # the hanging arm swings about the world x axis, forward with the opposite leg
        sign = 1.0 if side == "l" else -1.0
        shoulder = Rotation.from_euler("x", (0.6 * a * np.sin(p))[:, None]) * Rotation.from_euler("y", sign * np.radians(80))
        dofs = [idx(f"{side}shoulder_r{axis}") for axis in skeleton.specs[skeleton.joint_index[f"{side}shoulder"]].dofs]
        poses[:, dofs] = shoulder.as_euler(skeleton.specs[skeleton.joint_index[f"{side}shoulder"]].dofs.upper())
        poses[:, idx(f"{side}elbow_rz")] = -sign * np.radians(15)
    poses[:, idx("spine_rz")] = np.radians(4) * amplitude * np.sin(phase)
    direction = np.array([np.sin(heading), -np.cos(heading)])
    distance = speed * t
    poses[:, 0] = direction[0] * distance
    poses[:, 1] = direction[1] * distance
    poses[:, 5] = heading
    poses = skeleton.clip_to_limits(poses)
    # the lowest foot point touches the floor on every frame
    feet = [skeleton.joint_index[n] for n in ("lankle", "ltoe", "rankle", "rtoe")]
    poses[:, 2] = -skeleton.joint_positions(poses, bone_lengths)[:, feet, 2].min(axis=1) + 0.04
    return poses
