"""The poses a view has received, spooled to temporary files (bounded disk, no memory).

A long session at 100 Hz is about 120 MB of pose records an hour; holding it in
memory would make the view grow all day.  :class:`PoseSpool` appends each batch
of poses as one JSON array per line (the cheapest write: one ``json.dumps`` per
batch) to a segment file in a private temporary directory -- under ``/var/tmp``
(on disk) when it is writable, since ``/tmp`` may be a RAM-backed tmpfs -- starts
a new segment every ``segment_bytes``, and deletes the oldest segment when the
spool would exceed ``max_bytes`` (the download then begins later and
:attr:`PoseSpool.dropped_lines` counts the poses lost).  :meth:`PoseSpool.csv_chunks`
turns the whole spool into CSV (header first) for a download.  Not thread-safe:
one owner writes; :meth:`csv_chunks` may run on another thread while it does
(a segment rotated away meanwhile is skipped).
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from collections import deque
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

#: CSV columns: the pose record of CONVENTIONS.md, then the daemon's ``track``, ``on_pipe``, ``scanning``.
COLUMNS = (
    "t_s", "stamp_ns", "seq", "omega_deg", "alpha_deg", "omega_std_deg", "alpha_std_deg", "clock",
    "axial_mm", "arc_mm", "encoder_ticks", "quality", "flags", "track", "on_pipe", "scanning",
)


def default_directory() -> str | None:
    """``/var/tmp`` when writable (disk-backed), else the system's temporary directory."""
    return "/var/tmp" if os.access("/var/tmp", os.W_OK) and not os.environ.get("TMPDIR") else None


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return ";".join(str(x) for x in v)
    if isinstance(v, dict):
        return json.dumps(v, separators=(",", ":"))
    return v


class PoseSpool:
    """Batches of pose records -> segment files on disk, at most ``max_bytes`` in all.

    Args:
        max_bytes: the spool's bound on disk (oldest segments deleted beyond it).
        segment_bytes: size of one segment file.
        directory: where to make the private temporary directory (default: :func:`default_directory`).
    """

    def __init__(self, max_bytes: int = 1024 * 2**20, segment_bytes: int = 16 * 2**20, directory: str | None = None) -> None:
        if segment_bytes <= 0 or max_bytes < segment_bytes:
            raise ValueError(f"need 0 < segment_bytes <= max_bytes, got {segment_bytes} and {max_bytes}")
        self.max_bytes = int(max_bytes)
        self.segment_bytes = int(segment_bytes)
        self._dir = Path(tempfile.mkdtemp(prefix="cpe-view-poses-", dir=directory or default_directory()))
        self._segments: deque[tuple[Path, int, int]] = deque()  # closed segments: (path, poses, bytes)
        self._n = 0
        self._file: io.TextIOWrapper | None = None
        self._path: Path | None = None
        self._lines = 0
        self._bytes = 0
        self._closed_bytes = 0
        self.lines = 0
        self.dropped_lines = 0

    @property
    def directory(self) -> Path:
        return self._dir

    @property
    def bytes_on_disk(self) -> int:
        return self._closed_bytes + self._bytes

    def _open(self) -> None:
        self._n += 1
        self._path = self._dir / f"poses-{self._n:06d}.jsonl"
        self._file = open(self._path, "w", encoding="utf-8")  # noqa: SIM115 (kept open, closed in _rotate/close)
        self._lines = 0
        self._bytes = 0

    def _rotate(self) -> None:
        assert self._file is not None and self._path is not None
        self._file.close()
        self._segments.append((self._path, self._lines, self._bytes))
        self._closed_bytes += self._bytes
        self._file = None
        while self._segments and self._closed_bytes + self.segment_bytes > self.max_bytes:
            path, lines, size = self._segments.popleft()
            self._closed_bytes -= size
            self.dropped_lines += lines
            path.unlink(missing_ok=True)

    def add(self, poses: list[Mapping[str, Any]], text: str | None = None) -> None:
        """Append a batch of pose records (``text``: their JSON array, when the caller has it)."""
        if not poses:
            return
        if self._file is None:
            self._open()
        line = (text if text is not None else json.dumps(list(poses), separators=(",", ":"))) + "\n"
        assert self._file is not None
        self._file.write(line)
        self._lines += len(poses)
        self.lines += len(poses)
        self._bytes += len(line)  # characters: the records are ASCII JSON (ensure_ascii)
        if self._bytes >= self.segment_bytes:
            self._rotate()

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def csv_chunks(self, rows_per_chunk: int = 2000) -> Iterator[bytes]:
        """The spool as CSV (:data:`COLUMNS`): the header, then every kept pose, oldest first.
        The writer calls :meth:`flush` first (on its own thread)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(COLUMNS)
        rows = 0
        paths = [p for p, _, _ in self._segments] + ([self._path] if self._file is not None and self._path else [])
        for path in paths:
            try:
                f = open(path, encoding="utf-8")  # noqa: SIM115 (closed below)
            except FileNotFoundError:  # rotated away while a download was running
                continue
            with f:
                for line in f:
                    if not line.endswith("\n"):
                        break  # a batch still being written
                    for p in json.loads(line):
                        w.writerow([_cell(p.get(k)) for k in COLUMNS])
                        rows += 1
                    if rows >= rows_per_chunk:
                        yield buf.getvalue().encode()
                        buf.seek(0)
                        buf.truncate()
                        rows = 0
        yield buf.getvalue().encode()

    def close(self) -> None:
        """Delete the spool."""
        if self._file is not None:
            self._file.close()
            self._file = None
        shutil.rmtree(self._dir, ignore_errors=True)
