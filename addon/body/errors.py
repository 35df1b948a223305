"""Readable errors for bad input: every one names the file and the line or field."""

import contextlib


class InputError(ValueError):
    """Bad user input (a malformed file, a mismatch, wrong units).

    ``source`` is the file (or object) at fault, ``where`` the line number or field name.
    ``str(error)`` reads ``"<source>, <where>: <problem>"`` so callers can show it as is.
    """

    def __init__(self, problem, source=None, where=None):
        self.problem = problem
        self.source = None if source is None else str(source)
        self.where = where
        super().__init__(self._message())

    def _message(self):
        prefix = []
        if self.source:
            prefix.append(self.source)
        if self.where is not None:
            prefix.append(f"line {self.where}" if isinstance(self.where, int) else str(self.where))
        return (", ".join(prefix) + ": " if prefix else "") + self.problem


class Stopped(Exception):
    """A long run stopped on request (``should_stop()`` returned True); ``args[0]`` names the run."""


class InputWarning(UserWarning):
    """Bad input that was repaired (values filled, a frame dropped); the message says what and where."""


def quote(text, limit=24):
    """``text`` for a message: at most ``limit`` characters, non-printable ones escaped, quoted."""
    text = str(text)
    shown = "".join(c if c.isprintable() else "?" for c in text[:limit])
    return repr(shown + ("…" if len(text) > limit else ""))


def frame_list(frames, limit=5):
    """``"3, 7, 9"`` or ``"3, 7, 9, 12, 15 … (40 in all)"`` for a message naming frames."""
    frames = [int(frame) for frame in frames]
    shown = ", ".join(map(str, frames[:limit]))
    return shown + (f" … ({len(frames)} in all)" if len(frames) > limit else "")


def safe_number(text, source, where, what="value"):
    """``float(text)``, finite, or an InputError quoting the text."""
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{what} is not a number: {quote(text)}", source=source, where=where) from None
    if value != value or value in (float("inf"), float("-inf")):
        raise InputError(f"{what} must be finite, not {quote(text)}", source=source, where=where)
    return value


def whole_number(text, source, where, what="count", maximum=None):
    """A non-negative whole number written as digits (no sign, no exponent), at most ``maximum``."""
    text = str(text)
    if not (text.isascii() and text.isdigit()):
        raise InputError(f"{what} must be a whole number ≥ 0, not {quote(text)}", source=source, where=where)
    value = int(text[:30])
    if maximum is not None and (len(text) > 30 or value > maximum):
        raise InputError(f"{what} {quote(text)} is over the limit of {maximum}", source=source, where=where)
    return value


@contextlib.contextmanager
def reading(source, *errors):
    """Around a parser: what a damaged file still makes it raise (decoding, nesting, numbers, sizes and
    ``errors``, e.g. ``cv2.error``) becomes an InputError naming ``source``."""
    try:
        yield
    except InputError:
        raise
    except RecursionError:
        raise InputError("nested too deeply", source=source) from None
    except MemoryError:
        raise InputError("declares more data than fits in memory", source=source) from None
    except UnicodeError as error:
        raise InputError(f"not UTF-8 text ({quote(error.reason)})", source=source) from None
    except OSError as error:
        raise InputError(f"cannot read the file ({error.strerror or quote(error, 60)})", source=source) from None
    except (ValueError, TypeError, KeyError, IndexError, LookupError, OverflowError, SystemError, *errors) as error:
        raise InputError(f"damaged file ({type(error).__name__}: {quote(error, 60)})", source=source) from None
