"""Acclaim ASF skeleton and AMC motion reader (the CMU mocap database's format).

Conventions (Acclaim spec, CMU's notes on it): ``axis a1 a2 a3 XYZ`` gives a bone's axis
frame C as rotations about the fixed axes in the listed order (C = Rz Ry Rx for XYZ); the
AMC dofs of a bone rotate it the same way, M = ... R(dof2) R(dof1), in that frame, so its
world rotation is ``W = W_parent C M C⁻¹`` and its end sits at ``start + W direction
length``.  A bone becomes a joint at its start (the end of its parent bone); a bone with
no children also gets an end joint ``"<bone>_end"``.  ASF lengths divided by the
``:units length`` multiplier are in ``units`` (inches for CMU data, hence CMU's
metres = value / 0.45 × 0.0254).  Translation and length dofs on bones other than the
root are read and ignored.
"""

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, InputWarning, frame_list, quote, reading, safe_number
from .source import METRES_PER_UNIT, Y_UP_TO_Z_UP, SourceMotion, fixed_axes_euler, forward_fill, read_lines, world_axes

_AXES = {"x": 0, "y": 1, "z": 2}
_ROTATION_DOFS = {"rx": 0, "ry": 1, "rz": 2}
_TRANSLATION_DOFS = {"tx": 0, "ty": 1, "tz": 2}
_BONE_DOFS = {"rx", "ry", "rz", "tx", "ty", "tz", "l"}
MAX_FRAME_GAP = 10000
"""The most frame numbers an AMC may skip at once (the skipped frames hold the one before)."""


@dataclass
class AsfSkeleton:
    """An ASF skeleton in the file's own axes and units; bone 0 is the root."""

    bone_names: list
    parents: np.ndarray          # (B,) int, -1 for the root
    directions: np.ndarray       # (B,3) unit rest direction, file axes
    lengths: np.ndarray          # (B,) file length units
    axis_frames: np.ndarray      # (B,3,3) the C matrices
    dofs: list                   # per bone, dof tokens in AMC column order (root: its `order`)
    root_position: np.ndarray    # (3,) file length units
    metres_per_unit: float
    angles_in_degrees: bool
    source: str

    def bone_length_metres(self, name):
        index = self.bone_names.index(name)
        return float(self.lengths[index] * self.metres_per_unit)


def read_asf(path, units="inch"):
    """Read an ASF skeleton; ``units`` are what lengths are in once divided by ``:units length``."""
    path = Path(path)
    if units not in METRES_PER_UNIT:
        raise InputError(f"units must be one of {sorted(METRES_PER_UNIT)}, not {units!r}", source=path, where="units")
    with reading(path):
        return _read_asf(path, [_strip_comment(line) for line in read_lines(path)], units)


def _read_asf(path, lines, units):
    sections = _split_sections(lines, path)
    for required in ("root", "bonedata", "hierarchy"):
        if required not in sections:
            raise InputError(f"the :{required} section is missing", source=path, where=len(lines))

    length_multiplier, degrees = 1.0, True
    for number, words in sections.get("units", []):
        key, value = words[0].lower(), words[1:]
        if key == "length":
            length_multiplier = _numbers(value, 1, path, number, "length")[0]
            if length_multiplier <= 0:
                raise InputError(f"length multiplier must be positive, not {length_multiplier}", source=path, where=number)
        elif key == "angle":
            if not value or value[0].lower() not in ("deg", "rad"):
                raise InputError(f"angle unit must be deg or rad, not {' '.join(value)!r}", source=path, where=number)
            degrees = value[0].lower() == "deg"
    if "radians" in sections:
        degrees = False
    elif "degrees" in sections:
        degrees = True
    angle_scale = np.pi / 180.0 if degrees else 1.0

    root = _read_root(sections["root"], path, angle_scale)
    bones = [root] + _read_bones(sections["bonedata"], path, angle_scale)
    names = [bone["name"] for bone in bones]
    parents = _read_hierarchy(sections["hierarchy"], names, path)
    order = _topological_order(parents)
    parents = np.array([order.index(parents[b]) if parents[b] >= 0 else -1 for b in order], dtype=int)
    bones = [bones[b] for b in order]
    return AsfSkeleton(
        bone_names=[bone["name"] for bone in bones],
        parents=parents,
        directions=np.array([bone["direction"] for bone in bones]),
        lengths=np.array([bone["length"] for bone in bones]),
        axis_frames=np.array([bone["axis_frame"] for bone in bones]),
        dofs=[bone["dofs"] for bone in bones],
        root_position=root["position"],
        metres_per_unit=METRES_PER_UNIT[units] / length_multiplier,
        angles_in_degrees=degrees,
        source=str(path),
    )


def read_amc(path, skeleton, fps=120.0):
    """Read an AMC motion on ``skeleton`` (from :func:`read_asf`) into a :class:`SourceMotion`.

    Missing frame numbers, bones missing from a frame and NaN/infinite values hold the previous
    frame's values, with an :class:`~addon.body.errors.InputWarning` giving the count and the frames.
    ``:DEGREES``/``:RADIANS`` in the header override the ASF's angle unit.
    """
    path = Path(path)
    if not 0 < fps < float("inf"):
        raise InputError(f"fps must be positive, not {fps}", source=path, where="fps")
    with reading(path):
        return _read_amc(path, read_lines(path), skeleton, fps)


def _read_amc(path, lines, skeleton, fps):
    columns, column = {}, 0
    for name, dofs in zip(skeleton.bone_names, skeleton.dofs):
        columns[name.lower()] = (column, len(dofs))
        column += len(dofs)
    values, degrees = _read_amc_values(lines, columns, column, path, skeleton.angles_in_degrees)
    angle_scale = np.pi / 180.0 if degrees else 1.0
    return _motion(skeleton, values, angle_scale, fps, f"{skeleton.source} + {path}")


def read_asf_amc(asf_path, amc_path, fps=120.0, units="inch"):
    """Read an ASF skeleton and one AMC motion on it."""
    return read_amc(amc_path, read_asf(asf_path, units=units), fps=fps)


def _strip_comment(line):
    return line.split("#", 1)[0].replace(",", " ").replace("(", " ").replace(")", " ")


def _split_sections(lines, path):
    """{section name: [(line number, words)]} for every ``:keyword`` section of an ASF."""
    sections, current = {}, None
    for number, line in enumerate(lines, 1):
        words = line.split()
        if not words:
            continue
        if words[0].startswith(":"):
            current = words[0][1:].lower()
            sections[current] = []
            if len(words) > 1:
                sections[current].append((number, words[1:]))
        elif current is None:
            raise InputError(f"text before the first :section: {quote(line.strip())}", source=path, where=number)
        else:
            sections[current].append((number, words))
    return sections


def _numbers(words, count, path, number, what):
    if len(words) < count:
        raise InputError(f"{what} needs {count} numbers, found {len(words)}", source=path, where=number)
    return [safe_number(word, path, number, what) for word in words[:count]]


def _axis_frame(words, path, number, angle_scale):
    """C from ``axis a1 a2 a3 ORDER`` (fixed axes, listed order)."""
    angles = _numbers(words, 3, path, number, "axis")
    order = words[3].lower() if len(words) > 3 else "xyz"
    if sorted(order) != ["x", "y", "z"]:
        raise InputError(f"axis order must be a permutation of XYZ, not {quote(words[3])}", source=path,
                         where=number)
    return fixed_axes_euler([_AXES[a] for a in order], np.array(angles) * angle_scale)


def _read_root(entries, path, angle_scale):
    fields = {words[0].lower(): (number, words[1:]) for number, words in entries}
    if "order" not in fields:
        raise InputError("the :root section has no 'order'", source=path, where=entries[0][0] if entries else None)
    number, order = fields["order"]
    order = [word.lower() for word in order]
    unknown = [dof for dof in order if dof not in _ROTATION_DOFS and dof not in _TRANSLATION_DOFS]
    if unknown:
        raise InputError(f"unknown root channel {quote(unknown[0])}", source=path, where=number)
    orientation_order = fields.get("axis", (number, ["XYZ"]))[1][:1] or ["XYZ"]
    number, angles = fields.get("orientation", (number, ["0", "0", "0"]))
    axis_frame = _axis_frame(angles[:3] + orientation_order, path, number, angle_scale)
    number, position = fields.get("position", (number, ["0", "0", "0"]))
    return {"name": "root", "direction": np.zeros(3), "length": 0.0, "axis_frame": axis_frame, "dofs": order,
            "position": np.array(_numbers(position, 3, path, number, "position"))}


def _read_bones(entries, path, angle_scale):
    bones, bone, begin_line = [], None, None
    for number, words in entries:
        key = words[0].lower()
        if key == "begin":
            if bone is not None:
                raise InputError("'begin' inside a bone (missing 'end')", source=path, where=number)
            bone, begin_line = {}, number
        elif bone is None:
            raise InputError(f"{quote(words[0])} outside a begin/end bone block", source=path, where=number)
        elif key == "end":
            bones.append(_finish_bone(bone, path, begin_line))
            bone = None
        elif key == "name":
            bone["name"] = words[1] if len(words) > 1 else ""
        elif key == "direction":
            bone["direction"] = np.array(_numbers(words[1:], 3, path, number, "direction"))
        elif key == "length":
            bone["length"] = _numbers(words[1:], 1, path, number, "length")[0]
            if bone["length"] < 0:
                raise InputError(f"length must not be negative, not {bone['length']:g}", source=path, where=number)
        elif key == "axis":
            bone["axis_frame"] = _axis_frame(words[1:], path, number, angle_scale)
        elif key == "dof":
            dofs = [word.lower() for word in words[1:]]
            unknown = [dof for dof in dofs if dof not in _BONE_DOFS]
            if unknown:
                raise InputError(f"unknown dof {quote(unknown[0])}", source=path, where=number)
            bone["dofs"] = dofs
    if bone is not None:
        raise InputError("the last bone has no 'end'", source=path, where=begin_line)
    return bones


def _finish_bone(bone, path, begin_line):
    for required in ("name", "direction", "length"):
        if required not in bone or (required == "name" and not bone["name"]):
            raise InputError(f"bone has no {required}", source=path, where=begin_line)
    norm = np.linalg.norm(bone["direction"])
    if norm == 0:
        raise InputError(f"bone {quote(bone['name'])} has a zero direction", source=path, where=begin_line)
    bone["direction"] = bone["direction"] / norm
    bone.setdefault("axis_frame", np.eye(3))
    bone.setdefault("dofs", [])
    return bone


def _read_hierarchy(entries, names, path):
    """(B,) parent index per bone of ``names`` (root -1) from the :hierarchy lines."""
    lookup = {name.lower(): index for index, name in enumerate(names)}
    if len(lookup) != len(names):
        raise InputError("two bones share a name", source=path, where=":bonedata")
    parents = [None] * len(names)
    parents[0] = -1
    for number, words in entries:
        if words[0].lower() in ("begin", "end"):
            continue
        for word in words:
            if word.lower() not in lookup:
                raise InputError(f"unknown bone {quote(word)} in the hierarchy", source=path, where=number)
        parent = lookup[words[0].lower()]
        for word in words[1:]:
            child = lookup[word.lower()]
            if child == 0 or parents[child] is not None:
                raise InputError(f"bone {quote(word)} is given a second parent", source=path, where=number)
            parents[child] = parent
    orphans = [names[b] for b, parent in enumerate(parents) if parent is None]
    if orphans:
        raise InputError(f"bone {quote(orphans[0])} is not in the hierarchy", source=path, where=entries[-1][0] if entries else None)
    return parents


def _topological_order(parents):
    """Bone indices depth first from the root, children in hierarchy order."""
    children = [[] for _ in parents]
    for bone, parent in enumerate(parents):
        if parent >= 0:
            children[parent].append(bone)
    order, stack = [], [0]
    while stack:
        bone = stack.pop()
        order.append(bone)
        stack.extend(reversed(children[bone]))
    return order


def _read_amc_values(lines, columns, width, path, degrees):
    """(T, width) dof values, forward-filled (with a warning), and whether the angles are degrees."""
    rows, starts, counts, numbers, tokens = [], [], [], [], []
    last_line = max((n for n, line in enumerate(lines, 1) if line.split("#", 1)[0].strip()), default=0)
    first_frame, row = None, -1
    for number, line in enumerate(lines, 1):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        head = words[0]
        if head.startswith(":"):
            keyword = head.lower()
            if keyword == ":degrees":
                degrees = True
            elif keyword == ":radians":
                degrees = False
            continue
        if len(words) == 1 and head.isascii() and head.isdigit():
            frame = int(head[:30])
            if first_frame is None:
                first_frame = frame
            if frame - first_frame <= row:
                raise InputError(f"frame {frame} does not follow frame {first_frame + row}", source=path, where=number)
            if frame - first_frame - row > MAX_FRAME_GAP:
                raise InputError(f"frame {quote(head)} skips more than {MAX_FRAME_GAP} frames", source=path,
                                 where=number)
            row = frame - first_frame
            continue
        if first_frame is None:
            raise InputError(f"values before the first frame number: {quote(line.strip())}", source=path,
                             where=number)
        entry = columns.get(head.lower())
        if entry is None:
            raise InputError(f"unknown bone {quote(head)} (not in the skeleton)", source=path, where=number)
        if len(words) - 1 != entry[1]:
            cut = "the file ends inside the last frame: " if number == last_line else ""
            raise InputError(f"{cut}bone {quote(head)} has {len(words) - 1} values, its dofs need {entry[1]}",
                             source=path, where=number)
        rows.append(row)
        starts.append(entry[0])
        counts.append(entry[1])
        numbers.append(number)
        tokens.extend(words[1:])
    if first_frame is None:
        raise InputError("no frames", source=path, where=len(lines))
    try:
        flat = np.array(tokens, dtype=float)
    except ValueError:
        _raise_first_non_numeric(lines, numbers, path)
    counts = np.array(counts, dtype=int)
    line_of_value = np.repeat(np.arange(len(counts)), counts)
    first_value = np.cumsum(counts) - counts
    value_columns = np.repeat(np.array(starts, dtype=int), counts) + np.arange(len(flat)) - first_value[line_of_value]
    values = np.full((row + 1, width), np.nan)
    given = np.zeros((row + 1, width), dtype=bool)
    given[np.array(rows, dtype=int)[line_of_value], value_columns] = True
    values[np.array(rows, dtype=int)[line_of_value], value_columns] = flat
    _warn_filled(path, ~given, "missing (frames or bones not in the file)", first_frame)
    _warn_filled(path, given & ~np.isfinite(values), "NaN or infinite", first_frame)
    return forward_fill(np.where(np.isfinite(values), values, np.nan)), degrees


def _warn_filled(path, mask, what, first_frame):
    """Warn, with the count and the frame numbers, about the values ``mask`` marks for filling."""
    if mask.any():
        frames = np.flatnonzero(mask.any(axis=1)) + first_frame
        warnings.warn(f"{path}: {int(mask.sum())} values {what} in frames {frame_list(frames)}; held from the "
                      "frame before", InputWarning, stacklevel=4)


def _raise_first_non_numeric(lines, numbers, path):
    for number in numbers:
        for word in lines[number - 1].split("#", 1)[0].split()[1:]:
            try:
                float(word)
            except ValueError:
                raise InputError(f"value is not a number: {quote(word)}", source=path, where=number) from None
    raise InputError("a value is not a number", source=path)


def _motion(skeleton, values, angle_scale, fps, source):
    """Joints, rest frames and per-frame rotations of ``skeleton`` under AMC ``values``."""
    frames = len(values)
    bone_count = len(skeleton.bone_names)
    has_children = np.zeros(bone_count, dtype=bool)
    has_children[skeleton.parents[skeleton.parents >= 0]] = True
    to_world, scale = Y_UP_TO_Z_UP, skeleton.metres_per_unit
    vectors = skeleton.directions * skeleton.lengths[:, None] @ to_world.T * scale

    names, parents, offsets, rest, local = [], [], [], [], []
    joint_of_bone = {}
    column = 0
    for bone, (name, parent) in enumerate(zip(skeleton.bone_names, skeleton.parents)):
        dofs = skeleton.dofs[bone]
        bone_values = values[:, column:column + len(dofs)]
        column += len(dofs)
        rotation_columns = [i for i, dof in enumerate(dofs) if dof in _ROTATION_DOFS]
        axes, signs = world_axes([_ROTATION_DOFS[dofs[i]] for i in rotation_columns], to_world)
        motion = fixed_axes_euler(axes, bone_values[:, rotation_columns] * (signs * angle_scale))
        axis_frame = to_world @ skeleton.axis_frames[bone] @ to_world.T
        joint_of_bone[bone] = len(names)
        names.append(name)
        rest.append(axis_frame)
        if parent < 0:
            parents.append(-1)
            offsets.append(to_world @ skeleton.root_position * scale)
            local.append(axis_frame @ motion)
            translation = np.zeros((frames, 3))
            for i, dof in enumerate(dofs):
                if dof in _TRANSLATION_DOFS:
                    translation[:, _TRANSLATION_DOFS[dof]] = bone_values[:, i]
            root_translation = (skeleton.root_position + translation) @ to_world.T * scale
        else:
            parents.append(joint_of_bone[parent])
            offsets.append(vectors[parent])
            local.append(rest[joint_of_bone[parent]].T @ axis_frame @ motion)
        if parent >= 0 and not has_children[bone]:
            names.append(f"{name}_end")
            parents.append(joint_of_bone[bone])
            offsets.append(vectors[bone])
            rest.append(axis_frame)
            local.append(np.broadcast_to(np.eye(3), (frames, 3, 3)))

    offsets = np.array(offsets)
    local_translations = np.broadcast_to(offsets, (frames,) + offsets.shape).copy()
    local_translations[:, 0] = root_translation
    return SourceMotion(
        joint_names=names,
        parents=np.array(parents, dtype=int),
        offsets=offsets,
        rest_rotations=np.array(rest),
        local_rotations=np.stack([np.broadcast_to(m, (frames, 3, 3)) for m in local], axis=1),
        local_translations=local_translations,
        fps=float(fps),
        source=source,
    )
