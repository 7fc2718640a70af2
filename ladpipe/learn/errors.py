"""Errors of the learning stage."""

from __future__ import annotations

from ladpipe.errors import LadpipeError

__all__ = ["CellsFailedError", "ModelUnavailableError"]


class ModelUnavailableError(LadpipeError):
    """A registered model whose implementation cannot be imported (its cell fails, the sweep goes on)."""


class CellsFailedError(LadpipeError):
    """Cells of the sweep failed and the sweep was not asked to tolerate it (``--allow-failed``)."""
