"""Bone-name maps from the body model's segments to the bones of a user's armature.

A *role* is one segment of the body model (``pelvis``, ``spine``, ``neck``, ``lshoulder`` the
upper arm, ``lelbow`` the forearm, ``lwrist`` the hand, ``lhip`` the thigh, ``lknee`` the
shin, ``lankle`` the foot) or a bone the model keeps rigid (``lclavicle`` on the spine,
``ltoe`` on the foot).  A map gives each role a *chain*: the rig's bones along that segment,
first to last (the upper arm and its twist bone, the spine's three bones).  Built-in maps cover
Rigify's deform bones (and its metarig), Mixamo, MakeHuman's default rig, CMU BVH and ASF
names and the Articula armature; a user map (JSON ``{"role": "bone" | ["bone", …]}``) overrides
roles of the best built-in match.  :data:`RIGIFY_CONTROLS` lists a generated Rigify rig's FK
controls with the deform bone each one places, for a bake that keys the controls instead.
"""

import json
import re
from dataclasses import dataclass

from .errors import InputError, quote

SIDES = ("l", "r")
LIMB_ROLES = ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
REQUIRED_ROLES = ("pelvis", "spine", "neck", *(s + r for s in SIDES for r in LIMB_ROLES))
OPTIONAL_ROLES = ("lclavicle", "rclavicle", "ltoe", "rtoe")
ROLES = REQUIRED_ROLES + OPTIONAL_ROLES
TWIST_ROLES = tuple(s + r for s in SIDES for r in ("shoulder", "elbow", "hip", "knee"))
"""Roles along one straight limb segment, whose extra bones are twist bones."""

# role -> chain templates; {S} L/R, {s} l/r, {Side} Left/Right, {side} left/right; "a|b": a, else b
_TEMPLATES = {
    "rigify": {
        "pelvis": ["DEF-spine"], "spine": ["DEF-spine.001", "DEF-spine.002", "DEF-spine.003"],
        "neck": ["DEF-spine.004", "DEF-spine.005", "DEF-spine.006"], "clavicle": ["DEF-shoulder.{S}"],
        "shoulder": ["DEF-upper_arm.{S}", "DEF-upper_arm.{S}.001"], "elbow": ["DEF-forearm.{S}", "DEF-forearm.{S}.001"],
        "wrist": ["DEF-hand.{S}"], "hip": ["DEF-thigh.{S}", "DEF-thigh.{S}.001"],
        "knee": ["DEF-shin.{S}", "DEF-shin.{S}.001"], "ankle": ["DEF-foot.{S}"], "toe": ["DEF-toe.{S}"]},
    "rigify metarig": {
        "pelvis": ["spine"], "spine": ["spine.001", "spine.002", "spine.003"],
        "neck": ["spine.004", "spine.005", "spine.006"], "clavicle": ["shoulder.{S}"], "shoulder": ["upper_arm.{S}"],
        "elbow": ["forearm.{S}"], "wrist": ["hand.{S}"], "hip": ["thigh.{S}"], "knee": ["shin.{S}"],
        "ankle": ["foot.{S}"], "toe": ["toe.{S}"]},
    "mixamo": {
        "pelvis": ["Hips"], "spine": ["Spine", "Spine1", "Spine2"], "neck": ["Neck", "Head"],
        "clavicle": ["{Side}Shoulder"], "shoulder": ["{Side}Arm"], "elbow": ["{Side}ForeArm"], "wrist": ["{Side}Hand"],
        "hip": ["{Side}UpLeg"], "knee": ["{Side}Leg"], "ankle": ["{Side}Foot"], "toe": ["{Side}ToeBase"]},
    "makehuman": {
        "pelvis": ["root"], "spine": ["spine05", "spine04", "spine03", "spine02", "spine01"],
        "neck": ["neck01", "neck02", "neck03", "head"], "clavicle": ["clavicle.{S}", "shoulder01.{S}"],
        "shoulder": ["upperarm01.{S}", "upperarm02.{S}"], "elbow": ["lowerarm01.{S}", "lowerarm02.{S}"],
        "wrist": ["wrist.{S}"], "hip": ["upperleg01.{S}", "upperleg02.{S}"],
        "knee": ["lowerleg01.{S}", "lowerleg02.{S}"], "ankle": ["foot.{S}"], "toe": ["toes.{S}|toe1-1.{S}"]},
    "cmu bvh": {
        "pelvis": ["Hips"], "spine": ["LowerBack", "Spine", "Spine1"], "neck": ["Neck", "Neck1", "Head"],
        "clavicle": ["{Side}Shoulder"], "shoulder": ["{Side}Arm"], "elbow": ["{Side}ForeArm"], "wrist": ["{Side}Hand"],
        "hip": ["{Side}UpLeg"], "knee": ["{Side}Leg"], "ankle": ["{Side}Foot"], "toe": ["{Side}ToeBase"]},
    "cmu asf": {
        "pelvis": ["root"], "spine": ["lowerback", "upperback", "thorax"], "neck": ["lowerneck", "upperneck", "head"],
        "clavicle": ["{s}clavicle"], "shoulder": ["{s}humerus"], "elbow": ["{s}radius"], "wrist": ["{s}wrist"],
        "hip": ["{s}femur"], "knee": ["{s}tibia"], "ankle": ["{s}foot"], "toe": ["{s}toes"]},
    "articula": {
        "pelvis": ["pelvis"], "spine": ["spine"], "neck": ["neck"], "shoulder": ["{s}shoulder"],
        "elbow": ["{s}elbow"], "wrist": ["{s}wrist"], "hip": ["{s}hip"], "knee": ["{s}knee"], "ankle": ["{s}ankle"]},
}


RIGIFY_CONTROLS = (
    ("torso", "DEF-spine", None), ("chest", "DEF-spine.003", "torso"), ("neck", "DEF-spine.004", "chest"),
    ("head", "DEF-spine.006", "neck"), ("shoulder.{S}", "DEF-shoulder.{S}", "chest"),
    ("upper_arm_fk.{S}", "DEF-upper_arm.{S}.001", "shoulder.{S}"),
    ("forearm_fk.{S}", "DEF-forearm.{S}.001", "upper_arm_fk.{S}"), ("hand_fk.{S}", "DEF-hand.{S}", "forearm_fk.{S}"),
    ("thigh_fk.{S}", "DEF-thigh.{S}.001", "torso"), ("shin_fk.{S}", "DEF-shin.{S}.001", "thigh_fk.{S}"),
    ("foot_fk.{S}", "DEF-foot.{S}", "shin_fk.{S}"), ("toe_fk.{S}", "DEF-toe.{S}", "foot_fk.{S}"))
"""A generated Rigify rig's FK controls as (control, follower, carrier): the deform bone that follows
the control through Rigify's constraints (the last of a twist chain, which carries the segment's
whole rotation), and the control that carries it (whose move moves it) — the order is parents first."""
RIGIFY_FK_SWITCHES = ("upper_arm_parent.{S}", "thigh_parent.{S}")
"""The bones holding each limb's ``IK_FK`` property (1.0: FK)."""


def _sided(template):
    return [template] if "{S}" not in template else [template.format(S=S) for S in ("L", "R")]


def rigify_controls(bone_names):
    """The Rigify FK controls found in ``bone_names`` as ``(controls, switches, missing)``: controls
    (control, follower, carrier) with the rig's own names, parents first; the IK/FK switch bones;
    and the names looked for and not found (empty where the rig has them all)."""
    names = set(bone_names)
    controls, missing = [], []
    for template in RIGIFY_CONTROLS:
        for side in ("L", "R") if "{S}" in template[0] else (None,):
            control, follower, carrier = (t and t.format(S=side) for t in template)
            controls.append((control, follower, carrier))
            missing += [n for n in (control, follower) if n not in names]
    by_name = {c[0]: c for c in controls}
    controls.sort(key=lambda c: _depth(c, by_name))
    switches = [n for t in RIGIFY_FK_SWITCHES for n in _sided(t)]
    missing += [n for n in switches if n not in names]
    return controls, switches, missing


def _depth(control, by_name):
    depth = 0
    while control[2] is not None:
        control, depth = by_name[control[2]], depth + 1
    return depth


def _expand(templates):
    table = {}
    for role, chain in templates.items():
        if role in ("pelvis", "spine", "neck"):
            table[role] = list(chain)
            continue
        for s, S, side in (("l", "L", "left"), ("r", "R", "right")):
            names = {"s": s, "S": S, "side": side, "Side": side.capitalize()}
            table[s + role] = [t.format(**names) for t in chain]
    return table


BUILTIN_MAPS = {name: _expand(templates) for name, templates in _TEMPLATES.items()}


def normalise_bone_name(name):
    """Lower case, without a ``prefix:`` (``mixamorig:``, ``mixamorig1:``) and non-alphanumerics."""
    return re.sub(r"[^a-z0-9]", "", str(name).split(":")[-1].lower())


@dataclass
class BoneMap:
    """The matched map: role → chain of the armature's own bone names, and which map it was."""

    name: str
    chains: dict

    def bones(self):
        """Every mapped bone, in role order."""
        return [b for role in ROLES for b in self.chains.get(role, [])]

    def to_json(self):
        return json.dumps({role: self.chains[role] for role in ROLES if role in self.chains}, indent=1)


def _chain_in(template_chain, by_name):
    """The template's bones found in the armature (its real names); the first must be there."""
    found = [next((by_name[n] for n in map(normalise_bone_name, b.split("|")) if n in by_name), None)
             for b in template_chain]
    if found[0] is None:
        return None
    return [b for b in found if b is not None]


def _match(template, by_name):
    chains, missing = {}, []
    for role, chain in template.items():
        found = _chain_in(chain, by_name)
        if found is None:
            if role in REQUIRED_ROLES:
                missing.append((role, chain[0].split("|")[0]))
        else:
            chains[role] = found
    return chains, missing


def parse_user_map(text, bone_names, source="bone map"):
    """A user map (JSON text) as role → chain; unknown roles or bones are an InputError."""
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as error:
        raise InputError(f"not valid JSON ({error})", source=source) from None
    if not isinstance(data, dict):
        raise InputError('expected a JSON object {"role": "bone" or ["bone", …]}', source=source)
    names = set(bone_names)
    chains = {}
    for role, chain in data.items():
        if role not in ROLES:
            raise InputError(f"unknown role {quote(role)}; the roles are {', '.join(ROLES)}", source=source)
        chain = [chain] if isinstance(chain, str) else chain
        if not isinstance(chain, list) or not chain or not all(isinstance(b, str) for b in chain):
            raise InputError("expected a bone name or a non-empty list of bone names", source=source, where=role)
        absent = [b for b in chain if b not in names]
        if absent:
            raise InputError(f"the armature has no bone {', '.join(quote(b, 40) for b in absent)}", source=source,
                             where=role)
        chains[role] = chain
    return chains


def match_bone_map(bone_names, user_map=None, source="armature"):
    """The built-in map that finds the most of the armature's bones, with ``user_map``'s roles
    (role → chain, from :func:`parse_user_map`) laid over it.

    An armature that neither map covers (every required role) raises an InputError that lists,
    per built-in map, the bones looked for and not found.
    """
    by_name = {}
    for name in bone_names:
        by_name.setdefault(normalise_bone_name(name), name)
    user_map = dict(user_map or {})
    best, report = None, []
    for name, template in BUILTIN_MAPS.items():
        chains, missing = _match(template, by_name)
        own = bool(chains)
        chains.update(user_map)
        missing = [bone for role, bone in missing if role not in user_map or not own]
        if missing:
            report.append(f"{name}: no {', '.join(missing[:4])}{' …' if len(missing) > 4 else ''}")
            continue
        count = sum(len(c) for c in chains.values())
        if best is None or count > best[1]:
            best = (BoneMap(name if not user_map else f"{name} + user map", chains), count)
    if best is None and all(role in user_map for role in REQUIRED_ROLES):
        return BoneMap("user map", user_map)
    if best is None:
        absent = [r for r in REQUIRED_ROLES if r not in user_map]
        hint = f"; the user map lacks {', '.join(absent[:6])}" if user_map else \
            '; give a map (JSON {"role": "bone"}) naming a bone for each of ' + ", ".join(REQUIRED_ROLES)
        raise InputError(f"its bones match no known rig ({len(bone_names)} bones, e.g. "
                         f"{', '.join(quote(b, 20) for b in list(bone_names)[:5])}); looked for — "
                         + "; ".join(report) + hint, source=source, where="bone names")
    return best[0]
