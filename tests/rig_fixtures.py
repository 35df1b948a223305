"""Fixture armatures for the bake tests: a Mixamo-named humanoid in an A-pose, as plain arrays.

``mixamo_bones`` lists (name, parent, head, tail, roll) with Mixamo's names, its own proportions
(a longer torso, shorter forearms than the body model), arms 40° down and random bone rolls;
``target_rig`` turns such a list into a :class:`~addon.body.rig_retarget.TargetRig` (Y along the
bone, rolled about it, as Blender's bone matrices are).
"""

import numpy as np

from addon.body.rig_retarget import TargetRig
from addon.body.skeleton import rotation_vector_to_matrix


def mixamo_bones(height=1.8, arm_down_deg=40.0, seed=0, prefix="mixamorig:"):
    """Bones of a Mixamo-named armature standing on z = 0, facing -Y, A-pose arms."""
    rng = np.random.default_rng(seed)
    k = height / 1.8
    hips = np.array([0.0, 0.0, 1.0]) * k
    bones = []

    def add(name, parent, head, tail):
        bones.append((prefix + name, parent and prefix + parent, np.asarray(head, float), np.asarray(tail, float),
                      float(rng.uniform(-np.pi, np.pi))))

    spine = [hips, hips + [0, 0, 0.12 * k], hips + [0, 0.01 * k, 0.26 * k], hips + [0, 0.01 * k, 0.42 * k],
             hips + [0, 0.0, 0.52 * k], hips + [0, -0.01 * k, 0.62 * k], hips + [0, -0.01 * k, 0.82 * k]]
    names = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head"]
    for i, name in enumerate(names):
        add(name, names[i - 1] if i else None, spine[i], spine[i + 1])
    down = np.radians(arm_down_deg)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        clav = spine[3] + [sign * 0.03 * k, 0, 0.02 * k]
        shoulder = spine[3] + [sign * 0.19 * k, 0.01 * k, 0.0]
        direction = np.array([sign * np.cos(down), 0.0, -np.sin(down)])
        elbow = shoulder + 0.30 * k * direction
        wrist = elbow + 0.24 * k * direction
        hand = wrist + 0.10 * k * direction
        add(f"{side}Shoulder", "Spine2", clav, shoulder)
        add(f"{side}Arm", f"{side}Shoulder", shoulder, elbow)
        add(f"{side}ForeArm", f"{side}Arm", elbow, wrist)
        add(f"{side}Hand", f"{side}ForeArm", wrist, hand)
        hip = hips + [sign * 0.10 * k, 0.0, -0.07 * k]
        knee = np.array([hip[0], 0.01 * k, 0.50 * k])
        ankle = np.array([hip[0], 0.03 * k, 0.08 * k])
        ball = np.array([hip[0], -0.11 * k, 0.02 * k])
        toe = np.array([hip[0], -0.18 * k, 0.02 * k])
        add(f"{side}UpLeg", "Hips", hip, knee)
        add(f"{side}Leg", f"{side}UpLeg", knee, ankle)
        add(f"{side}Foot", f"{side}Leg", ankle, ball)
        add(f"{side}ToeBase", f"{side}Foot", ball, toe)
    return bones


def bone_matrix(head, tail, roll):
    """A rest matrix with Y along head→tail, rolled by ``roll`` about it."""
    y = (tail - head) / np.linalg.norm(tail - head)
    ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(y, ref)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    R = rotation_vector_to_matrix(y * roll) @ np.column_stack([x, y, z])
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = head
    return M


def target_rig(bones, up=(0.0, 0.0, 1.0)):
    names = [b[0] for b in bones]
    parents = [names.index(b[1]) if b[1] else -1 for b in bones]
    rest = np.array([bone_matrix(b[2], b[3], b[4]) for b in bones])
    tails = np.array([b[3] for b in bones])
    connected = [p >= 0 and np.allclose(bones[p][3], b[2]) for b, p in zip(bones, parents)]
    return TargetRig(names, parents, rest, tails, connected, np.asarray(up, float))


def proportional_bones(skeleton, bone_lengths=None, arm_down_deg=40.0, seed=1, scale=1.0, heading=0.0,
                       twist_bones=False, prefix="mixamorig:"):
    """Mixamo-named bones at the body model's own proportions, in an A-pose, rolled at random, scaled
    and turned by ``heading`` about +Z; ``twist_bones`` splits the upper arms and thighs in two
    (``…Arm``/``…ArmTwist``) as a rig with twist bones has them."""
    rng = np.random.default_rng(seed)
    rest = skeleton.rest_positions(bone_lengths)
    P = {n: rest[i].copy() for n, i in skeleton.joint_index.items()}
    for s, sign in (("l", 1.0), ("r", -1.0)):
        R = rotation_vector_to_matrix(np.array([0.0, -sign * np.radians(arm_down_deg), 0.0]))
        for j in ("elbow", "wrist", "hand"):
            P[s + j] = P[s + "shoulder"] + R @ (P[s + j] - P[s + "shoulder"])
    spec = [("Hips", None, "pelvis", "spine"), ("Spine", "Hips", "spine", "neck"), ("Neck", "Spine", "neck", "head_top")]
    for s, S in (("l", "Left"), ("r", "Right")):
        spec += [(f"{S}Arm", "Spine", s + "shoulder", s + "elbow"), (f"{S}ForeArm", f"{S}Arm", s + "elbow", s + "wrist"),
                 (f"{S}Hand", f"{S}ForeArm", s + "wrist", s + "hand"), (f"{S}UpLeg", "Hips", s + "hip", s + "knee"),
                 (f"{S}Leg", f"{S}UpLeg", s + "knee", s + "ankle"), (f"{S}Foot", f"{S}Leg", s + "ankle", s + "toe")]
    turn = rotation_vector_to_matrix(np.array([0.0, 0.0, heading]))
    lift = -rest[:, 2].min()
    bones = []
    for name, parent, a, b in spec:
        head, tail = scale * turn @ (P[a] + [0, 0, lift]), scale * turn @ (P[b] + [0, 0, lift])
        if np.linalg.norm(tail - head) < 1e-3 * scale:  # a capture's root may sit on its lower back
            tail = head + [0.0, 0.0, 0.1 * scale]
        if twist_bones and name.endswith(("Arm", "UpLeg")) and not name.endswith("ForeArm"):
            middle = (head + tail) / 2
            bones.append((prefix + name, parent and prefix + parent, head, middle, float(rng.uniform(-np.pi, np.pi))))
            bones.append((prefix + name + "Twist", prefix + name, middle, tail, float(rng.uniform(-np.pi, np.pi))))
            continue
        if parent in ("LeftArm", "RightArm", "LeftUpLeg", "RightUpLeg") and twist_bones:
            parent = parent + "Twist"
        bones.append((prefix + name, parent and prefix + parent, head, tail, float(rng.uniform(-np.pi, np.pi))))
    return bones
