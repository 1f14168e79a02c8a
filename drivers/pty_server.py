"""Serve bytes on a new pseudo-terminal, so that a reader opens it exactly as
it opens the probe's serial port (gpsd's gpsfake is the model).

:class:`PtyServer` creates a pty pair, puts the slave in raw mode (no echo,
no line discipline: bytes pass unchanged), and writes to the master.  The
slave's path (``/dev/pts/N``, optionally also a symlink you name) is what a
reader opens, e.g. with pyserial.

The server notices whether a reader has the slave open (the master polls
``POLLHUP`` while none has): :meth:`wait_for_reader` blocks until one opens
it, then waits ``settle_s`` (pyserial flushes its input buffer right after
opening; bytes written before that would be lost).  :meth:`write` waits while
the reader's buffer is full and, if the reader goes away, waits for the next
one (bytes in flight at the hang-up are lost, as on a real port).  Commands
the reader writes are read and discarded (``commands_bytes`` counts them).

POSIX only (the :mod:`pty`/:mod:`tty` modules).
"""

from __future__ import annotations

import array
import fcntl
import logging
import os
import select
import termios
import time
import tty

from cpe_service.errors import DeviceError

__all__ = ["PtyServer"]

log = logging.getLogger(__name__)


class PtyServer:
    """A pty whose slave a reader opens; see the module docstring."""

    def __init__(self, link: str | None = None, settle_s: float = 0.2) -> None:
        try:
            self._master, slave = os.openpty()
        except OSError as exc:
            raise DeviceError(f"cannot create a pty: {exc}") from exc
        try:
            tty.setraw(slave)
            attrs = termios.tcgetattr(slave)
            attrs[3] &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            self.path = os.ttyname(slave)
        finally:
            os.close(slave)  # keep none open: POLLHUP on the master then means "no reader"
        os.set_blocking(self._master, False)
        self.settle_s = settle_s
        self.link = link
        if link:
            if os.path.islink(link):
                os.unlink(link)
            try:
                os.symlink(self.path, link)
            except OSError as exc:
                self.close()
                raise DeviceError(f"cannot create symlink {link} -> {self.path}: {exc}") from exc
        self.bytes_written = 0
        self.commands_bytes = 0
        self.readers = 0
        self._poll = select.poll()
        self._poll.register(self._master, select.POLLIN | select.POLLOUT | select.POLLHUP)
        self._connected = False

    def _events(self, timeout_s: float) -> int:
        for _fd, ev in self._poll.poll(max(0, int(timeout_s * 1000))):
            return ev
        return 0

    def _drain_commands(self) -> None:
        try:
            while True:
                data = os.read(self._master, 4096)
                if not data:
                    return
                self.commands_bytes += len(data)
        except (BlockingIOError, OSError):
            return

    @property
    def reader_present(self) -> bool:
        """True while some process has the slave open."""
        return not self._events(0) & select.POLLHUP

    def wait_for_reader(self, timeout_s: float | None = None) -> bool:
        """Block until a reader opens the slave (then settle); False on timeout."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            ev = self._events(0.05)
            if not ev & select.POLLHUP:
                break
            if end is not None and time.monotonic() >= end:
                return False
            time.sleep(0.02)  # POLLHUP returns at once: do not spin
        time.sleep(self.settle_s)
        self._drain_commands()
        self._connected = True
        self.readers += 1
        log.info("reader opened %s", self.path)
        return True

    def write(self, data: bytes) -> None:
        """Write all of ``data`` to the reader (waiting for room, and for a new
        reader if the current one hangs up)."""
        view = memoryview(data)
        while view:
            if not self._connected:
                self.wait_for_reader()
            ev = self._events(0.2)
            if ev & select.POLLIN:
                self._drain_commands()
            if ev & select.POLLHUP:
                log.warning("reader closed %s; waiting for the next one", self.path)
                self._connected = False
                continue
            if ev & select.POLLOUT:
                try:
                    n = os.write(self._master, view)
                except BlockingIOError:
                    continue
                except OSError as exc:
                    raise DeviceError(f"pty {self.path}: write failed: {exc}") from exc
                self.bytes_written += n
                view = view[n:]

    def pending(self) -> int:
        """Bytes written but not yet read by the reader (0 without a reader)."""
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return 0
        try:
            buf = array.array("i", [0])
            fcntl.ioctl(fd, termios.FIONREAD, buf)
            return int(buf[0])
        finally:
            os.close(fd)

    def wait_drained(self, timeout_s: float = 10.0) -> bool:
        """Wait until the reader has read everything written (or left)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if not self.reader_present or self.pending() == 0:
                return True
            self._drain_commands()
            time.sleep(0.02)
        return False

    def close(self) -> None:
        if self._master >= 0:
            os.close(self._master)
            self._master = -1
        if self.link and os.path.islink(self.link) and os.readlink(self.link) == self.path:
            os.unlink(self.link)

    def __enter__(self) -> "PtyServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
