"""Values of the wrong kind inside logs and protocols that parse: one line each, never a traceback.

A protocol mapping that uses a text field or a nested message as a number, a scan whose geometry is NaN, a
policy handed numbers it cannot hold: each is one error naming the file and the value (or, for the runtime,
a command that falls back), and nothing half-written.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from ingested_fixture import SessionSpec, key, write_session

from ladpipe.cli import main
from ladpipe.protocol import PIPELINES_DIR


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str], tally: Counter[str]) -> str:
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip()
    tally["tracebacks"] += "Traceback" in err
    assert exc.value.code == 1, err
    assert err.startswith("error: ") and len(err.splitlines()) == 1, err
    tally["clean errors"] += 1
    return err


@pytest.fixture(scope="module")
def ingested(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("values")
    write_session(root / "ing", SessionSpec(name="train-A", seconds=4.0))
    return root / "ing"


def _protocol(tmp_path: Path, **changes: Any) -> Path:
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["alignment"] = {"delay_ms": 0}
    for k, v in changes.items():
        doc["topics"][k] = v
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


MAPPINGS = {
    "text field in arithmetic": ("header.frame_id * 0.5", "'header.frame_id' is a String field, not a number"),
    "text field bare": ("header.frame_id", "header.frame_id is not a number"),
    "nested message bare": ("twist", "twist is not a number"),
    "nested message in arithmetic": ("twist + 1", "'twist' is a Struct"),
    "text field in a function": ("abs(header.frame_id)", "'header.frame_id' is a String field"),
}


@pytest.mark.parametrize("case", list(MAPPINGS))
def test_a_field_that_is_not_a_number_is_one_line(
    case: str, ingested: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    expression, expected = MAPPINGS[case]
    protocol = _protocol(tmp_path, assist_cmd={"topic": "/assist/cmd_vel", "ang": expression})
    out = tmp_path / "synced"
    err = _cli(["sync", "--ingested", str(ingested), "--out", str(out), "--protocol", str(protocol)], capsys, tally)
    assert "assist__cmd_vel.parquet" in err and "assist_ang: " in err and expected in err, err
    assert "rerun `ladpipe ingest`" not in err  # the ingest is fine: the protocol's mapping is what to change
    assert not out.exists()


def _retype_scan(folder: Path, column: str, value: float) -> None:
    """Set one scanner's ``column`` to ``value`` in every row of its ingested table."""
    path = folder / f"{key('/scan_back')}.parquet"
    table = pq.read_table(path)
    i = table.schema.get_field_index(column)
    table = table.set_column(i, column, pa.array([value] * table.num_rows, pa.float32()))
    pq.write_table(table, path)


@pytest.mark.parametrize("column", ["angle_increment", "range_max", "angle_min", "range_min"])
def test_nan_scan_geometry_is_one_line(
    column: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    folder = write_session(tmp_path / "ing", SessionSpec(name="train-A", seconds=4.0))
    _retype_scan(folder, column, float("nan"))
    out = tmp_path / "synced"
    err = _cli(["sync", "--ingested", str(tmp_path / "ing"), "--out", str(out)], capsys, tally)
    assert "scan_back.parquet" in err and column in err and "nan" in err.lower(), err
    assert not out.exists()
