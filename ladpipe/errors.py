"""The one error family of ladpipe.

Every error a user can cause (bad file, bad argument, bad protocol) is a :class:`LadpipeError`. The CLI prints it
as one line, ``error: <file>: <what> (<fix>)``, and exits 1. Library errors are wrapped at the boundary with
``raise LadpipeError(...) from err`` so no traceback reaches a user.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "DataError",
    "FormatError",
    "LadpipeError",
    "ProtocolError",
    "UsageError",
    "VerificationError",
]


class LadpipeError(Exception):
    """A problem a user can fix: names the file, what is wrong, and how to fix it."""

    def __init__(self, what: str, *, path: str | Path | None = None, fix: str | None = None) -> None:
        self.path = None if path is None else str(path)
        self.what = what
        self.fix = fix
        super().__init__(self.line())

    def line(self) -> str:
        """The one-line message: ``<file>: <what> (<fix>)``."""
        text = self.what if self.path is None else f"{self.path}: {self.what}"
        return text if self.fix is None else f"{text} ({self.fix})"


class UsageError(LadpipeError):
    """A bad argument or option value."""


class FormatError(LadpipeError):
    """A log or file that cannot be read as what it claims to be."""


class ProtocolError(LadpipeError):
    """A protocol file that does not parse or names something that is not there."""


class DataError(LadpipeError):
    """Inputs that parse but cannot make a valid dataset (missing stream, empty session, ...)."""


class VerificationError(LadpipeError):
    """An artifact that fails verification: hash, format version, path, or signature."""
