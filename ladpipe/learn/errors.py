"""Errors of the learning stage."""

from __future__ import annotations

from ladpipe.errors import LadpipeError

__all__ = ["ModelUnavailableError"]


class ModelUnavailableError(LadpipeError):
    """A registered model whose implementation cannot be imported (its cell fails, the sweep goes on)."""
