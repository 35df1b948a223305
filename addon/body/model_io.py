"""A safe, versioned file format for trained models: one ``.npz`` without pickles.

Arrays are stored as they are; everything else (settings, class names, the model kind and the
format version) goes into one JSON document inside the archive.  Loading never unpickles, so
a model file from an untrusted source cannot run code.
"""

import json

import numpy as np

from .errors import InputError
from .fileio import atomic_path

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
    try:
        with np.load(path, allow_pickle=False) as data:
            if "__header__" not in data:
                raise InputError("not an Articula model (no header)", source=path)
            header = json.loads(str(data["__header__"]))
            arrays = {k: data[k] for k in data.files if k != "__header__"}
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except (OSError, ValueError) as error:
        raise InputError(f"cannot read the model ({error})", source=path) from None
    if header.get("format") != FORMAT:
        raise InputError("not an Articula model", source=path, where="format")
    if header.get("version", 0) > VERSION:
        raise InputError(f"model format version {header['version']} is newer than this Articula "
                         f"({VERSION})", source=path, where="version")
    if header.get("kind") != kind:
        raise InputError(f"the file holds a {header.get('kind')!r} model, not {kind!r}", source=path, where="kind")
    return header.get("settings", {}), arrays
