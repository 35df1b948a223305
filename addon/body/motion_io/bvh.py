"""BVH (Biovision hierarchy) reader and writer.

Tolerates CRLF, tabs, blank lines, braces on the name line, position channels on any joint
(they replace that joint's offset for the frame, as Blender's importer does) and any rotation
order (intrinsic, listed order).  With a warning (:class:`~addon.body.errors.InputWarning`):
unknown channels (read and skipped), a repeated joint name (the second gets ``.001``) and
NaN/infinite frame values (held from the frame before).  Counts must be whole numbers,
offsets and the frame time finite; joints nest at most :data:`MAX_DEPTH` deep.
"""

import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import InputError, InputWarning, frame_list, quote, reading, safe_number, whole_number
from .source import (METRES_PER_UNIT, Y_UP_TO_Z_UP, SourceMotion, forward_fill, intrinsic_euler, read_lines,
                     world_axes)

_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_ROTATIONS = {"xrotation": 0, "yrotation": 1, "zrotation": 2}
_POSITIONS = {"xposition": 0, "yposition": 1, "zposition": 2}
MAX_DEPTH = 200
"""How deep JOINTs may nest (a human skeleton needs about 10)."""
_MAX_CHANNELS = 64
_MIN_FRAME_TIME = 1e-6


def read_bvh(path, units="auto", angles="deg", up_axis="y"):
    """Read a BVH file into a :class:`SourceMotion`.

    ``units`` is one of "m", "cm", "mm", "inch" or "auto" (rest skeleton extent up to 3 →
    metres, up to 300 → centimetres, else millimetres).  ``angles`` is "deg" (the BVH
    standard) or "rad".  ``up_axis`` is the file's up axis, "y" (usual) or "z".
    """
    path = Path(path)
    if up_axis.lower() not in ("y", "z"):
        raise InputError(f"up axis must be 'y' or 'z', not {up_axis!r}", source=path, where="up_axis")
    if angles not in ("deg", "rad"):
        raise InputError(f"angles must be 'deg' or 'rad', not {angles!r}", source=path, where="angles")
    with reading(path):
        return _read_bvh(path, read_lines(path), units, angles, up_axis)


def _read_bvh(path, lines, units, angles, up_axis):
    motion_index = next((i for i, line in enumerate(lines) if line.strip().lower() == "motion"), len(lines) - 1)
    tokens = [(token, number) for number, line in enumerate(lines[:motion_index + 1], 1)
              for token in _TOKEN.findall(line)]
    reader = _HierarchyReader(tokens, path, len(lines))
    joints = reader.read()
    frame_count, frame_time, data_start = _read_motion_header(lines, reader.motion_line, path)
    channel_count = sum(len(joint["channels"]) for joint in joints)
    values = _read_frames(lines, data_start, frame_count, channel_count, path)

    offsets = np.array([joint["offset"] for joint in joints])
    parents = np.array([joint["parent"] for joint in joints], dtype=int)
    scale = _metres_per_unit(units, offsets, parents, path)
    to_world = Y_UP_TO_Z_UP if up_axis.lower() == "y" else np.eye(3)
    angle_scale = np.pi / 180.0 if angles == "deg" else 1.0

    frames = len(values)
    local_rotations = np.empty((frames, len(joints), 3, 3))
    local_translations = np.broadcast_to(offsets, (frames,) + offsets.shape).copy()
    column = 0
    for index, joint in enumerate(joints):
        rotation_axes, rotation_columns = [], []
        for name in joint["channels"]:
            if name in _ROTATIONS:
                rotation_axes.append(_ROTATIONS[name])
                rotation_columns.append(column)
            elif name in _POSITIONS:
                local_translations[:, index, _POSITIONS[name]] = values[:, column]
            column += 1
        axes, signs = world_axes(rotation_axes, to_world)
        local_rotations[:, index] = intrinsic_euler(axes, values[:, rotation_columns] * (signs * angle_scale))

    return SourceMotion(
        joint_names=[joint["name"] for joint in joints],
        parents=parents,
        offsets=offsets @ to_world.T * scale,
        rest_rotations=np.broadcast_to(np.eye(3), (len(joints), 3, 3)).copy(),
        local_rotations=local_rotations,
        local_translations=local_translations @ to_world.T * scale,
        fps=_snapped_fps(frame_time),
        source=str(path),
    )


def _snapped_fps(frame_time):
    """1 / frame time, rounded to a whole rate when the file's digits only just miss it."""
    fps = 1.0 / frame_time
    return float(round(fps)) if abs(fps - round(fps)) <= 1e-4 * fps else fps


def _metres_per_unit(units, offsets, parents, path):
    if units != "auto":
        if units not in METRES_PER_UNIT:
            raise InputError(f"units must be 'auto' or one of {sorted(METRES_PER_UNIT)}, not {units!r}",
                             source=path, where="units")
        return METRES_PER_UNIT[units]
    positions = np.zeros_like(offsets)
    for joint, parent in enumerate(parents):
        if parent >= 0:
            positions[joint] = positions[parent] + offsets[joint]
    extent = float(np.max(positions.max(axis=0) - positions.min(axis=0)))
    if extent <= 3.0:
        return 1.0
    return 0.01 if extent <= 300.0 else 0.001


class _HierarchyReader:
    """Walks the HIERARCHY tokens into a list of joints (topological order)."""

    def __init__(self, tokens, path, line_count):
        self.tokens = tokens
        self.position = 0
        self.path = path
        self.line_count = line_count
        self.joints = []
        self.names = set()
        self.renamed = False
        self.motion_line = None

    def read(self):
        self._expect("hierarchy")
        self._expect("root")
        self._joint(parent=-1, depth=0)
        token, line = self._next("MOTION")
        if token.lower() != "motion":
            raise InputError(f"expected MOTION after the hierarchy, found {quote(token)}", source=self.path,
                             where=line)
        self.motion_line = line
        return self.joints

    def _next(self, wanted):
        if self.position >= len(self.tokens):
            raise InputError(f"file ends where {wanted} was expected", source=self.path, where=self.line_count)
        token = self.tokens[self.position]
        self.position += 1
        return token

    def _expect(self, keyword):
        token, line = self._next(keyword.upper())
        if token.lower() != keyword:
            raise InputError(f"expected {keyword.upper()}, found {quote(token)}", source=self.path, where=line)
        return line

    def _number(self, what):
        token, line = self._next(what)
        return safe_number(token, self.path, line, what)

    def _offset(self):
        self._expect("offset")
        return [self._number("offset value") for _ in range(3)]

    def _joint(self, parent, depth):
        name, line = self._next("a joint name")
        if depth > MAX_DEPTH:
            raise InputError(f"joints nest more than {MAX_DEPTH} deep", source=self.path, where=line)
        self._expect("{")
        index = len(self.joints)
        joint = {"name": self._unique(name, line), "parent": parent, "offset": self._offset(), "channels": []}
        self.joints.append(joint)
        self._expect("channels")
        token, line = self._next("channel count")
        count = whole_number(token, self.path, line, "channel count", _MAX_CHANNELS)
        joint["channels"] = [self._next("a channel name")[0].lower() for _ in range(count)]
        unknown = [channel for channel in joint["channels"] if channel not in _ROTATIONS and channel not in _POSITIONS]
        if unknown:
            warnings.warn(f"{self.path}, line {line}: unknown channel {quote(unknown[0])} of joint "
                          f"{quote(name)} read and ignored", InputWarning, stacklevel=2)
        while True:
            token, line = self._next("}")
            keyword = token.lower()
            if keyword == "}":
                return
            if keyword == "joint":
                self._joint(parent=index, depth=depth + 1)
            elif keyword == "end":
                self._end_site(index)
            else:
                raise InputError(f"expected JOINT, End Site or }}, found {quote(token)}", source=self.path,
                                 where=line)

    def _end_site(self, parent):
        self._expect("site")
        token, line = self._next("{")
        if token != "{":  # an optional name after End Site
            self._expect("{")
        self.joints.append({"name": self._unique(self.joints[parent]["name"] + "_end", line, warn=False),
                            "parent": parent, "offset": self._offset(), "channels": []})
        self._expect("}")

    def _unique(self, name, line, warn=True):
        candidate, suffix = name, 1
        while candidate in self.names:
            candidate, suffix = f"{name}.{suffix:03d}", suffix + 1
        if warn and candidate != name and not self.renamed:
            warnings.warn(f"{self.path}, line {line}: joint name {quote(name)} repeated; read as "
                          f"{quote(candidate)} (and any later repeats alike)", InputWarning, stacklevel=3)
        self.renamed |= candidate != name and warn
        self.names.add(candidate)
        return candidate


def _read_motion_header(lines, motion_line, path):
    """Frame count, frame time and the first data line index (0-based) after MOTION."""
    fields = {}
    index = motion_line
    while index < len(lines) and len(fields) < 2:
        line = lines[index].strip()
        index += 1
        if not line:
            continue
        key, _, value = line.partition(":")
        key = " ".join(key.lower().split())
        if key not in ("frames", "frame time"):
            raise InputError(f"expected 'Frames:' and 'Frame Time:', found {quote(line)}", source=path, where=index)
        if key == "frames":
            fields[key] = whole_number(value.strip(), path, index, "Frames")
        else:
            fields[key] = safe_number(value.strip(), path, index, "Frame Time")
            if fields[key] < _MIN_FRAME_TIME:
                raise InputError(f"Frame Time must be at least {_MIN_FRAME_TIME:g} s, not {quote(value.strip())}",
                                 source=path, where=index)
    if len(fields) < 2:
        raise InputError("file ends before 'Frames:' and 'Frame Time:'", source=path, where=len(lines))
    return fields["frames"], fields["frame time"], index


def _read_frames(lines, start, frame_count, channel_count, path):
    """(T, channels) frame values; every non-blank line after the header is one frame."""
    numbers, rows = [], []
    for number in range(start + 1, len(lines) + 1):
        row = lines[number - 1].split()
        if not row:
            continue
        if len(row) != channel_count:
            raise InputError(f"frame has {len(row)} values, the hierarchy has {channel_count} channels",
                             source=path, where=number)
        numbers.append(number)
        rows.append(row)
    if len(rows) < frame_count:
        raise InputError(f"file ends after {len(rows)} of the {frame_count} frames it declares",
                         source=path, where=len(lines))
    try:
        values = np.array(rows, dtype=float).reshape(len(rows), channel_count)
    except ValueError:
        for number, row in zip(numbers, rows):
            for value in row:
                try:
                    float(value)
                except ValueError:
                    raise InputError(f"frame value is not a number: {quote(value)}", source=path,
                                     where=number) from None
        raise
    bad = ~np.isfinite(values)
    if bad.any():
        frames = np.flatnonzero(bad.any(axis=1))
        warnings.warn(f"{path}: {int(bad.sum())} NaN or infinite values in frames {frame_list(frames)} "
                      f"(line {numbers[frames[0]]}); held from the frame before", InputWarning, stacklevel=3)
        values = forward_fill(np.where(bad, np.nan, values))
    return values


_EULER = "ZXY"  # channel order of every joint, intrinsic (BVH convention)


def write_bvh(path, skeleton, poses, bone_lengths=None, fps=30.0, units="m"):
    """Write body-model poses (T×D) as a Y-up BVH, atomically; returns the path.

    The root (6 channels) and every joint with a segment (3 rotation channels, Z X Y,
    degrees) are written whatever their DOF count: each local rotation is taken from the
    FK world rotations.  Leaves are End Sites; offsets are the rest skeleton for
    ``bone_lengths``, in ``units`` ("m", "cm", "mm" or "inch").
    """
    from scipy.spatial.transform import Rotation

    from ..fileio import write_text_atomic

    path = Path(path)
    if units not in METRES_PER_UNIT:
        raise InputError(f"units must be one of {sorted(METRES_PER_UNIT)}, not {units!r}", source=path, where="units")
    if not fps > 0:
        raise InputError(f"fps must be positive, not {fps}", source=path, where="fps")
    poses = skeleton.validate_poses(poses)
    scale = 1.0 / METRES_PER_UNIT[units]
    to_file = Y_UP_TO_Z_UP.T
    rest = skeleton.rest_positions(bone_lengths)
    offsets = rest - np.where(skeleton.parents[:, None] >= 0, rest[np.maximum(skeleton.parents, 0)], 0.0)
    offsets = offsets @ to_file.T * scale
    world = skeleton.forward_kinematics(poses, bone_lengths).bone_transforms[:, :, :3, :3]
    bone = skeleton.bone_of_joint

    lines, columns = ["HIERARCHY"], []

    def joint(j, depth):
        pad = "  " * depth
        x, y, z = offsets[j]
        if not skeleton.children[j]:
            lines.extend([f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET {x:.6f} {y:.6f} {z:.6f}", f"{pad}}}"])
            return
        parent = skeleton.parents[j]
        lines.extend([f"{pad}{'ROOT' if parent < 0 else 'JOINT'} {skeleton.joint_names[j]}", f"{pad}{{",
                      f"{pad}  OFFSET {x:.6f} {y:.6f} {z:.6f}"])
        local = world[:, bone[j]]
        if parent < 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
            columns.append(poses[:, :3] @ to_file.T * scale)
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
            local = np.swapaxes(world[:, bone[parent]], -1, -2) @ local
        with warnings.catch_warnings():  # at gimbal lock any split of the angles is the same rotation
            warnings.simplefilter("ignore", UserWarning)
            columns.append(Rotation.from_matrix(to_file @ local @ to_file.T).as_euler(_EULER, degrees=True))
        for child in skeleton.children[j]:
            joint(child, depth + 1)
        lines.append(f"{pad}}}")

    joint(0, 0)
    lines += ["MOTION", f"Frames: {len(poses)}", f"Frame Time: {1.0 / fps:.10g}"]
    values = np.concatenate(columns, axis=1)
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path
