"""Fixtures of the learning tests: a tiny Dataset each, and one thread as in the sweep's workers."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from ladpipe.dataset.model import Dataset
from ladpipe.learn.threads import single_thread
from tests.helpers.datasets import make_dataset


@pytest.fixture
def dataset() -> Dataset:
    return make_dataset()


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """As in the sweep's workers: OpenMP spinning on a shared 2-core machine makes boosting 10x slower."""
    with single_thread():
        yield
