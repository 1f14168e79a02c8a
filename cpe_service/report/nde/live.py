"""The daemon's session written to an .nde file as it goes (``cpe run --nde FILE``).

:class:`LiveNdeWriter` owns an :class:`.file.NdeWriter` in SWMR mode on a
thread of its own.  The daemon's loop hands it what it produced --
:meth:`~LiveNdeWriter.add_poses` (a bounded queue, never blocks) and
:meth:`~LiveNdeWriter.add_coverage` (a copy of the grid at most every
:data:`FLUSH_PERIOD_S`) -- and the thread appends, rewrites the Setup and
flushes every :data:`FLUSH_PERIOD_S`: a crash of the daemon loses at most the
poses of the last second (the file on disk is always the state of the last
flush), and :meth:`~LiveNdeWriter.close` (SIGTERM) writes the rest and leaves
an ordinary, valid file.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

from ...service.ratelog import RateLimitedLog
from .file import NdeWriter
from .grid import GridSnapshot
from .validate import NdeError

_log = logging.getLogger("cpe.nde")

#: Seconds between two flushes of the live file (a crash loses at most this much).
FLUSH_PERIOD_S = 1.0
#: Batches of poses held for the writer thread at most (one batch per engine feed, ~100/s).
QUEUE_BATCHES = 2000
CLOSE_TIMEOUT_S = 30.0

class LiveNdeWriter:
    """Writes poses and coverage snapshots to a live .nde file from its own thread.

    Args:
        path: the file (overwritten, as ``device.record`` is).
        config: the daemon's configuration.

    Raises:
        NdeError: the file cannot be created (opened here, so ``cpe run`` fails at start).

    Attributes:
        counters: ``poses`` written, ``flushes``, ``dropped_poses`` (queue full:
            the disk cannot keep up), ``errors``.
    """

    def __init__(self, path: str | Path, config: Any, flush_period_s: float = FLUSH_PERIOD_S) -> None:
        self.path = Path(path)
        self.flush_period_s = float(flush_period_s)
        self._writer = NdeWriter(self.path, config, live=True)
        self._queue: queue.Queue[list[dict[str, Any]]] = queue.Queue(maxsize=QUEUE_BATCHES)
        self._stop = threading.Event()
        self._snapshot_lock = threading.Lock()
        self._snapshot: GridSnapshot | None = None
        self._next_snapshot = 0.0
        self._log = RateLimitedLog(_log, interval_s=10.0)
        self.counters = {"poses": 0, "flushes": 0, "dropped_poses": 0, "errors": 0}
        self._thread = threading.Thread(target=self._run, name="cpe-nde-writer", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the loop's side
    def add_poses(self, poses: list[dict[str, Any]]) -> None:
        """Queue pose records (the loop's thread; never blocks)."""
        if not poses:
            return
        try:
            self._queue.put_nowait(poses)
        except queue.Full:
            self.counters["dropped_poses"] += len(poses)
            self._log.warning("nde_queue_full", path=str(self.path), dropped=self.counters["dropped_poses"])

    def add_coverage(self, record: dict[str, Any] | None, cmap: Any, force: bool = False) -> None:
        """Take a copy of the coverage map's grid (at most once per flush period unless ``force``)."""
        now = time.monotonic()
        if cmap is None or (now < self._next_snapshot and not force):
            return
        self._next_snapshot = now + self.flush_period_s
        snap = GridSnapshot.from_map(cmap, record)
        with self._snapshot_lock:
            self._snapshot = snap

    def close(self) -> None:
        """Write what is queued, close the file valid; waits for the thread."""
        if not self._thread.is_alive():
            return
        self._stop.set()
        self._thread.join(CLOSE_TIMEOUT_S)
        if self._thread.is_alive():
            _log.error("nde writer did not finish within %.0f s; %s holds its last flush", CLOSE_TIMEOUT_S, self.path)

    # ------------------------------------------------------------------ the writer's thread
    def _run(self) -> None:
        # Sleeps a whole period, then takes everything queued: one wake-up per flush, not per batch.
        while True:
            stopping = self._stop.wait(self.flush_period_s)
            pending: list[dict[str, Any]] = []
            while True:
                try:
                    pending.extend(self._queue.get_nowait())
                except queue.Empty:
                    break
            self._write(pending)
            if stopping:
                break
        try:
            self._writer.close()
        except NdeError as exc:
            self.counters["errors"] += 1
            _log.error("cannot close %s: %s", self.path, exc)

    def _write(self, poses: list[dict[str, Any]]) -> None:
        with self._snapshot_lock:
            snap, self._snapshot = self._snapshot, None
        try:
            self._writer.append(poses)
            if snap is not None:
                self._writer.set_grid(snap)
            self._writer.flush()
        except (NdeError, OSError, ValueError) as exc:
            self.counters["errors"] += 1
            self._log.error("nde_write_failed", path=str(self.path), error=repr(exc))
            return
        self.counters["poses"] += len(poses)
        self.counters["flushes"] += 1
