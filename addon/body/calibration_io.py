"""Read and write multi-camera calibrations in the layouts of the common tools.

Every reader returns a :class:`CameraRig` in the project's convention (world -> OpenCV
camera, translations in metres); every writer takes one.  Formats and their units:

``opencv-yaml`` / ``opencv-json``
    A ``cameras`` list, each with ``name``, ``image_width``/``image_height`` (or
    ``image_size``), ``camera_matrix`` (or ``K``), ``distortion_coefficients`` (or
    ``dist_coeffs``, ``D``), ``rvec`` (or a 3x3 ``R``), ``tvec`` (or ``T``); metres.  A file
    without ``cameras`` is one camera as OpenCV's calibration sample writes it; its pose
    defaults to the identity when ``rvec``/``tvec`` are absent.  YAML goes through
    ``cv2.FileStorage``; matrices in JSON are nested lists or FileStorage matrix objects.
``pose2sim``
    ``Calib.toml``: one table per camera with ``name``, ``size`` [w, h], ``matrix``,
    ``distortions`` [k1, k2, p1, p2], ``rotation`` (Rodrigues), ``translation``,
    ``fisheye``; metres.  A non-zero k3 cannot be written.
``anipose``
    ``calibration.toml`` of anipose and FreeMoCap: tables ``cam_0``... with ``name``,
    ``size``, ``matrix``, ``distortions`` (5), ``rotation``, ``translation``.  Translations
    are in the unit of the board's square size: millimetres by default (FreeMoCap always
    uses mm); pass ``units="m"`` for a board measured in metres.
``easymocap``
    ``intri.yml`` (``names``, ``K_<name>``, ``dist_<name>``) and ``extri.yml`` (``names``,
    ``R_<name>`` Rodrigues, ``Rot_<name>``, ``T_<name>``) side by side; metres.  Image size
    comes from ``W_<name>``/``H_<name>`` (written by this module) or, failing them, from twice
    the principal point.
``qualisys``
    ``.qca.txt`` XML exported by QTM; millimetres.  Intrinsics are in sub-pixel units
    (x 64) of the sensor and the image is the ``fov_video`` window (``fov_marker`` when
    absent); ``transform`` holds the camera position and its camera -> world rotation
    (``r11 r12 r13`` is the first column) for a camera looking down -Z with +Y up.  Distortion
    coefficients are dimensionless and read as they stand, undivided (Pose2Sim divides them by
    64; a checkerboard calibration of real Qualisys cameras agrees with the undivided values).
    The camera's ``serial`` is its name; ``viewrotation`` is ignored.
``panoptic``
    ``calibration_<sequence>.json`` of the CMU Panoptic Studio: a ``cameras`` list, each with
    ``name``, ``resolution`` [w, h], ``K``, ``distCoef`` [k1, k2, p1, p2, k3], ``R`` (3x3,
    world -> camera) and ``t`` (3x1); centimetres.  ``type``, ``panel`` and ``node`` are written
    (``hd``, 0, the camera's index) and ignored on reading.

``units`` (a key of :data:`UNITS`) overrides the translation unit of any format.  Without it, a
rig whose cameras stand implausibly far apart or close together for the format's unit
(:data:`PLAUSIBLE_SPREAD`) is refused with a hint to pass the unit (``--calibration-units mm``).

Every failure to read a file, whatever the format, is an :class:`InputError` naming the file and
the field or line; nesting, decoding and numbers are checked before use.

Each format registers once, at the end of its section, as a :class:`CalibrationFormat` in
:data:`FORMATS`: reader, writer, detection, UI label, file name and unit.  Reading, writing,
:func:`detect_format`, the runner's ``--format`` choices and the UI's lists all go through it,
so a new format is one more section here.
"""

import fnmatch
import json
import re
import tomllib
import xml.etree.ElementTree as ElementTree
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from .cameras import Camera, CameraRig
from .errors import InputError, quote, reading
from .fileio import atomic_path, write_text_atomic

UNITS = {"m": ("Metres", 1.0), "cm": ("Centimetres", 1e-2), "mm": ("Millimetres", 1e-3)}  # (label, metres per unit)
_QUALISYS_SUBPIXELS = 64.0
_OPENCV_FROM_QUALISYS_AXES = np.diag([1.0, -1.0, -1.0])
_EASYMOCAP_FILES = ("intri.yml", "extri.yml")
PLAUSIBLE_SPREAD = (0.05, 200.0)
"""Metres the farthest two cameras of a rig (or a camera and the origin) may lie apart."""
_FILESTORAGE_HEADERS = ("%yaml", "<?xml", "<opencv_storage", "{")
_INTEGER_TOKEN = re.compile(r'"[^"\n]*"|(?<![\w.+-])[-+]?\d{10,}(?![\w.])')
_FILESTORAGE_INT_MAX = 2**31 - 1


# ---------------------------------------------------------------- the registry


@dataclass(frozen=True)
class CalibrationFormat:
    """One calibration layout.

    ``read(path, scale)`` returns a :class:`CameraRig` and ``write(path, rig, scale)`` the path
    it wrote (``scale``: metres per file unit).  ``patterns`` are the file names it reads
    (globs, for the UI's file browser).  :func:`detect_format` picks a format with a ``sniff``
    only when ``sniff(path)`` is true (its file name or content is the format's own), and one
    without by ``patterns``.  ``file_name`` is what a writer calls the file by default.
    """

    name: str
    label: str
    file_name: str
    patterns: tuple
    read: Callable
    write: Callable
    sniff: Callable | None = None
    units: str = "m"

    @property
    def suffix(self):
        """The extension of ``file_name`` (``.qca.txt`` has two dots)."""
        return self.file_name[self.file_name.index("."):]


FORMATS = {}


def register_format(calibration_format):
    """Add a :class:`CalibrationFormat` to :data:`FORMATS` (its name must be new)."""
    if calibration_format.name in FORMATS:
        raise ValueError(f"calibration format {calibration_format.name!r} is registered twice")
    FORMATS[calibration_format.name] = calibration_format
    return calibration_format


def _named(path, *patterns):
    return any(fnmatch.fnmatch(Path(path).name.lower(), pattern) for pattern in patterns)


# ---------------------------------------------------------------- field conversion


def _numbers(value, field):
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"expected numbers, got {quote(value)}", where=field) from None


def _size(value):
    size = _numbers(value, "width").ravel()
    if size.shape != (2,):
        raise InputError(f"expected [width, height], got {size.size} values", where="width")
    return size


def _dist(value):
    dist = _numbers(value, "dist").ravel()
    if dist.size == 4:
        return np.append(dist, 0.0)
    if dist.size > 5 and not np.any(dist[5:]):
        return dist[:5]
    if dist.size != 5:
        raise InputError(f"expected 4 or 5 coefficients (k1, k2, p1, p2[, k3]), got {dist.size}", where="dist")
    return dist


def _rotation(value):
    rotation = _numbers(value, "R")
    if rotation.size == 3:
        if not np.all(np.isfinite(rotation)):
            raise InputError("contains NaN or infinite values", where="R")
        return cv2.Rodrigues(rotation.reshape(3, 1))[0]
    if rotation.size == 9:
        return _nearest_rotation(rotation.reshape(3, 3))
    raise InputError(f"expected a Rodrigues vector (3) or a 3x3 matrix, got {rotation.size} values", where="R")


def _nearest_rotation(matrix):
    """The rotation closest to a nearly orthonormal matrix (files print few decimals); others unchanged."""
    if not np.all(np.isfinite(matrix)) or not np.allclose(matrix @ matrix.T, np.eye(3), atol=1e-4):
        return matrix
    u, _, vt = np.linalg.svd(matrix)
    return u @ vt


def _rodrigues(R):
    return cv2.Rodrigues(R)[0].ravel()


def _scale(calibration_format, units, source):
    units = units or calibration_format.units
    if units not in UNITS:
        raise InputError(f"units must be one of {', '.join(map(repr, UNITS))}, got {units!r}", source=source,
                         where="units")
    return UNITS[units][1]


def _camera(source, section, fields, name, size, K, dist, rotation, translation, scale):
    """A Camera from raw file values; errors name ``section.<file field>``."""
    try:
        width, height = _size(size)
        return Camera(str(name), width, height, _numbers(K, "K"), _dist(dist), _rotation(rotation),
                      _numbers(translation, "t").ravel() * scale)
    except InputError as error:
        field = fields.get(error.where, error.where)
        raise InputError(error.problem, source=source, where=f"{section}.{field}" if section else field) from None


def _get(table, key, source, section):
    if not isinstance(table, dict) or key not in table:
        raise InputError(f"missing field {key!r}", source=source, where=f"{section}.{key}")
    return table[key]


def _first(table, keys, source, section):
    """(key, value) of the first of ``keys`` present in ``table``."""
    for key in keys:
        if key in table:
            return key, table[key]
    raise InputError(f"missing field {keys[0]!r} (or {', '.join(map(repr, keys[1:]))})", source=source,
                     where=f"{section}.{keys[0]}")


def _rig(cameras, source):
    try:
        return CameraRig(cameras)
    except InputError as error:
        raise InputError(error.problem, source=source, where=error.where) from None


# ---------------------------------------------------------------- OpenCV YAML / JSON


def _from_node(node, path):
    """Plain Python (dicts, lists, numbers, strings, arrays) of a cv2.FileNode."""
    if node.isMap():
        keys = node.keys()
        if {"rows", "cols", "data"} <= set(keys):
            rows, cols, data = (node.getNode(key) for key in ("rows", "cols", "data"))
            if not (rows.isInt() and cols.isInt() and data.isSeq() and rows.real() * cols.real() == data.size()):
                raise InputError("a matrix's data does not match its rows and cols", source=path,
                                 where=node.name() or "matrix")  # checked before cv2 allocates rows × cols
            try:
                return node.mat()
            except cv2.error:
                raise InputError("not a readable matrix", source=path, where=node.name() or "matrix") from None
        return {key: _from_node(node.getNode(key), path) for key in keys}
    if node.isSeq():
        return [_from_node(node.at(index), path) for index in range(node.size())]
    if node.isString():
        return node.string()
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return node.real()
    return None


def _check_filestorage_integers(path):
    """Refuse an integer beyond 32 bits: OpenCV's FileStorage keeps it as a corrupt node whose reading
    allocates without bound (found by scripts/fuzz.py: a 24-digit image_height took 12 GiB)."""
    text = Path(path).read_bytes().decode("utf-8", errors="replace")
    for match in _INTEGER_TOKEN.finditer(text):
        token = match.group()
        if not token.startswith('"') and abs(int(token)) > _FILESTORAGE_INT_MAX:
            raise InputError(f"integer {quote(token, 16)} is beyond the 32-bit range OpenCV reads (write it as a "
                             "real number, e.g. with a decimal point)", source=path,
                             where=text.count("\n", 0, match.start()) + 1)


def _read_filestorage(path):
    with open(path, "rb") as fh:
        head = fh.read(64).decode("utf-8", errors="replace").lstrip("\ufeff \t\r\n").lower()
    if not head.startswith(_FILESTORAGE_HEADERS):
        raise InputError("not an OpenCV FileStorage file (expected a '%YAML:1.0' or '<?xml' header)"
                         if head else "empty file", source=path, where=1)
    _check_filestorage_integers(path)
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as error:
        reason = getattr(error, "err", None) or "a syntax error"
        raise InputError(f"not a readable OpenCV FileStorage file ({quote(reason, 60)})", source=path) from None
    try:
        if not storage.isOpened():
            raise InputError("not a readable OpenCV FileStorage file", source=path)
        return _from_node(storage.root(), path)
    finally:
        storage.release()


def _json_matrices(value, path, where="top level"):
    """FileStorage-style JSON matrices ({rows, cols, data}) as arrays, recursively."""
    if isinstance(value, dict):
        if {"rows", "cols", "data"} <= set(value):
            rows, cols = value["rows"], value["cols"]
            data = _numbers(value["data"], where).ravel() if isinstance(value["data"], list) else None
            if not (isinstance(rows, int) and isinstance(cols, int) and data is not None and data.size == rows * cols):
                raise InputError("a matrix's data does not match its rows and cols", source=path, where=where)
            return data.reshape(rows, cols)
        return {key: _json_matrices(item, path, key) for key, item in value.items()}
    if isinstance(value, list):
        return [_json_matrices(item, path, f"{where}[{index}]") for index, item in enumerate(value)]
    return value


def _read_json(path):
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise InputError(f"not UTF-8 text (byte {error.start})", source=path) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise InputError(f"invalid JSON: {error.msg}", source=path, where=error.lineno) from None
    except RecursionError:
        raise InputError("invalid JSON: nested too deeply", source=path) from None
    try:
        return _json_matrices(data, path)
    except InputError as error:
        raise InputError(error.problem, source=path, where=error.where) from None


def _opencv_camera(entry, source, section, scale, pose_optional):
    if not isinstance(entry, dict):
        raise InputError("expected a map of camera fields", source=source, where=section)
    fields = {}
    if "image_size" in entry:
        size = entry["image_size"]
        fields["width"] = fields["height"] = "image_size"
    else:
        size = [_get(entry, "image_width", source, section), _get(entry, "image_height", source, section)]
        fields["width"], fields["height"] = "image_width", "image_height"
    fields["K"], K = _first(entry, ("camera_matrix", "K"), source, section)
    fields["dist"], dist = _first(entry, ("distortion_coefficients", "dist_coeffs", "D"), source, section)
    if pose_optional and not {"rvec", "R", "tvec", "T"} & set(entry):
        rotation, translation = np.eye(3), np.zeros(3)
    else:
        fields["R"], rotation = _first(entry, ("rvec", "R"), source, section)
        fields["t"], translation = _first(entry, ("tvec", "T"), source, section)
    name = entry.get("name", section)
    return _camera(source, section, fields, name, size, K, dist, rotation, translation, scale)


def _read_opencv(path, data, scale):
    if not isinstance(data, dict):
        raise InputError("expected a map at the top level", source=path)
    if "cameras" not in data:
        return _rig([_opencv_camera(data, path, data.get("name", Path(path).stem), scale, True)], path)
    entries = data["cameras"]
    if not isinstance(entries, list) or not entries:
        raise InputError("expected a non-empty list of cameras", source=path, where="cameras")
    return _rig([_opencv_camera(entry, path, f"cameras[{index}]", scale, False)
                 for index, entry in enumerate(entries)], path)


def _write_opencv_yaml(path, rig, scale):
    with atomic_path(path) as tmp:
        storage = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        storage.startWriteStruct("cameras", cv2.FileNode_SEQ)
        for camera in rig:
            storage.startWriteStruct("", cv2.FileNode_MAP)
            storage.write("name", camera.name)
            storage.write("image_width", camera.width)
            storage.write("image_height", camera.height)
            storage.write("camera_matrix", camera.K)
            storage.write("distortion_coefficients", camera.dist.reshape(1, 5))
            storage.write("rvec", _rodrigues(camera.R).reshape(3, 1))
            storage.write("tvec", (camera.t / scale).reshape(3, 1))
            storage.endWriteStruct()
        storage.endWriteStruct()
        storage.release()
    return path


def _write_opencv_json(path, rig, scale):
    cameras = [{"name": camera.name, "image_size": [camera.width, camera.height],
                "camera_matrix": camera.K.tolist(), "distortion_coefficients": camera.dist.tolist(),
                "rvec": _rodrigues(camera.R).tolist(), "tvec": (camera.t / scale).tolist()} for camera in rig]
    write_text_atomic(path, json.dumps({"cameras": cameras}, indent=2) + "\n")
    return path


register_format(CalibrationFormat(
    "opencv-yaml", "OpenCV YAML", "calibration.yml", ("*.yml", "*.yaml", "*.xml"),
    lambda path, scale: _read_opencv(path, _read_filestorage(path), scale), _write_opencv_yaml))
register_format(CalibrationFormat(
    "opencv-json", "OpenCV JSON", "calibration.json", ("*.json",),
    lambda path, scale: _read_opencv(path, _read_json(path), scale), _write_opencv_json))


# ---------------------------------------------------------------- TOML: Pose2Sim, anipose

_TOML_FIELDS = {"width": "size", "height": "size", "K": "matrix", "dist": "distortions", "R": "rotation",
                "t": "translation"}


def _read_toml_tables(path):
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except UnicodeDecodeError as error:
        raise InputError(f"not UTF-8 text (byte {error.start})", source=path) from None
    except RecursionError:
        raise InputError("invalid TOML: nested too deeply", source=path) from None
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"invalid TOML: {quote(error, 80)}", source=path) from None
    tables = {key: value for key, value in data.items() if key != "metadata"}
    if not tables:
        raise InputError("no camera tables", source=path)
    for key, value in tables.items():
        if not isinstance(value, dict):
            raise InputError("expected a table of camera fields", source=path, where=quote(key))
    return tables


def _read_toml(path, scale):
    cameras = []
    for section, table in _read_toml_tables(path).items():
        if table.get("fisheye", False):
            raise InputError("fisheye cameras are not supported", source=path, where=f"{section}.fisheye")
        values = [_get(table, key, path, section) for key in ("size", "matrix", "distortions", "rotation",
                                                               "translation")]
        cameras.append(_camera(path, section, _TOML_FIELDS, table.get("name", section), *values, scale))
    return _rig(cameras, path)


def _toml_camera(camera, scale, dist):
    return {"name": camera.name, "size": [camera.width, camera.height], "matrix": camera.K.tolist(),
            "distortions": dist, "rotation": _rodrigues(camera.R).tolist(),
            "translation": (camera.t / scale).tolist()}


def _write_pose2sim(path, rig, scale):
    tables = {}
    for camera in rig:
        if camera.dist[4] != 0:
            raise InputError(f"Pose2Sim stores k1, k2, p1, p2 only; k3 = {camera.dist[4]} would be lost",
                             source=path, where=f"{camera.name}.distortions")
        tables[camera.name] = {**_toml_camera(camera, scale, camera.dist[:4].tolist()), "fisheye": False}
    tables["metadata"] = {"adjusted": False, "error": 0.0}
    write_text_atomic(path, tomli_w.dumps(tables))
    return path


def _write_anipose(path, rig, scale):
    tables = {f"cam_{index}": _toml_camera(camera, scale, camera.dist.tolist()) for index, camera in enumerate(rig)}
    tables["metadata"] = {"adjusted": False, "error": 0.0}
    write_text_atomic(path, tomli_w.dumps(tables))
    return path


register_format(CalibrationFormat(
    "pose2sim", "Pose2Sim", "calibration.toml", ("*.toml",), _read_toml, _write_pose2sim,
    sniff=lambda path: _named(path, "*.toml") and any("fisheye" in t for t in _read_toml_tables(path).values())))
register_format(CalibrationFormat(
    "anipose", "anipose / FreeMoCap", "calibration.toml", ("*.toml",), _read_toml, _write_anipose, units="mm"))


# ---------------------------------------------------------------- EasyMocap intri.yml + extri.yml


def _easymocap_paths(path):
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    return folder / _EASYMOCAP_FILES[0], folder / _EASYMOCAP_FILES[1]


def _easymocap_names(data, path):
    names = _get(data, "names", path, "names") if isinstance(data, dict) else None
    if not isinstance(names, list) or not names:
        raise InputError("expected a non-empty list of camera names", source=path, where="names")
    return [str(name) for name in names]


def _read_easymocap(path, scale):
    intri_path, extri_path = _easymocap_paths(path)
    for required in (intri_path, extri_path):
        if not required.is_file():
            raise InputError(f"EasyMocap calibration needs {required.name} beside it", source=required)
    intri, extri = _read_filestorage(intri_path), _read_filestorage(extri_path)
    names, extri_names = _easymocap_names(intri, intri_path), _easymocap_names(extri, extri_path)
    if sorted(names) != sorted(extri_names):
        raise InputError(f"{intri_path.name} lists {len(names)} cameras ({', '.join(names)}) but "
                         f"{extri_path.name} lists {len(extri_names)} ({', '.join(extri_names)})",
                         source=extri_path, where="names")
    cameras = []
    for name in names:
        K = _get(intri, f"K_{name}", intri_path, name)
        dist = _get(intri, f"dist_{name}", intri_path, name)
        translation = _get(extri, f"T_{name}", extri_path, name)
        if f"R_{name}" in extri:
            rotation, rotation_field = extri[f"R_{name}"], f"R_{name}"
        else:
            rotation, rotation_field = _get(extri, f"Rot_{name}", extri_path, name), f"Rot_{name}"
        if f"W_{name}" in intri and f"H_{name}" in intri:
            size = [intri[f"W_{name}"], intri[f"H_{name}"]]
        elif isinstance(K, np.ndarray) and K.shape == (3, 3):
            size = [round(2 * K[0, 2] + 1), round(2 * K[1, 2] + 1)]
        else:
            raise InputError("expected a 3x3 opencv-matrix", source=intri_path, where=f"K_{name}")
        fields = {"width": f"W_{name}", "height": f"H_{name}", "K": f"K_{name}", "dist": f"dist_{name}",
                  "R": rotation_field, "t": f"T_{name}"}
        try:
            cameras.append(_camera(intri_path, None, fields, name, size, K, dist, rotation, translation, scale))
        except InputError as error:
            if error.where in (rotation_field, f"T_{name}"):
                raise InputError(error.problem, source=extri_path, where=error.where) from None
            raise
    return _rig(cameras, intri_path)


def _write_easymocap(path, rig, scale):
    intri_path, extri_path = _easymocap_paths(path)
    with atomic_path(intri_path) as intri_tmp, atomic_path(extri_path) as extri_tmp:
        intri = cv2.FileStorage(str(intri_tmp), cv2.FILE_STORAGE_WRITE)
        extri = cv2.FileStorage(str(extri_tmp), cv2.FILE_STORAGE_WRITE)
        for storage in (intri, extri):
            storage.startWriteStruct("names", cv2.FileNode_SEQ)
            for camera in rig:
                storage.write("", camera.name)
            storage.endWriteStruct()
        for camera in rig:
            intri.write(f"K_{camera.name}", camera.K)
            intri.write(f"dist_{camera.name}", camera.dist.reshape(1, 5))
            intri.write(f"W_{camera.name}", camera.width)
            intri.write(f"H_{camera.name}", camera.height)
            extri.write(f"R_{camera.name}", _rodrigues(camera.R).reshape(3, 1))
            extri.write(f"Rot_{camera.name}", camera.R)
            extri.write(f"T_{camera.name}", (camera.t / scale).reshape(3, 1))
        intri.release()
        extri.release()
    return intri_path


def _is_easymocap(path):
    path = Path(path)
    if path.is_dir() or _named(path, "intri.y*ml", "extri.y*ml"):
        return True
    if not _named(path, "*.yml", "*.yaml", "*.xml"):
        return False
    data = _read_filestorage(path)
    return isinstance(data, dict) and "names" in data and "cameras" not in data


register_format(CalibrationFormat(
    "easymocap", "EasyMocap", "intri.yml", ("*.yml", "*.yaml"), _read_easymocap, _write_easymocap,
    sniff=_is_easymocap))


# ---------------------------------------------------------------- Qualisys .qca.txt

_QUALISYS_FIELDS = {"width": "fov_video", "height": "fov_video", "K": "intrinsic", "dist": "intrinsic",
                    "R": "transform", "t": "transform"}


def _attributes(element, names, source, where):
    values = []
    for name in names:
        text = element.get(name)
        if text is None:
            raise InputError(f"missing attribute {name!r}", source=source, where=f"{where}.{name}")
        try:
            values.append(float(text))
        except ValueError:
            raise InputError(f"expected a number, got {quote(text)}", source=source, where=f"{where}.{name}") from None
    return values


def _child(element, tags, source, where):
    for tag in tags:
        child = element.find(tag)
        if child is not None:
            return child
    raise InputError(f"missing element <{tags[0]}>", source=source, where=f"{where}.{tags[0]}")


def _read_qualisys(path, scale):
    try:
        root = ElementTree.parse(path).getroot()
    except ElementTree.ParseError as error:
        raise InputError(f"invalid XML: {quote(error, 60)}", source=path, where=error.position[0]) from None
    except LookupError as error:
        raise InputError(f"invalid XML: unknown encoding ({quote(error, 40)})", source=path, where=1) from None
    calibration = root if root.tag == "calibration" else root.find(".//calibration")
    elements = [] if calibration is None else calibration.findall("cameras/camera")
    if not elements:
        raise InputError("no <calibration><cameras><camera> elements", source=path, where="cameras")
    cameras = []
    for index, element in enumerate(elements):
        name = (element.get("serial") or f"camera_{index}")[:64]
        fov = _child(element, ("fov_video", "fov_marker"), path, name)
        left, top, right, bottom = _attributes(fov, ("left", "top", "right", "bottom"), path, f"{name}.{fov.tag}")
        intrinsic = _child(element, ("intrinsic",), path, name)
        fu, fv, cu, cv, skew = (value / _QUALISYS_SUBPIXELS for value in _attributes(
            intrinsic, ("focalLengthU", "focalLengthV", "centerPointU", "centerPointV", "skew"), path,
            f"{name}.intrinsic"))
        k1, k2, k3, p1, p2 = _attributes(intrinsic, ("radialDistortion1", "radialDistortion2", "radialDistortion3",
                                                     "tangentalDistortion1", "tangentalDistortion2"), path,
                                         f"{name}.intrinsic")
        transform = _child(element, ("transform",), path, name)
        position = _attributes(transform, ("x", "y", "z"), path, f"{name}.transform")
        world_to_camera = np.reshape(_attributes(transform, [f"r{i}{j}" for i in "123" for j in "123"], path,
                                                 f"{name}.transform"), (3, 3))
        R = _OPENCV_FROM_QUALISYS_AXES @ world_to_camera
        K = [[fu, skew, cu - left], [0.0, fv, cv - top], [0.0, 0.0, 1.0]]
        cameras.append(_camera(path, name, _QUALISYS_FIELDS, name, [right - left + 1, bottom - top + 1], K,
                               [k1, k2, p1, p2, k3], R, -R @ np.array(position) * scale, 1.0))
    return _rig(cameras, path)


def _write_qualisys(path, rig, scale):
    root = ElementTree.Element("calibration", source="articula", type="regular")
    cameras = ElementTree.SubElement(root, "cameras")
    for camera in rig:
        element = ElementTree.SubElement(cameras, "camera", {"active": "1", "calibrated": "true",
                                                             "avg-residual": "0", "serial": camera.name,
                                                             "model": "none", "viewrotation": "0"})
        window = {"left": "0", "top": "0", "right": str(camera.width - 1), "bottom": str(camera.height - 1)}
        for tag in ("fov_marker", "fov_marker_max", "fov_video", "fov_video_max"):
            ElementTree.SubElement(element, tag, window)
        world_to_camera = _OPENCV_FROM_QUALISYS_AXES @ camera.R
        position = camera.center / scale
        transform = {axis: repr(float(value)) for axis, value in zip("xyz", position)}
        transform.update({f"r{i + 1}{j + 1}": repr(float(world_to_camera[i, j])) for i in range(3) for j in range(3)})
        ElementTree.SubElement(element, "transform", transform)
        subpixels = {"focalLengthU": camera.K[0, 0], "focalLengthV": camera.K[1, 1],
                     "centerPointU": camera.K[0, 2], "centerPointV": camera.K[1, 2]}
        k1, k2, p1, p2, k3 = camera.dist
        intrinsic = {"sensorMinU": "0", "sensorMaxU": str(camera.width * 64 - 1), "sensorMinV": "0",
                     "sensorMaxV": str(camera.height * 64 - 1),
                     **{key: repr(float(value * _QUALISYS_SUBPIXELS)) for key, value in subpixels.items()},
                     "skew": "0", "radialDistortion1": repr(float(k1)), "radialDistortion2": repr(float(k2)),
                     "radialDistortion3": repr(float(k3)), "tangentalDistortion1": repr(float(p1)),
                     "tangentalDistortion2": repr(float(p2))}
        ElementTree.SubElement(element, "intrinsic", intrinsic)
    ElementTree.indent(root)
    write_text_atomic(path, '<?xml version="1.0" encoding="UTF-8"?>\n' + ElementTree.tostring(root, "unicode") + "\n")
    return path


register_format(CalibrationFormat(
    "qualisys", "Qualisys", "calibration.qca.txt", ("*.qca.txt", "*.qca", "*.xml"), _read_qualisys, _write_qualisys,
    sniff=lambda path: _named(path, "*.qca.txt", "*.qca") or (
        _named(path, "*.xml") and "<calibration" in Path(path).read_text(errors="replace")), units="mm"))


# ---------------------------------------------------------------- CMU Panoptic Studio JSON

_PANOPTIC_FIELDS = {"width": "resolution", "height": "resolution", "K": "K", "dist": "distCoef", "R": "R", "t": "t"}


def _panoptic_cameras(path):
    data = _read_json(path)
    entries = data.get("cameras") if isinstance(data, dict) else None
    if not isinstance(entries, list) or not entries:
        raise InputError("expected a non-empty list of cameras", source=path, where="cameras")
    return entries


def _read_panoptic(path, scale):
    cameras = []
    for index, entry in enumerate(_panoptic_cameras(path)):
        section = f"cameras[{index}]"
        values = [_get(entry, key, path, section) for key in ("resolution", "K", "distCoef", "R", "t")]
        cameras.append(_camera(path, section, _PANOPTIC_FIELDS, entry.get("name", section), *values, scale))
    return _rig(cameras, path)


def _write_panoptic(path, rig, scale):
    cameras = [{"name": camera.name, "type": "hd", "resolution": [camera.width, camera.height], "panel": 0,
                "node": index, "K": camera.K.tolist(), "distCoef": camera.dist.tolist(), "R": camera.R.tolist(),
                "t": (camera.t / scale).reshape(3, 1).tolist()} for index, camera in enumerate(rig)]
    write_text_atomic(path, json.dumps({"calibDataSource": "articula", "cameras": cameras}, indent=2) + "\n")
    return path


register_format(CalibrationFormat(
    "panoptic", "CMU Panoptic", "calibration.json", ("*.json",), _read_panoptic, _write_panoptic,
    sniff=lambda path: _named(path, "*.json") and any(
        isinstance(entry, dict) and "distCoef" in entry for entry in _panoptic_cameras(path)), units="cm"))


# ---------------------------------------------------------------- entry points


def detect_format(path):
    """The calibration format of ``path``: the first whose sniff claims it, else the first by file name."""
    path = Path(path)
    for calibration_format in FORMATS.values():
        if calibration_format.sniff is not None:
            try:
                with reading(path, cv2.error):
                    if calibration_format.sniff(path):
                        return calibration_format.name
            except InputError:
                continue
    for calibration_format in FORMATS.values():
        if calibration_format.sniff is None and _named(path, *calibration_format.patterns):
            return calibration_format.name
    raise InputError(f"cannot tell the calibration format from the name; pass one of {', '.join(FORMATS)}",
                     source=path, where="format")


def _format(format, path):
    if format not in FORMATS:
        raise InputError(f"unknown format {format!r}; expected one of {', '.join(FORMATS)}", source=path,
                         where="format")
    return FORMATS[format]


def read_calibration(path, format=None, units=None):
    """The :class:`CameraRig` stored at ``path`` (a file, or the folder of EasyMocap's pair)."""
    path = Path(path)
    if not path.exists():
        raise InputError("file not found", source=path)
    calibration_format = _format(format or detect_format(path), path)
    with reading(path, cv2.error):
        rig = calibration_format.read(path, _scale(calibration_format, units, path))
    if units is None:
        _check_spread(rig, calibration_format, path)
    return rig


def _check_spread(rig, calibration_format, path):
    """Refuse a rig whose size is implausible in the format's unit (e.g. millimetres read as metres)."""
    centres = np.array([camera.center for camera in rig])
    points = np.vstack([centres, np.zeros(3)])
    spread = float(np.max(np.linalg.norm(points[:, None] - points[None], axis=-1)))
    low, high = PLAUSIBLE_SPREAD
    if spread > high or (len(rig) > 1 and 0 < spread < low):
        metres_per_unit = UNITS[calibration_format.units][1]
        typical = np.sqrt(low * high)
        fits = sorted((abs(np.log(spread * scale / metres_per_unit / typical)), unit) for unit, (_, scale) in UNITS.items()
                      if low <= spread * scale / metres_per_unit <= high and unit != calibration_format.units)
        hint = f"pass --calibration-units {fits[0][1]}" if fits else "check the translations"
        raise InputError(f"cameras {spread:.3g} m apart read as {UNITS[calibration_format.units][0].lower()}: "
                         f"implausible; {hint} (or --calibration-units {calibration_format.units} to keep them)",
                         source=path, where="units")


def write_calibration(path, rig, format, units=None):
    """Write ``rig`` to ``path`` in ``format``; returns the file written (EasyMocap: ``intri.yml``,
    beside ``extri.yml``, in the folder of ``path``)."""
    calibration_format = _format(format, path)
    return calibration_format.write(Path(path), rig, _scale(calibration_format, units, path))
