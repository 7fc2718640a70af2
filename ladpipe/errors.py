"""The one error family of ladpipe.

Every error a user can cause (bad file, bad argument, bad protocol) is a :class:`LadpipeError`. The CLI prints it
as one line, ``error: <file>: <what> (<fix>)``, and exits 1. Library errors are wrapped at the boundary with
``raise LadpipeError(...) from err`` so no traceback reaches a user.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

__all__ = [
    "DataError",
    "FormatError",
    "LadpipeError",
    "ProtocolError",
    "UsageError",
    "VerificationError",
    "os_error",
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


#: Errors of a disk that takes no more bytes: no space, quota, a file-size limit, read-only.
NO_ROOM = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})


def os_error(err: OSError, path: str | Path | None = None) -> LadpipeError:
    """``err`` as one line naming its file (``err``'s own, else ``path``, the output being written), what the
    system said and the fix: a full disk asks for space, a missing file for the path, a denied one for access."""
    name = err.filename if err.filename is not None else path
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    reason = os.strerror(err.errno) if err.errno else text
    if err.errno in NO_ROOM:
        fix = "free space on that disk (or raise the quota) or write the output elsewhere, then rerun"
    elif err.errno == errno.ENOENT:
        fix = "check the path"
    elif err.errno in (errno.EACCES, errno.EPERM):
        fix = "check the file's permissions or choose another path"
    else:
        fix = "check the path and the disk"
    return LadpipeError(reason, path=str(name) if name is not None else "(no file named)", fix=fix)
