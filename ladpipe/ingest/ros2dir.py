"""A ROS 2 bag folder: its storage files (listed in metadata.yaml, or found by suffix) read one after another.

Split bags are chained in order; each file's connection ids are offset so they stay unique. metadata.yaml
only names the files: connections, definitions and counts come from the storage files themselves.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

from ladpipe.errors import FormatError
from ladpipe.ingest.model import Batch, Connection, LogSource, Selection, SourceState
from ladpipe.ingest.storage import folder_files

__all__ = ["Ros2Folder"]

_SHIFT = 1 << 32


class Ros2Folder:
    """A ROS 2 bag folder as one source; ``open_log`` opens each of its storage files."""

    def __init__(self, path: Path, open_log: Callable[[Path], LogSource]) -> None:
        self.path = str(path)
        self.state = SourceState()
        self._own: list[str] = []  # warnings the ingest gave the folder itself (not one of its files)
        self._own_incomplete = False
        self._synced = (0, True)  # the folder's warnings and completeness as the last sync left them
        self._files = folder_files(path)
        self._sources: list[LogSource] = []
        try:
            for f in self._files:
                if f.stat().st_size == 0:
                    raise FormatError("storage file is empty", path=f, fix="copy the whole bag folder again")
                self._sources.append(open_log(f))
        except Exception:
            self.close()
            raise
        kinds = sorted({s.format for s in self._sources})
        self.format = "rosbag2-" + "+".join("sqlite3" if k == "db3" else k for k in kinds)
        for s in self._sources:  # known once the files are open
            for name, n in s.state.chunks.items():
                self.state.chunks[name] = self.state.chunks.get(name, 0) + n
        self.state.file_compression = "+".join(sorted({s.state.file_compression for s in self._sources} - {""}))

    def _sync_state(self) -> None:
        """The folder's state: its files' warnings and completeness, plus what was recorded on it directly."""
        count, complete = self._synced
        self._own.extend(self.state.warnings[count:])
        self._own_incomplete |= complete and not self.state.complete
        warnings = [f"{Path(s.path).name}: {w}" for s in self._sources for w in s.state.warnings]
        self.state.warnings = warnings + self._own
        self.state.complete = all(s.state.complete for s in self._sources) and not self._own_incomplete
        self.state.clock_steps = [
            (i * _SHIFT + c, before, after)
            for i, s in enumerate(self._sources)
            for c, before, after in s.state.clock_steps
        ]
        self._synced = (len(self.state.warnings), self.state.complete)
        self.state.skipped_chunks = sum(s.state.skipped_chunks for s in self._sources)

    @property
    def connections(self) -> dict[int, Connection]:
        out: dict[int, Connection] = {}
        for i, s in enumerate(self._sources):
            for cid, conn in s.connections.items():
                out[i * _SHIFT + cid] = replace(conn, id=i * _SHIFT + cid)
        return out

    @property
    def size(self) -> int:
        return sum(s.size for s in self._sources)

    def first_time(self) -> int | None:
        times = [t for s in self._sources if (t := s.first_time()) is not None]
        return min(times) if times else None

    def batches(self, selection: Selection | None = None) -> Iterator[Batch]:
        """Each file's batches in turn; relative bounds count from the folder's first message."""
        if selection is not None and selection.relative:
            selection = selection.resolve(self.first_time())
        self._sync_state()
        for i, s in enumerate(self._sources):
            for batch in s.batches(selection):
                batch.conn = batch.conn + i * _SHIFT
                self._sync_state()
                yield batch
        self._sync_state()

    def close(self) -> None:
        for s in self._sources:
            s.close()
