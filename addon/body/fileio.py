"""Safe file input and output.

Outputs go to a temporary file beside the target, then a rename; targets are checked before any
work (:func:`check_output_path`) and write failures (a full disk, a read-only folder) become an
:class:`InputError` naming the path, leaving neither half-written files nor new empty folders.
Archives are read by :func:`load_npz`, which checks every array's declared size before allocating.
"""

import contextlib
import errno
import functools
import os
import shutil
import stat
import tempfile
import tokenize
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .errors import InputError

MAX_ARCHIVE_BYTES = 1 << 30
"""The most an ``.npz`` may unpack to (all arrays together) before :func:`load_npz` refuses it."""


def _existing_ancestor(folder):
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def _check_target(path, folder=False):
    """``path`` if it is absent or of the kind asked for (a folder, or a regular file); else InputError."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        mode = os.stat(path).st_mode if path.exists() else 0
        if folder and not stat.S_ISDIR(mode):
            raise InputError("exists and is not a folder", source=path, where="output")
        if not folder and not stat.S_ISREG(mode):
            raise InputError("exists and is not a regular file (a folder, device or fifo)", source=path,
                             where="output")
    return path


def check_output_path(path, folder=False):
    """Refuse, before any work, an output ``path`` that cannot be written.

    Its folder (or, with ``folder``, the path itself) must exist and be writable or be creatable in a
    writable folder; a file target must be absent or a regular file, never a directory, device or
    fifo.  Raises :class:`InputError` naming the path.
    """
    path = _check_target(path, folder)
    ancestor = _existing_ancestor(path if folder else path.parent)
    if not ancestor.is_dir():
        raise InputError(f"{ancestor} is not a folder", source=path, where="output")
    try:
        with tempfile.TemporaryFile(dir=ancestor):  # proof, where permission bits say nothing (root, /sys)
            pass
    except OSError as error:
        raise InputError(f"cannot write in {ancestor} ({error.strerror or 'read-only'})", source=path,
                         where="output") from None
    return path


def write_failure(error, path):
    """The InputError for an OSError (or an error caused by one, e.g. zipfile's after ENOSPC) met
    writing ``path``; ``None`` when no OSError is behind ``error``."""
    while error is not None and not isinstance(error, OSError):
        error = error.__cause__ or error.__context__
    if error is None:
        return None
    reason = error.strerror or os.strerror(error.errno or errno.EIO)
    return InputError(f"cannot write: {reason}", source=path, where="output")


@contextlib.contextmanager
def new_folders(path):
    """Create the folder ``path`` (and missing parents); on an exception remove those it created."""
    path = Path(path)
    created = []
    folder = path
    while not folder.exists() and folder != folder.parent:
        created.append(folder)
        folder = folder.parent
    try:
        path.mkdir(parents=True, exist_ok=True)
        yield path
    except BaseException:
        for folder in created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty
        raise


@contextlib.contextmanager
def undone_on_failure(folder):
    """Yield the output ``folder`` (created when missing); on an exception, what appeared in it meanwhile
    is removed, and the folder itself when it was made here: a failed run leaves nothing behind."""
    folder = Path(check_output_path(folder, folder=True))
    before = set(os.listdir(folder)) if folder.is_dir() else set()
    with new_folders(folder):  # outermost: the folders it made go once they are empty again
        try:
            yield folder
        except BaseException:
            for name in set(os.listdir(folder)) - before:
                entry = folder / name
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        entry.unlink()
            raise


def leaves_nothing_on_failure(writer):
    """Decorate a ``writer(out_dir, ...)`` so that a failure removes what it wrote (:func:`undone_on_failure`)."""
    @functools.wraps(writer)
    def wrapper(out_dir, *args, **kwargs):
        with undone_on_failure(out_dir):
            return writer(out_dir, *args, **kwargs)
    return wrapper


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    On any exception the temporary file (and any folder made for it) is removed and ``path`` is left
    untouched; an OSError (ENOSPC, EROFS, EACCES…) becomes an InputError naming ``path``.  A target
    that is not a regular file (a device, fifo or folder) is never replaced.
    """
    path = _check_target(path)  # no write probe: mkstemp proves the folder writable, its OSError is named below
    tmp = None
    try:
        with new_folders(path.parent):
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
            os.close(fd)
            tmp = Path(tmp)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; outputs get the usual permissions
            try:
                yield tmp
                _check_target(path)  # it may have become a device or folder meanwhile
                os.replace(tmp, path)
            finally:
                if tmp.exists():
                    tmp.unlink()
    except InputError:
        raise
    except Exception as error:
        failure = write_failure(error, path)
        if failure is None:
            raise
        raise failure from None


def write_text_atomic(path, text):
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _declared_bytes(archive, info, path):
    """Bytes the ``.npy`` member ``info`` declares, read from its header alone."""
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        shape, _, dtype = np.lib.format._read_array_header(member, version, max_header_size=10000)
    if dtype.hasobject:
        raise InputError("holds Python objects (pickles are never loaded)", source=path, where=info.filename)
    return int(np.prod(shape, dtype=object)) * dtype.itemsize


def load_npz(path, max_bytes=MAX_ARCHIVE_BYTES):
    """``{name: array}`` of an ``.npz`` (never unpickling); every array's declared size is checked
    against what the archive holds and ``max_bytes`` before anything is allocated."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            total = 0
            for info in archive.infolist():
                if not info.filename.endswith(".npy"):
                    raise InputError(f"unexpected member {info.filename[:40]!r}", source=path)
                if info.flag_bits & 0x1:  # zipfile would ask for a password
                    raise InputError("encrypted member: not an archive numpy wrote", source=path,
                                     where=info.filename[:-4])
                declared = _declared_bytes(archive, info, path)
                if declared > info.file_size:
                    raise InputError(f"array declares {declared} bytes but holds {info.file_size}", source=path,
                                     where=info.filename[:-4])
                total += declared
                if total > max_bytes:
                    raise InputError(f"arrays exceed {max_bytes >> 20} MiB", source=path, where=info.filename[:-4])
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError,
            zlib.error, SyntaxError, tokenize.TokenError, TypeError, KeyError) as error:
        raise InputError(f"not a readable .npz archive ({type(error).__name__})", source=path) from None
