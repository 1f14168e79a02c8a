"""File transport: a raw capture read back as a device.

URL grammar
-----------
``file:PATH[?speed=S][&loop=1]``

- ``PATH``: the capture, absolute or relative to the working directory
  (``file:/data/run1.bin``, ``file:capture.bin``; ``file://`` + an absolute
  path is accepted too).  A ``?`` starts the query.
- ``speed``: ``max`` (default: as fast as the reader reads) or a factor of
  real time (``1``, ``10``, ``0.5``), pacing every frame by the capture's own
  device time (see :mod:`drivers.capture`).
- ``loop``: ``1``/``true`` starts the capture again at its end (then ``eof``
  never becomes True); default ``0``.

Keyword options ``speed=`` (a number or ``"max"``) and ``loop=`` of
:func:`drivers.open_device` override the query.  Writes (host commands) are accepted and discarded: a
capture cannot answer.
"""

from __future__ import annotations

import time
from urllib.parse import parse_qs

from cpe_service.errors import DeviceError

from .capture import Pacer, parse_speed, timed_frames
from .device import Device

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off", "")


def parse_file_url(url: str) -> tuple[str, float | None, bool]:
    """``file:PATH?speed=S&loop=1`` -> (path, speed or None for max, loop)."""
    if not url.startswith("file:"):
        raise DeviceError(f"{url!r} is not a file: URL (file:PATH[?speed=1|10|max&loop=1])")
    rest = url[len("file:") :]
    if rest.startswith("//"):
        rest = rest[2:]
    path, _, query = rest.partition("?")
    if not path:
        raise DeviceError(f"{url!r}: missing PATH in file:PATH[?speed=1|10|max&loop=1]")
    params = {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}
    unknown = set(params) - {"speed", "loop"}
    if unknown:
        raise DeviceError(f"{url!r}: unknown option(s) {', '.join(sorted(unknown))}; accepted: speed, loop")
    try:
        speed = parse_speed(params.get("speed"))
    except ValueError as exc:
        raise DeviceError(f"{url!r}: {exc}") from exc
    loop = params.get("loop", "0").lower()
    if loop not in _TRUE + _FALSE:
        raise DeviceError(f"{url!r}: loop must be 0 or 1, got {loop!r}")
    return path, speed, loop in _TRUE


class FileDevice(Device):
    """A raw capture file served as a device (fast or paced, once or looped)."""

    def __init__(
        self,
        url: str,
        speed: float | str | None = None,
        loop: bool | None = None,
        chunk_size: int = 65536,
        baudrate: int | None = None,
    ) -> None:
        """``baudrate`` is ignored (accepted so callers can pass serial
        options to any URL)."""
        super().__init__(url)
        path, q_speed, q_loop = parse_file_url(url)
        try:
            self.speed = q_speed if speed is None else parse_speed(speed)
        except ValueError as exc:
            raise DeviceError(f"{url}: {exc}") from exc
        self.loop = q_loop if loop is None else bool(loop)
        self.path = path
        self._chunk = chunk_size
        try:
            self._file = open(path, "rb")
        except OSError as exc:
            raise DeviceError(f"cannot open capture {path}: {exc}") from exc
        self._eof = False
        self._pacer = Pacer(self.speed) if self.speed else None
        self._frames = timed_frames(self._file) if self._pacer else None
        self._pending: tuple[float, bytes] | None = None  # next frame and its due time

    @property
    def eof(self) -> bool:
        return self._eof

    def _rewind(self) -> bool:
        """At the end: start again (loop) or mark eof; True if rewound."""
        if not self.loop:
            self._eof = True
            return False
        self._file.seek(0)
        if self._pacer:
            self._pacer.reset()
            self._frames = timed_frames(self._file)
        return True

    def _read_internal(self, timeout: float | None) -> bytes:
        if self._eof:
            return b""
        if self._pacer is None:
            data = self._file.read(self._chunk)
            if not data and self._rewind():
                data = self._file.read(self._chunk)
            return data
        return self._read_paced(timeout)

    def _next_frame(self) -> tuple[float, bytes] | None:
        for _ in range(2):  # at most one rewind per call
            item = next(self._frames, None)  # type: ignore[arg-type]
            if item is not None:
                t_us, frame = item
                return self._pacer.due(t_us), frame  # type: ignore[union-attr]
            if not self._rewind():
                return None
        return None

    def _read_paced(self, timeout: float | None) -> bytes:
        deadline = None if timeout is None else time.monotonic() + timeout
        out = bytearray()
        while len(out) < self._chunk:
            if self._pending is None:
                self._pending = self._next_frame()
                if self._pending is None:
                    break
            due, frame = self._pending
            now = time.monotonic()
            if due > now:
                if out:
                    break  # hand over what is due; the rest next call
                wait = due - now if deadline is None else min(due - now, deadline - now)
                if wait > 0:
                    time.sleep(wait)
                if time.monotonic() < due:
                    break  # timeout before the next frame is due
            out += frame
            self._pending = None
        return bytes(out)

    def _write_internal(self, data: bytes) -> None:
        """A capture cannot answer host commands: discarded."""

    def _close_internal(self) -> None:
        self._file.close()
