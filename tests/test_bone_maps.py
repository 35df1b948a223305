"""Bone-name maps: each built-in rig's names are found, a user map lays over them, and an armature
that no map fits is refused with what was looked for."""

import json

import pytest
from rig_fixtures import mixamo_bones

from addon.body.bone_maps import (
    BUILTIN_MAPS,
    REQUIRED_ROLES,
    match_bone_map,
    parse_user_map,
)
from addon.body.errors import InputError


def names_of(map_name, prefix=""):
    return [prefix + b.split("|")[-1] for chain in BUILTIN_MAPS[map_name].values() for b in chain]


@pytest.mark.parametrize("map_name", sorted(BUILTIN_MAPS))
def test_each_builtin_rig_is_recognised(map_name):
    found = match_bone_map(names_of(map_name) + ["extra_bone", "DEF-breast.L"])
    assert found.name == map_name
    assert set(REQUIRED_ROLES) <= set(found.chains)


def test_mixamo_prefix_and_optional_bones():
    names = [b[0] for b in mixamo_bones(prefix="mixamorig1:")]
    found = match_bone_map(names)
    assert found.name == "mixamo"
    assert found.chains["lshoulder"] == ["mixamorig1:LeftArm"]
    assert found.chains["spine"] == ["mixamorig1:Spine", "mixamorig1:Spine1", "mixamorig1:Spine2"]
    assert found.chains["neck"] == ["mixamorig1:Neck", "mixamorig1:Head"]
    assert found.chains["ltoe"] == ["mixamorig1:LeftToeBase"]


def test_makehuman_toes_either_name():
    names = names_of("makehuman")
    assert match_bone_map(names).chains["ltoe"] == ["toe1-1.L"]
    renamed = [n.replace("toe1-1", "toes") for n in names]
    assert match_bone_map(renamed).chains["rtoe"] == ["toes.R"]


def test_rigify_twist_chains():
    found = match_bone_map(names_of("rigify"))
    assert found.chains["lshoulder"] == ["DEF-upper_arm.L", "DEF-upper_arm.L.001"]
    assert found.chains["rknee"] == ["DEF-shin.R", "DEF-shin.R.001"]


def test_user_map_overrides_and_completes():
    names = [b[0] for b in mixamo_bones(prefix="")] + ["LeftArmTwist"]
    user = parse_user_map(json.dumps({"lshoulder": ["LeftArm", "LeftArmTwist"]}), names)
    found = match_bone_map(names, user)
    assert found.chains["lshoulder"] == ["LeftArm", "LeftArmTwist"]
    assert found.name == "mixamo + user map"
    odd = [f"b{i}" for i in range(len(REQUIRED_ROLES))]
    complete = parse_user_map(json.dumps(dict(zip(REQUIRED_ROLES, odd))), odd)
    assert match_bone_map(odd, complete).name == "user map"


def test_unmatched_armature_lists_what_was_looked_for():
    with pytest.raises(InputError) as caught:
        match_bone_map(["Bone", "Bone.001", "Bone.002"], source="Armature")
    message = str(caught.value)
    assert message.startswith("Armature, bone names: its bones match no known rig")
    for looked_for in ("rigify: no DEF-spine", "mixamo: no Hips", "makehuman: no root", "cmu asf: no root"):
        assert looked_for in message


@pytest.mark.parametrize("text, problem", [
    ("[1, 2]", "expected a JSON object"),
    ('{"lshoulder": "Nope"}', "the armature has no bone 'Nope'"),
    ('{"tail": "Hips"}', "unknown role 'tail'"),
    ('{"lshoulder": []}', "non-empty list"),
    ("{oops", "not valid JSON"),
])
def test_bad_user_maps(text, problem):
    with pytest.raises(InputError, match=problem):
        parse_user_map(text, ["Hips"], source="map.json")
