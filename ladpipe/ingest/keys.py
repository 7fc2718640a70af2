"""What ingest's output files' footers tell, read before any row is: light (pyarrow loads only when a footer is
read), so sync sizes its reads without loading readers. The files' names follow :func:`ladpipe.topics.topic_key`."""

from __future__ import annotations

from pathlib import Path

__all__ = ["items_per_row"]


def items_per_row(path: Path, field: str) -> float:
    """The most items the list field ``field`` holds per row of the Parquet file ``path``, on average over each
    of its row groups (0 where there is no such field): read from the footer, before any row is, so a file of
    huge lists can be refused before they are loaded."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(path).metadata
    names = [meta.schema.column(i).path.split(".")[0] for i in range(meta.num_columns)]
    if field not in names:
        return 0.0
    i = names.index(field)
    groups = (meta.row_group(g) for g in range(meta.num_row_groups))
    return max((rg.column(i).num_values / rg.num_rows for rg in groups if rg.num_rows), default=0.0)
