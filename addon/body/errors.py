"""Readable errors for bad input: every one names the file and the line or field."""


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
