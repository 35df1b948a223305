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


# ---------------------------------------------------------------------------------------------
# Actions that differ from a partner mainly in their dynamics (recognition benchmarks, §4.6).
# Real action sets hold such pairs — sit down / stand up, pick up / put down, walking forwards /
# backwards — where the postures overlap and only their order and velocity profile differ.
# Same signature as :data:`ACTIONS`; kept apart from it so that the ten actions above, and
# everything built on them, are unchanged.

TRANSITION_LEAD = 0.4  # seconds of stillness before a one-shot transition starts
TRANSITION_SECONDS = 1.6  # its duration at speed 1


def _minimum_jerk(u):
    """The minimum-jerk 0 → 1 profile 10u³ − 15u⁴ + 6u⁵ of u clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u * u)


def _stage(u, start, end):
    """Minimum-jerk progress of a movement phase running from ``start`` to ``end`` (fractions of u)."""
    return _minimum_jerk((u - start) / (end - start))


def _transition_progress(frames, fps, speed):
    """u ∈ [0, 1] through a one-shot transition: still for TRANSITION_LEAD s, then TRANSITION_SECONDS/speed."""
    t = np.arange(frames) / fps
    return np.clip((t - TRANSITION_LEAD) / (TRANSITION_SECONDS / speed), 0.0, 1.0)


def _seat(skeleton, poses, depth, lean, hands):
    """Chair-sitting posture blend: ``depth`` 0 standing … 1 seated, trunk ``lean`` (rad), ``hands`` on thighs 0…1."""
    idx = skeleton.dof_index
    for side in "lr":
        poses[:, idx(f"{side}hip_rx")] = -np.radians(90) * depth
        poses[:, idx(f"{side}knee_rx")] = np.radians(90) * depth
        poses[:, idx(f"{side}ankle_rx")] = np.radians(10) * depth
        _arm(skeleton, poses, side, -np.radians(35) * hands, np.radians(80) - np.radians(10) * hands, 0.0,
             -np.radians(15) - np.radians(50) * hands)
    poses[:, idx("spine_rx")] = lean


def sit_down(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Stand → sit on an (invisible) chair: trunk and knees flex together, the descent slows to the seat.

    Stand-to-sit in the biomechanics literature: hips, knees and trunk start flexing at once and
    the lowering is braked (eccentric) towards seat contact; the trunk then comes back to a
    relaxed 10° lean.  Still for TRANSITION_LEAD s first; seated after TRANSITION_SECONDS/speed.
    """
    _check(frames, fps, speed, amplitude, "sit_down")
    speed, amplitude = _jitter(rng, speed, amplitude)
    u = _transition_progress(frames, fps, speed)
    depth = amplitude * _minimum_jerk(u ** 0.8)  # fast start, braked end
    lean = np.radians(10) * amplitude * _stage(u, 0.5, 1.0) + np.radians(30) * amplitude * np.sin(
        np.pi * np.clip(u / 0.85, 0, 1)) ** 2
    poses = np.zeros((frames, skeleton.n_dofs))
    _seat(skeleton, poses, depth, lean, _stage(u, 0.3, 1.0))
    return _stand(skeleton, poses, bone_lengths)


def stand_up(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Sit → stand: the trunk first pitches forward (flexion-momentum phase), then knees and hips extend.

    Sit-to-stand phases: trunk flexion with the seat still loaded (the first third), momentum
    transfer at seat-off, extension of knees, hips and trunk, and a short stabilisation — so the
    lean peaks before the body rises, unlike :func:`sit_down`.
    """
    _check(frames, fps, speed, amplitude, "stand_up")
    speed, amplitude = _jitter(rng, speed, amplitude)
    u = _transition_progress(frames, fps, speed)
    depth = amplitude * (1 - _stage(u, 0.3, 0.9))
    lean = amplitude * (np.radians(10) + np.radians(35) * _stage(u, 0.0, 0.35)) * (1 - _stage(u, 0.4, 1.0))
    poses = np.zeros((frames, skeleton.n_dofs))
    _seat(skeleton, poses, depth, lean, 1 - _stage(u, 0.0, 0.4))
    return _stand(skeleton, poses, bone_lengths)


def _stoop(skeleton, poses, bend, reach, hold):
    """Bend down (``bend`` 0…1) reaching with the right hand (``reach``) while holding an object (``hold``).

    Trunk 60°, hips 90° and knees 100° at full bend put the right hand, swung forward and down,
    0.3 m above the floor and as far in front (an object on a low box); holding, the upper arm
    hangs and the elbow flexes 75°, the object in front of the waist.  The right arm blends
    linearly: hanging → holding by ``hold``, then towards the reach by ``reach``.
    """
    idx = skeleton.dof_index
    for side in "lr":
        poses[:, idx(f"{side}hip_rx")] = -np.radians(90) * bend
        poses[:, idx(f"{side}knee_rx")] = np.radians(100) * bend
        poses[:, idx(f"{side}ankle_rx")] = np.radians(15) * bend
    poses[:, idx("spine_rx")] = np.radians(60) * bend
    _arm(skeleton, poses, "l", -np.radians(30) * bend, np.radians(80), 0.0, -np.radians(15))
    carried = np.radians([0.0, 80.0, -15.0]) + np.outer(hold, np.radians([0.0, -10.0, -60.0]))
    arm = carried + reach[:, None] * (np.radians([-90.0, 30.0, -5.0]) - carried)
    _arm(skeleton, poses, "r", arm[:, 0], arm[:, 1], 0.0, arm[:, 2])


def pick_up(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Pick an object up from the floor with the right hand and rise holding it at the waist.

    Reach down briskly (0–40 % of the movement), grasp (a pause), rise slower under the load
    with the elbow flexing to carry the object in front of the body.
    """
    _check(frames, fps, speed, amplitude, "pick_up")
    speed, amplitude = _jitter(rng, speed, amplitude)
    u = _transition_progress(frames, fps, speed)
    bend = amplitude * (_stage(u, 0.0, 0.4) - _stage(u, 0.5, 1.0))
    reach = _stage(u, 0.05, 0.4) - _stage(u, 0.5, 0.85)
    hold = _stage(u, 0.45, 0.55)
    poses = np.zeros((frames, skeleton.n_dofs))
    _stoop(skeleton, poses, bend, reach, hold)
    return _stand(skeleton, poses, bone_lengths)


def put_down(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Put an object held at the waist down on the floor and rise empty-handed.

    Lower carefully (0–55 %, the arm extending only near the floor), release (a pause), rise
    briskly with the arm hanging — the postures of :func:`pick_up` in the other order and with
    the other velocity profile.
    """
    _check(frames, fps, speed, amplitude, "put_down")
    speed, amplitude = _jitter(rng, speed, amplitude)
    u = _transition_progress(frames, fps, speed)
    bend = amplitude * (_stage(u, 0.0, 0.55) - _stage(u, 0.65, 0.95))
    reach = _stage(u, 0.3, 0.55) - _stage(u, 0.65, 0.9)
    hold = 1 - _stage(u, 0.55, 0.65)
    poses = np.zeros((frames, skeleton.n_dofs))
    _stoop(skeleton, poses, bend, reach, hold)
    return _stand(skeleton, poses, bone_lengths)


def _time_reversed(poses):
    """A motion played backwards, its path re-based to start at the origin."""
    out = poses[::-1].copy()
    out[:, :2] -= out[0, :2]
    return out


def walk_backward(skeleton, frames=120, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Walking backwards: the joint-angle patterns of backward walking are close to time-reversed
    forward walking (Thorstensson 1986; Winter et al. 1989), at 0.8 m/s·speed."""
    return _time_reversed(walk(skeleton, frames, fps, 0.8 * speed, amplitude, 0.0, bone_lengths, rng))


def arm_circles_backward(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """:func:`arm_circles` drawn the other way round (exactly the time-reversed motion)."""
    return _time_reversed(arm_circles(skeleton, frames, fps, speed, amplitude, bone_lengths, rng))


def _one_arm_gesture(skeleton, frames, fps, speed, amplitude, bone_lengths, rng, source, path):
    """A right-arm gesture of UTD-MHAD kind: raise the arm (0–25 % of the movement) to the start of
    ``path``, follow it, lower the arm (80–100 %).  ``path(v, amplitude)`` → (swing, raise) in
    radians for v ∈ [0, 1] along the gesture; the elbow stays 20° flexed."""
    _check(frames, fps, speed, amplitude, source)
    speed, amplitude = _jitter(rng, speed, amplitude)
    u = _transition_progress(frames, fps, speed)
    swing, lift = path(np.clip((u - 0.25) / 0.55, 0, 1), amplitude)
    up = _stage(u, 0.0, 0.25) - _stage(u, 0.8, 1.0)  # hanging (0) … on the path (1)
    poses = np.zeros((frames, skeleton.n_dofs))
    _hanging_arms(skeleton, poses)
    _arm(skeleton, poses, "r", up * swing, np.radians(80) + up * (lift - np.radians(80)), 0.0,
         -np.radians(15) - np.radians(5) * up)
    return _stand(skeleton, poses, bone_lengths)


def _swipe(v, amplitude, leftwards):
    """Swing angle along a swipe: a fast stroke across (first 35 %), a slower way back."""
    stroke = _stage(v, 0.0, 0.35) - _stage(v, 0.35, 1.0)
    right, left = np.radians(-30), np.radians(-30) - np.radians(90) * amplitude
    a, b = (right, left) if leftwards else (left, right)
    return a + (b - a) * stroke, np.full_like(v, np.radians(10))


def swipe_left(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """The right arm, raised at the right side, swipes across to the left and comes back."""
    return _one_arm_gesture(skeleton, frames, fps, speed, amplitude, bone_lengths, rng, "swipe_left",
                            lambda v, a: _swipe(v, a, leftwards=True))


def swipe_right(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """The right arm, raised across the body on the left, swipes to the right and comes back —
    the path of :func:`swipe_left` with the fast stroke the other way."""
    return _one_arm_gesture(skeleton, frames, fps, speed, amplitude, bone_lengths, rng, "swipe_right",
                            lambda v, a: _swipe(v, a, leftwards=False))


def _circle(v, amplitude, clockwise):
    """(swing, raise) round a circle of ±25°·amplitude in front of the right shoulder, from its top."""
    theta = 2 * np.pi * _minimum_jerk(v) * (1 if clockwise else -1)
    r = np.radians(25) * amplitude
    return np.radians(-90) - r * np.sin(theta), np.radians(10) - r * np.cos(theta)


def draw_circle_clockwise(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """The right hand draws one circle clockwise (as the subject sees it) in front of the body."""
    return _one_arm_gesture(skeleton, frames, fps, speed, amplitude, bone_lengths, rng, "draw_circle_clockwise",
                            lambda v, a: _circle(v, a, clockwise=True))


def draw_circle_counterclockwise(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None,
                                 rng=None):
    """:func:`draw_circle_clockwise` the other way round."""
    return _one_arm_gesture(skeleton, frames, fps, speed, amplitude, bone_lengths, rng,
                            "draw_circle_counterclockwise", lambda v, a: _circle(v, a, clockwise=False))


def jog(skeleton, frames=90, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """A jog: :func:`run` at 2 m/s·speed with 0.7 × its excursions — shorter, slower strides, lower knees.

    Jogging and running (as in the KTH set) share every posture; cadence, stride and knee lift
    tell them apart, and subjects' tempi overlap.
    """
    return run(skeleton, frames, fps, 2.0 * speed, 0.7 * amplitude, 0.0, bone_lengths, rng)


DYNAMIC_ACTIONS = {
    "jog": jog,
    "sit_down": sit_down,
    "stand_up": stand_up,
    "pick_up": pick_up,
    "put_down": put_down,
    "walk_backward": walk_backward,
    "arm_circles_backward": arm_circles_backward,
    "swipe_left": swipe_left,
    "swipe_right": swipe_right,
    "draw_circle_clockwise": draw_circle_clockwise,
    "draw_circle_counterclockwise": draw_circle_counterclockwise,
}
PARTNERS = {"jog": "run", "sit_down": "stand_up", "pick_up": "put_down", "walk_backward": "walk",
            "arm_circles_backward": "arm_circles", "swipe_left": "swipe_right",
            "draw_circle_clockwise": "draw_circle_counterclockwise"}
TRANSITIONS = ("sit_down", "stand_up", "pick_up", "put_down", "swipe_left", "swipe_right", "draw_circle_clockwise",
               "draw_circle_counterclockwise")  # one-shot: still, move, still


# ---------------------------------------------------------------------------------------------
# Standing at ease, for range-sensor sessions (thesis App. B.3: the anthropometric initialisation
# measures shoulders and arms while the upper arms hang).  Same signature as :data:`ACTIONS`;
# kept apart from it so that the ten actions above, and everything built on them, are unchanged.


def rest(skeleton, frames=60, fps=30.0, speed=1.0, amplitude=1.0, bone_lengths=None, rng=None):
    """Standing at ease: arms hanging by the sides, the trunk swaying ±2°·amplitude at 0.25 Hz (breathing)."""
    _check(frames, fps, speed, amplitude, "rest")
    speed, amplitude = _jitter(rng, speed, amplitude)
    poses = np.zeros((frames, skeleton.n_dofs))
    _hanging_arms(skeleton, poses)
    poses[:, skeleton.dof_index("spine_rx")] = np.radians(2) * amplitude * np.sin(_phase(frames, fps, 0.25 * speed))
    return _stand(skeleton, poses, bone_lengths)


UPPER_BODY_ACTIONS = {"rest": rest}
