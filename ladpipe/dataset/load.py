"""Reading a dataset folder back, validated: format version, file hash, columns, sessions table."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from ladpipe.dataset.layout import DATA_FILE, FORMAT, FORMAT_VERSION, INFO_FILE, SESSIONS_FILE, STATS_FILE
from ladpipe.dataset.model import Dataset
from ladpipe.errors import DataError, FormatError, ProtocolError, VerificationError
from ladpipe.io import read_json, sha256_file
from ladpipe.protocol import Protocol, load_protocol
from ladpipe.runtime.features import FeatureSpec, feature_matrix

__all__ = ["dataset_protocol", "load_dataset", "read_dataset_json"]

_INFO_KEYS = (
    "format",
    "format_version",
    "feature_spec",
    "feature_names",
    "n_scan",
    "target_names",
    "dataset_hash",
    "rows",
    "split",
)


def read_dataset_json(path: Path) -> Any:
    """One of a dataset's JSON files (``info.json``, ``stats.json``, ``sessions.json``): a missing or broken
    one is a :class:`FormatError` whose fix is to rebuild the dataset."""
    return read_json(path, fix="rebuild with `ladpipe dataset`", error=FormatError)


def dataset_protocol(dataset_dir: Path, info: Mapping[str, Any], spec: str | Path | None = None) -> Protocol:
    """The protocol the dataset in ``dataset_dir`` was built with: ``spec`` (``--protocol``: a name in
    ``pipelines/`` or a file), else the one its ``info.json`` names, looked up in ``pipelines/``. Either must be
    the one it was built with (name and version), so a stage after the dataset needs no protocol of its own
    and cannot be handed another."""
    built = info.get("protocol") or {}
    name = spec if spec is not None else built.get("name")
    if name is None:
        raise DataError("info.json names no protocol", path=dataset_dir,
                        fix="pass --protocol with the protocol the dataset was built with")
    try:
        protocol = load_protocol(name)
    except ProtocolError as err:
        if spec is not None:
            raise
        raise DataError(f"the dataset's protocol {name!r} is not among ladpipe's pipelines/", path=dataset_dir,
                        fix="pass --protocol with the protocol file the dataset was built with") from err
    if (protocol.name, protocol.version) != (built.get("name"), built.get("version")):
        raise DataError(
            f"the dataset was built with protocol {built.get('name')!r} version {built.get('version')!r}, not "
            f"{protocol.name!r} version {protocol.version!r}", path=dataset_dir,
            fix="pass --protocol with the protocol file the dataset was built with")
    return protocol


def _validate_info(info: Any, path: Path) -> dict[str, Any]:
    if not isinstance(info, dict):
        raise FormatError("info.json is not an object", path=path, fix="rebuild with `ladpipe dataset`")
    if info.get("format") != FORMAT:
        raise FormatError(
            f"not a ladpipe dataset (format {info.get('format')!r})",
            path=path,
            fix="point at a folder written by `ladpipe dataset`",
        )
    if info.get("format_version") != FORMAT_VERSION:
        raise FormatError(
            f"unknown dataset format version {info.get('format_version')!r} (this ladpipe reads "
            f"version {FORMAT_VERSION})",
            path=path,
            fix="rebuild with this `ladpipe dataset`",
        )
    missing = [k for k in _INFO_KEYS if k not in info]
    if missing:
        raise FormatError(
            f"info.json lacks {', '.join(missing)}", path=path, fix="rebuild with `ladpipe dataset`"
        )
    return info


def load_dataset(path: str | Path) -> Dataset:
    """The dataset in ``path`` as a :class:`Dataset` (X in protocol feature order, scan bins first), its
    table checked against the hash in ``info.json``::

        from ladpipe.dataset import load_dataset
        ds = load_dataset("data/dataset")
        print(ds.X.shape, ds.feature_names[-3:], ds.target_names)
    """
    path = Path(path)
    info = _validate_info(read_dataset_json(path / INFO_FILE), path / INFO_FILE)
    data_path = path / str(info.get("data_file", DATA_FILE))
    if not data_path.is_file():
        raise FormatError("dataset table is missing", path=data_path, fix="rebuild with `ladpipe dataset`")
    if sha256_file(data_path) != info["dataset_hash"]:
        raise VerificationError(
            "dataset table does not match the hash in info.json (changed or corrupt)",
            path=data_path,
            fix="rebuild with `ladpipe dataset`",
        )
    read_dataset_json(path / STATS_FILE)
    sessions = read_dataset_json(path / SESSIONS_FILE)
    spec = FeatureSpec.from_dict(info["feature_spec"])
    if list(spec.names) != list(info["feature_names"]) or spec.n_scan != info["n_scan"]:
        raise FormatError(
            "feature spec and feature names disagree",
            path=path / INFO_FILE,
            fix="rebuild with `ladpipe dataset`",
        )
    frame = _read_table(data_path)
    targets = tuple(str(t) for t in info["target_names"])
    need = [
        "t_ns",
        "session",
        "course",
        "track",
        "lap",
        "split",
        "weight",
        "help",
        "fold",
        *(["scan"] if spec.scan else []),
        *spec.scalars,
        *targets,
    ]
    missing = [c for c in need if c not in frame.columns]
    if missing or frame.height != info["rows"]:
        raise FormatError(
            f"dataset table lacks {missing} or has {frame.height} rows, info.json says {info['rows']}",
            path=data_path,
            fix="rebuild with `ladpipe dataset`",
        )
    _check_sessions(sessions, frame, path / SESSIONS_FILE)
    steady = _training_delay_table(path, info, frame.columns)
    other = None if steady is None else _dataset(steady, spec, targets, info)
    return _dataset(frame, spec, targets, info, test_training_delay=other)


def _read_table(path: Path) -> pl.DataFrame:
    """A dataset table as a polars frame; one line naming the file where it does not read."""
    try:
        frame = pl.from_arrow(pq.read_table(path))
    except (OSError, pa.ArrowException) as err:
        raise FormatError(f"cannot read dataset table: {err}", path=path, fix="rebuild it") from err
    assert isinstance(frame, pl.DataFrame)
    return frame


def _training_delay_table(path: Path, info: dict[str, Any], columns: list[str]) -> pl.DataFrame | None:
    """The test rows paired with the training courses' delay (``alignment.test_with_training_delay``), checked
    against their hash; ``None`` where the dataset has none."""
    entry = (info.get("alignment") or {}).get("test_with_training_delay")
    if not entry:
        return None
    table_path = path / str(entry["file"])
    if not table_path.is_file() or sha256_file(table_path) != entry.get("sha256"):
        raise VerificationError(
            "the test rows with the training delay are missing or do not match their hash in info.json",
            path=table_path,
            fix="rebuild with `ladpipe dataset`",
        )
    frame = _read_table(table_path)
    if frame.columns != columns or frame.height != entry.get("rows"):
        raise FormatError(
            "the test rows with the training delay do not match the dataset's columns or their row count",
            path=table_path,
            fix="rebuild with `ladpipe dataset`",
        )
    return frame


def _dataset(
    frame: pl.DataFrame,
    spec: FeatureSpec,
    targets: tuple[str, ...],
    info: dict[str, Any],
    *,
    test_training_delay: Dataset | None = None,
) -> Dataset:
    """One table's rows as a :class:`Dataset`."""
    scan = (
        np.asarray(frame.get_column("scan").to_numpy(), dtype=np.float32).reshape(frame.height, spec.beams)
        if spec.scan
        else None
    )
    X = feature_matrix(scan, {c: frame.get_column(c).cast(pl.Float64).to_numpy() for c in spec.scalars}, spec)
    y = frame.select(targets).cast(pl.Float64).to_numpy()
    return Dataset(
        X=X,
        y=y[:, 0] if y.shape[1] == 1 else y,
        weight=frame.get_column("weight").to_numpy().astype(np.float64),
        split=frame.get_column("split").to_numpy().astype(np.str_),
        session=frame.get_column("session").to_numpy().astype(np.str_),
        course=frame.get_column("course").cast(pl.String).fill_null("").to_numpy().astype(np.str_),
        track=frame.get_column("track").cast(pl.String).fill_null("").to_numpy().astype(np.str_),
        lap=frame.get_column("lap").cast(pl.Int64).fill_null(-1).to_numpy().astype(np.int64),
        t_ns=frame.get_column("t_ns").to_numpy().astype(np.int64),
        help=frame.get_column("help").to_numpy().astype(np.bool_),
        feature_names=spec.names,
        target_names=targets,
        n_scan=spec.n_scan,
        info=info,
        fold=frame.get_column("fold").to_numpy().astype(np.int64),
        test_training_delay=test_training_delay,
    )


def _check_sessions(doc: Any, frame: pl.DataFrame, path: Path) -> None:
    rows = doc.get("sessions") if isinstance(doc, dict) else None
    if not isinstance(rows, list):
        raise FormatError(
            "sessions.json has no 'sessions' list", path=path, fix="rebuild with `ladpipe dataset`"
        )
    session = frame.get_column("session")
    lo = 0
    for r in rows:
        a, b = int(r["from_row"]), int(r["to_row"])
        if (
            a != lo
            or b < a
            or b > frame.height
            or (b > a and set(session.slice(a, b - a).unique()) != {r["session"]})
        ):
            raise FormatError(
                f"sessions table row {r.get('session')!r} [{a}, {b}) does not match the data",
                path=path,
                fix="rebuild with `ladpipe dataset`",
            )
        lo = b
    if lo != frame.height:
        raise FormatError(
            f"sessions table covers {lo} of {frame.height} rows",
            path=path,
            fix="rebuild with `ladpipe dataset`",
        )
