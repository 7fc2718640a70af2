"""The sweep's cache keys: canonical JSON (the runtime's) hashed, the same keys whatever ladpipe version wrote
them, so a rerun reuses every cell whose inputs are unchanged."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ladpipe.learn.cache import digest
from ladpipe.runtime.format import canonical_json


def test_a_key_is_the_canonical_json_hash_it_always_was() -> None:
    obj = ["abc", 1, 2.5, None, {"b": [1, 2], "a": True}, ("t", 3), Path("a/b")]  # a Path: by its str
    assert digest(obj) == "127daaa82bc92f4081afd96ad48ae7f3155625cda266125902a069b5aedc1bdc"
    assert canonical_json({"b": 1, "a": [1.5, "é"]}) == '{"a":[1.5,"é"],"b":1}'.encode()


def test_no_key_hides_a_nan() -> None:
    with pytest.raises(ValueError, match="not JSON compliant"):
        digest([math.nan])
