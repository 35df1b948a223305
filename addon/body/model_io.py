"""A safe, versioned file format for trained models: one ``.npz`` without pickles.

Arrays are stored as they are; everything else (settings, class names, the model kind and the
format version) goes into one JSON document inside the archive.  Loading never unpickles, so
a model file from an untrusted source cannot run code.
"""

import json

import numpy as np

from .errors import InputError, quote
from .fileio import atomic_path, load_npz

FORMAT = "articula-model"
VERSION = 1


def save_model(path, kind, settings, arrays):
    """Write ``arrays`` (name → ndarray) and JSON ``settings`` as a model of ``kind``."""
    header = {"format": FORMAT, "version": VERSION, "kind": kind, "settings": settings}
    for name, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise InputError(f"array {name!r} holds Python objects; store numbers or strings", source=path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, __header__=np.array(json.dumps(header)),
                                **{k: np.asarray(v) for k, v in arrays.items()})
    return path


def load_model(path, kind):
    """Read a model of ``kind``: returns ``(settings, arrays)``; errors name the file and field."""
    arrays = load_npz(path)
    if "__header__" not in arrays:
        raise InputError("not an Articula model (no header)", source=path)
    try:
        header = json.loads(str(arrays.pop("__header__")))
    except (ValueError, RecursionError):
        raise InputError("the model header is not valid JSON", source=path, where="__header__") from None
    if not isinstance(header, dict):
        raise InputError("the model header is not a JSON object", source=path, where="__header__")
    if header.get("format") != FORMAT:
        raise InputError("not an Articula model", source=path, where="format")
    version = header.get("version", 0)
    if not isinstance(version, int):
        raise InputError(f"version must be a whole number, not {quote(version)}", source=path, where="version")
    if version > VERSION:
        raise InputError(f"model format version {version} is newer than this Articula ({VERSION})",
                         source=path, where="version")
    if header.get("kind") != kind:
        raise InputError(f"the file holds a {quote(header.get('kind'))} model, not {kind!r}", source=path,
                         where="kind")
    settings = header.get("settings", {})
    if not isinstance(settings, dict):
        raise InputError("settings must be a JSON object", source=path, where="settings")
    return settings, arrays
