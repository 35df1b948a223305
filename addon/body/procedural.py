"""A procedural motion library on the body model (no capture data needed), and action sequences.

Ten actions, each ``f(skeleton, frames, fps, speed, amplitude, bone_lengths, rng) → T×D poses``
(registered in :data:`ACTIONS`): walk, run, jump, wave, punch, kick, crouch, sit, arm_circles,
clap.  ``speed`` scales the action's natural tempo (and, for walk and run, the forward speed of
1.2 and 3.0 m/s); ``amplitude`` scales its joint excursions; ``bone_lengths`` is the subject's
anthropometry (:func:`scaled_lengths` for a taller or shorter subject); ``rng``, when given,
varies tempo and amplitude by a few per cent.  Every action stands at the origin facing −Y with
the root rotation a pure heading (rotation vector ``(0, 0, h)``), poses are clamped into the
skeleton's limits, and the pelvis height keeps the lowest ankle or toe 4 cm above the floor (the
joints sit inside the foot) — except in the flight phase of a jump.

:func:`sequence` concatenates actions into one motion with per-frame action labels, cross-fading
the joint angles at every change and steering walks and runs back towards the origin so the
subject stays inside a camera ring.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputError

FOOT_CLEARANCE = 0.04  # metres between the floor and the lowest foot joint
FEET = ("lankle", "ltoe", "rankle", "rtoe")


def scaled_lengths(skeleton, scale):
    """Bone lengths (J,) of a subject ``scale`` times the default size (1.0 = 1.75 m)."""
    if not scale > 0:
        raise InputError(f"subject scale must be positive, got {scale}", source="procedural")
    return skeleton.default_lengths * float(scale)


def _check(frames, fps, speed, amplitude, source):
    if frames < 1 or fps <= 0 or speed <= 0 or amplitude < 0:
        raise InputError(f"need frames ≥ 1, fps > 0, speed > 0 and amplitude ≥ 0; got frames={frames}, "
                         f"fps={fps}, speed={speed}, amplitude={amplitude}", source=source)


def _jitter(rng, speed, amplitude):
    """Tempo and amplitude varied by ±5 % with ``rng`` (unchanged without one)."""
    if rng is None:
        return speed, amplitude
    return speed * rng.uniform(0.95, 1.05), amplitude * rng.uniform(0.95, 1.05)


def _set_joint(skeleton, poses, joint, rotation):
    """Write world-axis rotations (a scipy Rotation of T) into a joint's DOFs (product order)."""
    axes = skeleton.specs[skeleton.joint_index[joint]].dofs
    poses[:, skeleton.joint_dofs(joint)] = rotation.as_euler(axes.upper())


def _arm(skeleton, poses, side, swing_z, raise_y, twist_x, elbow):
    """Pose one arm from left-side angles (rad, arrays of T): the right side mirrors y and z.

    The upper arm first twists about its long axis (x), then rises (−y) or drops (+y) out of the
    T-pose, then swings forward (−z) or back; ``elbow`` ≤ 0 flexes the forearm.
    """
    sign = 1.0 if side == "l" else -1.0
    n = len(poses)
    rotation = (Rotation.from_euler("z", sign * np.broadcast_to(swing_z, n)[:, None])
                * Rotation.from_euler("y", sign * np.broadcast_to(raise_y, n)[:, None])
                * Rotation.from_euler("x", np.broadcast_to(twist_x, n)[:, None]))
    _set_joint(skeleton, poses, f"{side}shoulder", rotation)
    poses[:, skeleton.dof_index(f"{side}elbow_rz")] = sign * np.broadcast_to(elbow, len(poses))


def _hanging_arms(skeleton, poses, swing=0.0):
    for side, s in (("l", 1.0), ("r", -1.0)):
        _arm(skeleton, poses, side, 0.0, np.radians(80), s * swing, np.radians(-15))


def _stand(skeleton, poses, bone_lengths, lift=0.0):
    """Clamp into the limits and put the lowest foot joint on the floor (plus ``lift``, T)."""
    poses = skeleton.clip_to_limits(poses)
    feet = [skeleton.joint_index[n] for n in FEET]
    poses[:, 2] = 0.0
    poses[:, 2] = -skeleton.joint_positions(poses, bone_lengths)[:, feet, 2].min(axis=1) + FOOT_CLEARANCE + lift
    return poses


def _phase(frames, fps, cycles_per_second):
    return 2 * np.pi * cycles_per_second * np.arange(frames) / fps


def _pulse(phase, width=0.5):
    """A smooth 0 → 1 → 0 bump once per cycle, ``width`` the fraction of the cycle it lasts."""
    u = np.mod(phase / (2 * np.pi), 1.0) / width
    return np.where(u < 1.0, np.sin(np.pi * np.clip(u, 0, 1)) ** 2, 0.0)


def walk(skeleton, frames=120, fps=30.0, speed=1.2, amplitude=1.0, heading=0.0, bone_lengths=None, rng=None):
    """A straight walk (T×D poses) at ``speed`` m/s along the facing direction (−Y turned by ``heading``).

    One gait cycle spans two steps at a cadence of ``speed``/stride; hips swing ±25°·amplitude,
    knees flex on the swing phase, arms hang and swing against the legs.
    """
    return _gait(skeleton, frames, fps, speed, amplitude, heading, bone_lengths, rng, run=False)


def run(skeleton, frames=90, fps=30.0, speed=3.0, amplitude=1.0, heading=0.0, bone_lengths=None, rng=None):
    """A straight run at ``speed`` m/s: longer strides, higher knees, bent swinging arms, a bounce."""
    return _gait(skeleton, frames, fps, speed, amplitude, heading, bone_lengths, rng, run=True)


def _gait(skeleton, frames, fps, speed, amplitude, heading, bone_lengths, rng, run):
    if frames < 1 or fps <= 0 or speed < 0 or amplitude < 0:
        raise InputError("frames must be ≥ 1, fps > 0, speed ≥ 0 and amplitude ≥ 0", source="run" if run else "walk")
    speed, amplitude = _jitter(rng, speed, amplitude)
    idx = skeleton.dof_index
    rest = skeleton.rest_positions(bone_lengths)
    leg = rest[skeleton.joint_index["lhip"], 2] - rest[:, 2].min()  # hip height when standing
    stride = max((0.9 if run else 0.5) * leg * amplitude + 0.35, 0.4)  # metres per step
    t = np.arange(frames) / fps
    phase = 2 * np.pi * (speed / (2 * stride)) * t if speed > 0 else 2 * np.pi * 0.8 * t
    poses = np.zeros((frames, skeleton.n_dofs))
    a = np.radians(40 if run else 25) * amplitude
    knee = np.radians(95 if run else 55) * amplitude
    for side, shift in (("l", 0.0), ("r", np.pi)):
        p = phase + shift
        poses[:, idx(f"{side}hip_rx")] = -a * np.sin(p)
        poses[:, idx(f"{side}knee_rx")] = np.radians(8) + knee * np.maximum(0, np.sin(p - 1.2))
        poses[:, idx(f"{side}ankle_rx")] = np.radians(10) * np.sin(p + 0.5)
        # the arm swings about the world x axis, forward with the opposite leg
        s = 1.0 if side == "l" else -1.0
        shoulder = Rotation.from_euler("x", (0.6 * a * np.sin(p))[:, None]) * Rotation.from_euler("y", s * np.radians(80))
        _set_joint(skeleton, poses, f"{side}shoulder", shoulder)
        poses[:, idx(f"{side}elbow_rz")] = -s * np.radians(85 if run else 15)
    poses[:, idx("spine_rz")] = np.radians(4) * amplitude * np.sin(phase)
    if run:
        poses[:, idx("spine_rx")] = np.radians(10)
    direction = np.array([np.sin(heading), -np.cos(heading)])
    poses[:, 0], poses[:, 1] = direction[0] * speed * t, direction[1] * speed * t
    poses[:, 5] = heading
    bounce = 0.04 * amplitude * np.abs(np.sin(phase)) if run else 0.0
    return _stand(skeleton, poses, bone_lengths, bounce)


def _walk_action(skeleton, frames=120, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    return walk(skeleton, frames, fps, 1.2 * speed, amplitude, 0.0, bone_lengths, rng)


def _run_action(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    return run(skeleton, frames, fps, 3.0 * speed, amplitude, 0.0, bone_lengths, rng)


def jump(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Vertical jumps in place, one per 1.2 s: crouch with arms back, take off, fly 0.3 m·amplitude, land."""
    _check(frames, fps, speed, amplitude, "jump")
    speed, amplitude = _jitter(rng, speed, amplitude)
    period = 1.2 / speed
    u = np.mod(np.arange(frames) / fps, period) / period  # 0..1 through one jump
    crouch = np.where(u < 0.45, np.sin(np.pi * u / 0.45) ** 2, 0.0) + np.where(u > 0.8, np.sin(np.pi * (u - 0.8) / 0.2) ** 2, 0.0)
    flight = np.where((u >= 0.45) & (u < 0.8), np.sin(np.pi * (u - 0.45) / 0.35), 0.0)
    poses = np.zeros((frames, skeleton.n_dofs))
    idx = skeleton.dof_index
    bend = amplitude * crouch
    for side in "lr":
        poses[:, idx(f"{side}hip_rx")] = -np.radians(60) * bend
        poses[:, idx(f"{side}knee_rx")] = np.radians(90) * bend
        poses[:, idx(f"{side}ankle_rx")] = np.radians(30) * bend - np.radians(25) * flight
        _arm(skeleton, poses, side, np.radians(40) * bend - np.radians(60) * flight,
             np.radians(80) - np.radians(60) * flight, 0.0, np.radians(-15))
    poses[:, idx("spine_rx")] = np.radians(35) * bend
    return _stand(skeleton, poses, bone_lengths, 0.3 * amplitude * flight)


def wave(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """The right hand waves above the shoulder (forearm up, swinging ±30°·amplitude at 1.5 Hz)."""
    _check(frames, fps, speed, amplitude, "wave")
    speed, amplitude = _jitter(rng, speed, amplitude)
    poses = np.zeros((frames, skeleton.n_dofs))
    _hanging_arms(skeleton, poses)
    p = _phase(frames, fps, 1.5 * speed)
    rise = np.clip(np.arange(frames) / (0.4 * fps), 0, 1)  # the arm comes up in 0.4 s
    rise = rise * rise * (3 - 2 * rise)
    _arm(skeleton, poses, "r", 0.0, np.radians(80) - np.radians(100) * rise, -np.radians(90) * rise,
         -np.radians(15) - rise * (np.radians(75) + np.radians(30) * amplitude * np.sin(p)))
    return _stand(skeleton, poses, bone_lengths)


def punch(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Alternating straight punches from a guard, one per 0.6 s, with a twist of the trunk."""
    _check(frames, fps, speed, amplitude, "punch")
    speed, amplitude = _jitter(rng, speed, amplitude)
    p = _phase(frames, fps, speed / 1.2)
    poses = np.zeros((frames, skeleton.n_dofs))
    for side, shift in (("l", 0.0), ("r", np.pi)):
        reach = amplitude * _pulse(p + shift, 0.5)
        _arm(skeleton, poses, side, -np.radians(70) - np.radians(20) * reach, np.radians(50) * (1 - reach),
             0.0, -np.radians(130) * (1 - reach))
    poses[:, skeleton.dof_index("spine_rz")] = np.radians(15) * amplitude * (_pulse(p, 0.5) - _pulse(p + np.pi, 0.5))
    for side in "lr":
        poses[:, skeleton.dof_index(f"{side}knee_rx")] = np.radians(15)
        poses[:, skeleton.dof_index(f"{side}hip_rx")] = -np.radians(10)
    return _stand(skeleton, poses, bone_lengths)


def kick(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Alternating front kicks, one per second: the knee comes up, the shin snaps out, the leg returns."""
    _check(frames, fps, speed, amplitude, "kick")
    speed, amplitude = _jitter(rng, speed, amplitude)
    p = _phase(frames, fps, speed / 2.0)
    poses = np.zeros((frames, skeleton.n_dofs))
    _hanging_arms(skeleton, poses)
    idx = skeleton.dof_index
    for side, shift in (("l", 0.0), ("r", np.pi)):
        lift = amplitude * _pulse(p + shift, 0.5)
        u = np.mod((p + shift) / (2 * np.pi), 1.0) / 0.5
        snap = np.where(u < 1.0, np.sin(np.pi * np.clip(u, 0, 1)) ** 4, 0.0)  # the shin straightens at the peak
        poses[:, idx(f"{side}hip_rx")] = -np.radians(75) * lift
        poses[:, idx(f"{side}knee_rx")] = np.radians(90) * lift * (1 - snap) + np.radians(5)
    poses[:, idx("spine_rx")] = -np.radians(10) * amplitude * (_pulse(p, 0.5) + _pulse(p + np.pi, 0.5))
    return _stand(skeleton, poses, bone_lengths)


def crouch(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Squats, one per 2 s: hips and knees flex (90°·amplitude), heels stay down, arms reach forward."""
    _check(frames, fps, speed, amplitude, "crouch")
    speed, amplitude = _jitter(rng, speed, amplitude)
    depth = amplitude * 0.5 * (1 - np.cos(_phase(frames, fps, speed / 2.0)))
    poses = np.zeros((frames, skeleton.n_dofs))
    idx = skeleton.dof_index
    hip, knee = -np.radians(85) * depth, np.radians(100) * depth
    for side in "lr":
        poses[:, idx(f"{side}hip_rx")] = hip
        poses[:, idx(f"{side}knee_rx")] = knee
        poses[:, idx(f"{side}ankle_rx")] = -(hip + knee)  # the foot stays flat
        _arm(skeleton, poses, side, -np.radians(80) * depth, np.radians(80) * (1 - depth), 0.0, np.radians(-10))
    poses[:, idx("spine_rx")] = np.radians(30) * depth
    return _stand(skeleton, poses, bone_lengths)


def sit(skeleton, frames=120, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Sit down on an (invisible) chair over 1.5 s, stay, and stand up again at the end."""
    _check(frames, fps, speed, amplitude, "sit")
    speed, amplitude = _jitter(rng, speed, amplitude)
    t = np.arange(frames) / fps
    ramp = 1.5 / speed
    down = np.clip(t / ramp, 0, 1) * np.clip((t[-1] - t) / ramp, 0, 1) if frames > 1 else np.zeros(1)
    down = amplitude * down * down * (3 - 2 * down)
    poses = np.zeros((frames, skeleton.n_dofs))
    idx = skeleton.dof_index
    lean = np.sin(np.pi * np.clip(down, 0, 1))  # the trunk leans forward while the weight moves
    for side in "lr":
        poses[:, idx(f"{side}hip_rx")] = -np.radians(90) * down
        poses[:, idx(f"{side}knee_rx")] = np.radians(90) * down
        _arm(skeleton, poses, side, -np.radians(30) * down, np.radians(80), 0.0, -np.radians(15) - np.radians(60) * down)
    poses[:, idx("spine_rx")] = np.radians(35) * lean
    return _stand(skeleton, poses, bone_lengths)


def arm_circles(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Both arms held out sideways draw circles of ±25°·amplitude, one per second."""
    _check(frames, fps, speed, amplitude, "arm_circles")
    speed, amplitude = _jitter(rng, speed, amplitude)
    p = _phase(frames, fps, speed)
    poses = np.zeros((frames, skeleton.n_dofs))
    r = np.radians(25) * amplitude
    for side in "lr":
        _arm(skeleton, poses, side, r * np.sin(p), r * np.cos(p) - np.radians(5), 0.0, 0.0)
    return _stand(skeleton, poses, bone_lengths)


def clap(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Hands clap in front of the chest twice a second: the arms open sideways and close."""
    _check(frames, fps, speed, amplitude, "clap")
    speed, amplitude = _jitter(rng, speed, amplitude)
    open_ = amplitude * 0.5 * (1 - np.cos(_phase(frames, fps, 2.0 * speed)))
    poses = np.zeros((frames, skeleton.n_dofs))
    for side in "lr":
        _arm(skeleton, poses, side, -np.radians(80) + np.radians(45) * open_, np.radians(25), 0.0,
             -np.radians(20) - np.radians(15) * (1 - open_))
    return _stand(skeleton, poses, bone_lengths)


ACTIONS = {
    "walk": _walk_action,
    "run": _run_action,
    "jump": jump,
    "wave": wave,
    "punch": punch,
    "kick": kick,
    "crouch": crouch,
    "sit": sit,
    "arm_circles": arm_circles,
    "clap": clap,
}
LOCOMOTION = ("walk", "run")


def _turned(poses, heading, origin):
    """Poses rotated about the vertical by ``heading`` and moved to start at ``origin`` (x, y)."""
    c, s = np.cos(heading), np.sin(heading)
    out = poses.copy()
    xy = poses[:, :2] - poses[0, :2]
    out[:, 0] = origin[0] + c * xy[:, 0] - s * xy[:, 1]
    out[:, 1] = origin[1] + s * xy[:, 0] + c * xy[:, 1]
    out[:, 5] = poses[:, 5] + heading
    return out


def sequence(skeleton, segments, fps=30.0, rng=None, speed=1.0, amplitude=1.0, bone_lengths=None,
             blend_seconds=0.3):
    """Concatenate actions ``[(name, frames), ...]`` into one motion; returns ``(poses T×D, labels T)``.

    Each action continues from where the last one ended (position and heading); walks and runs
    head towards the origin when the subject is more than 0.3 m from it.  The joint angles and
    heading of the first ``blend_seconds`` of each action are cross-faded (smoothstep) from the
    previous action's last pose, and the feet put back on the floor there; those frames carry the
    new action's label.  The whole path is finally centred on the origin (the middle of its x and
    y ranges).  ``labels`` holds the action names (str array).
    """
    if not segments:
        raise InputError("a sequence needs at least one (action, frames) segment", source="sequence")
    pieces, labels = [], []
    position, heading = np.zeros(2), 0.0
    for name, frames in segments:
        if name not in ACTIONS:
            raise InputError(f"unknown action {name!r}; known: {', '.join(ACTIONS)}", source="sequence")
        poses = ACTIONS[name](skeleton, frames=int(frames), fps=fps, speed=speed, amplitude=amplitude,
                              bone_lengths=bone_lengths, rng=rng)
        if name in LOCOMOTION and np.linalg.norm(position) > 0.3:
            towards = np.arctan2(-position[0], position[1])  # facing (sin h, −cos h) = −position
            heading += float(np.angle(np.exp(1j * (towards - heading))))  # the shorter turn
        poses = _turned(poses, heading, position)
        if pieces:
            previous = pieces[-1][-1]
            n = min(len(poses), max(1, round(blend_seconds * fps)))
            w = (np.arange(1, n + 1) / (n + 1))[:, None]
            w = w * w * (3 - 2 * w)
            blended = poses[:n].copy()
            blended[:, 5:] = w * poses[:n, 5:] + (1 - w) * previous[5:]
            flight = np.maximum(poses[:n, 2] - _stand(skeleton, poses[:n], bone_lengths)[:, 2], 0.0)
            poses[:n] = _stand(skeleton, blended, bone_lengths, flight)
        pieces.append(poses)
        labels += [name] * len(poses)
        position, heading = poses[-1, :2].copy(), float(poses[-1, 5])
    poses = np.concatenate(pieces)
    poses[:, :2] -= 0.5 * (poses[:, :2].min(axis=0) + poses[:, :2].max(axis=0))  # centred on the origin
    return poses, np.array(labels)
