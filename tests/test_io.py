"""Atomic outputs: a failure inside the block leaves the old file or folder untouched."""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from ladpipe.errors import FormatError
from ladpipe.io import MARKER, atomic_dir, atomic_path, jsonable, sha256_file


def test_atomic_path_keeps_old_on_failure(tmp_path: Path) -> None:
    dest = tmp_path / "out.txt"
    dest.write_text("good")
    with pytest.raises(RuntimeError), atomic_path(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert dest.read_text() == "good"
    assert list(tmp_path.iterdir()) == [dest]


def test_atomic_dir_swaps_on_success(tmp_path: Path) -> None:
    dest = tmp_path / "d"
    with atomic_dir(dest) as tmp:
        (tmp / "old").write_text("x")
    with atomic_dir(dest) as tmp:
        (tmp / "new").write_text("y")
    assert sorted(p.name for p in dest.iterdir()) == [MARKER, "new"]
    with pytest.raises(RuntimeError), atomic_dir(dest) as tmp:
        (tmp / "half").write_text("z")
        raise RuntimeError("boom")
    assert sorted(p.name for p in dest.iterdir()) == [MARKER, "new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_atomic_outputs_have_ordinary_modes(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "f") as tmp:
        tmp.write_text("x")
    with atomic_dir(tmp_path / "d") as tmp:
        (tmp / "g").write_text("y")
    mask = os.umask(0)
    os.umask(mask)
    # exactly what open(..., "w") and mkdir give under this umask (a mode test with & would pass 0o777 too)
    assert stat.S_IMODE((tmp_path / "f").stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o777 & ~mask


def test_jsonable_makes_numpy_and_non_finite_values_plain_json() -> None:
    doc = {1: np.float32(0.5), "n": np.int64(3), "nan": np.float64("nan"), "inf": math.inf,
           "small": np.arange(3), "big": np.zeros((10, 10)), "t": (True, None), "obj": Path("a")}
    out = jsonable(doc)
    assert out == {"1": 0.5, "n": 3, "nan": None, "inf": None, "small": [0, 1, 2], "big": "array[10, 10]",
                   "t": [True, None], "obj": "a"}
    assert type(out["n"]) is int
    json.dumps(out, allow_nan=False)


def test_read_json_reads_and_names_the_file_on_every_failure(tmp_path: Path) -> None:
    from ladpipe.errors import DataError, FormatError
    from ladpipe.io import read_json, write_json

    good = tmp_path / "good.json"
    write_json(good, {"a": [1, 2]})
    assert read_json(good, fix="f") == {"a": [1, 2]}
    missing = tmp_path / "missing.json"
    assert read_json(missing, fix="f", missing_ok=True) is None
    with pytest.raises(DataError, match=r"missing\.json: not found"):
        read_json(missing, fix="f")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json", encoding="utf-8")
    with pytest.raises(FormatError, match=r"bad\.json: not valid JSON.*\(rerun it\)"):
        read_json(bad, fix="rerun it", error=FormatError)
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(DataError, match=r"binary\.json: not UTF-8"):
        read_json(binary, fix="f")
    folder = tmp_path / "folder"
    folder.mkdir()
    with pytest.raises(DataError, match="folder: Is a directory"):
        read_json(folder, fix="f")


def test_sha256_file_hashes_the_file_as_opened_and_refuses_one_that_shrinks(tmp_path: Path) -> None:
    path = tmp_path / "log.bin"
    path.write_bytes(bytes(range(256)) * 10)
    assert sha256_file(path, 100) == sha256_file(path) == hashlib.sha256(path.read_bytes()).hexdigest()
    (tmp_path / "empty").write_bytes(b"")
    assert sha256_file(tmp_path / "empty") == hashlib.sha256(b"").hexdigest()
    calls: list[int] = []

    def truncate_after_the_first_chunk() -> None:
        calls.append(1)
        if len(calls) == 2:
            with path.open("r+b") as fh:
                fh.truncate(150)

    with pytest.raises(FormatError, match=r"log\.bin: shrank from 2560 to 150 bytes while it was hashed"):
        sha256_file(path, 100, before_chunk=truncate_after_the_first_chunk)
