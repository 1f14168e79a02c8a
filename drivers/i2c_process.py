"""The ``i2c://`` reader in a process of its own (``reader=process``, the default).

The BMX160 FIFOs hold 49 ms at 2 x 1600 Hz.  A reader thread inside the daemon
needs the interpreter's lock for every poll, and gets it only when the daemon's
loop (decoding, estimating, publishing, painting the coverage map) hands it
over: on a loaded machine some polls come late and samples are lost (counted
and flagged, docs/i2c.md).  Here the polling runs in a child process with its
own interpreter: :class:`drivers.i2c.I2cDevice` polling in its only thread on
the real clock, at real-time priority (``SCHED_FIFO``) where the system allows
it (root, ``CAP_SYS_NICE``, ``LimitRTPRIO=`` in a systemd unit), else a higher
nice priority where allowed, else as it is.  It writes the protocol packets to
a pipe (1 MiB where the system allows: 9 s at 2 x 1600 Hz) that
:class:`I2cProcessDevice` reads as a serial port is read; host commands (device
info request, set ODR) go the other way on its stdin.

The child is started with fork + exec (``subprocess``): nothing of the parent
(a zenoh session's threads) runs in it.  It exits when the parent closes the
device, or dies (its stdin reaches end of file, its stdout pipe breaks).

Run by hand for a look at the raw stream: ``python -m drivers.i2c_process URL FD``
(FD: a descriptor to which it writes ``ok`` or what failed once it is open).
"""

from __future__ import annotations

import logging
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from cpe_service.errors import DeviceError

from .device import Device, DeviceLost
from .i2c import LOSS_LOG_INTERVAL_S, QUEUE_LIMIT_BYTES, parse_i2c_url

log = logging.getLogger(__name__)

OPEN_TIMEOUT_S = 20.0  # the child imports numpy, opens the bus and starts the chips
CLOSE_TIMEOUT_S = 2.0
PIPE_BYTES = 1 << 20  # asked for the packet pipe (Linux F_SETPIPE_SZ; capped at /proc/sys/fs/pipe-max-size)
READ_BYTES = 1 << 16
RT_PRIORITY = 10  # SCHED_FIFO priority of the child (1..99; low: above every normal process)
NICE = -10  # the nice value tried when real-time priority is refused


class I2cProcessDevice(Device):
    """An ``i2c://`` URL read by a child process (module docstring)."""

    def __init__(self, url: str, baudrate: int | None = None) -> None:
        super().__init__(url)
        self.options = parse_i2c_url(url)
        self.plan = self.options.plan(url)  # refused here, before a process is started
        ready_r, ready_w = os.pipe()
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])  # where `drivers` is importable from
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "drivers.i2c_process", url, str(ready_w)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(ready_w,), env=env,
            )
        except OSError as exc:
            raise DeviceError(f"{url}: cannot start the I2C reader process: {exc}") from exc
        finally:
            os.close(ready_w)
        try:
            answer = _read_all(ready_r, OPEN_TIMEOUT_S)
        finally:
            os.close(ready_r)
        if answer != "ok":
            self._stop_child()
            raise DeviceError(answer or f"{url}: the I2C reader process exited ({self._proc.returncode}) before "
                                        "it opened the bus")
        self._fd = self._proc.stdout.fileno()
        _grow_pipe(self._fd)
        os.set_blocking(self._fd, False)

    @property
    def pid(self) -> int:
        """The reader process's id."""
        return self._proc.pid

    def _read_internal(self, timeout: float | None) -> bytes:
        try:
            ready, _, _ = select.select([self._fd], [], [], timeout)
            if not ready:
                return b""
            data = os.read(self._fd, READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            raise DeviceLost(f"{self.url}: the I2C reader process's pipe failed: {exc}") from exc
        if not data:
            code = self._proc.wait(timeout=CLOSE_TIMEOUT_S)
            raise DeviceLost(f"{self.url}: the I2C reader process exited (status {code}); see its log above")
        return data

    def _write_internal(self, data: bytes) -> None:
        try:
            self._proc.stdin.write(data)
            self._proc.stdin.flush()
        except OSError as exc:
            raise DeviceLost(f"{self.url}: the I2C reader process is gone: {exc}") from exc

    def _close_internal(self) -> None:
        self._stop_child()

    def _stop_child(self) -> None:
        proc = self._proc
        for stream in (proc.stdin, proc.stdout):
            try:
                stream.close()  # the child sees end of file on stdin and stops
            except OSError:
                pass
        try:
            proc.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=CLOSE_TIMEOUT_S)


def _read_all(fd: int, timeout_s: float) -> str:
    """What the child writes on ``fd`` until it closes it (or ``timeout_s`` passes)."""
    deadline = time.monotonic() + timeout_s
    chunks = []
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return ""
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            return ""
        chunk = os.read(fd, 4096)
        if not chunk:
            return b"".join(chunks).decode("utf-8", "replace").strip()
        chunks.append(chunk)


def _grow_pipe(fd: int) -> None:
    try:
        import fcntl

        fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
    except OSError as exc:  # capped or not Linux: the default 64 KiB (0.5 s at 2 x 1600 Hz)
        log.debug("pipe size left as it is: %s", exc)


def raise_priority() -> str:
    """This process at real-time priority where allowed, else a higher nice priority
    where allowed; returns ``"SCHED_FIFO <p>"``, ``"nice <n>"`` or ``"normal"``."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        return f"SCHED_FIFO {RT_PRIORITY}"
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, NICE)
        return f"nice {NICE}"
    except (OSError, AttributeError):
        return "normal"


def _write(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


class _Backlog:
    """Packets the parent has not taken yet: written to the (non-blocking) pipe as far as
    it takes them, the rest kept here, so the polls go on while the parent is slow; past
    ``QUEUE_LIMIT_BYTES`` the oldest are dropped, counted and logged (the parent's decoder
    counts them by seq) -- as the in-process reader thread's queue does."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = bytearray()
        self.dropped = 0
        self._next_log = 0.0

    def put(self, data: bytes) -> None:
        self.buf += data
        if len(self.buf) > QUEUE_LIMIT_BYTES:
            cut = self.buf.find(b"\x00", len(self.buf) - QUEUE_LIMIT_BYTES) + 1  # whole packets
            self.dropped += cut
            del self.buf[:cut]
            now = time.monotonic()
            if now >= self._next_log:
                self._next_log = now + LOSS_LOG_INTERVAL_S
                log.warning("the daemon does not read the I2C packets: %d bytes dropped so far", self.dropped)
        self.flush()

    def flush(self) -> None:
        while self.buf:
            try:
                n = os.write(self.fd, self.buf)
            except BlockingIOError:
                return
            del self.buf[:n]


def main(argv: list[str]) -> int:
    """The child: open the URL, say ``ok`` (or what failed) on the ready descriptor,
    then poll and write packets to stdout until stdin ends."""
    from .i2c import I2cDevice

    url, ready = argv[0], int(argv[1])
    # Ctrl-C reaches the whole process group: the parent stops, then closes the device,
    # which ends this process (a reader gone first would be reopened meanwhile).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    priority = raise_priority()
    try:
        dev = I2cDevice(url, thread=False)  # polls in this (only) thread, on the real clock
    except DeviceError as exc:
        _write(ready, str(exc).encode("utf-8", "replace"))
        os.close(ready)
        return 3
    _write(ready, b"ok")
    os.close(ready)
    log.info("i2c reader process %d: %s at %s priority", os.getpid(), url, priority)
    out, inp = sys.stdout.fileno(), sys.stdin.fileno()
    _grow_pipe(out)
    os.set_blocking(inp, False)
    os.set_blocking(out, False)
    backlog = _Backlog(out)
    try:
        while True:
            data = dev.read(dev.plan.poll_s)  # returns after the poll that produced packets
            if data:
                backlog.put(data)
            elif backlog.buf:
                backlog.flush()
            ready_in, _, _ = select.select([inp], [], [], 0)
            if ready_in:
                try:
                    command = os.read(inp, 4096)
                except BlockingIOError:
                    continue
                if not command:
                    return 0  # the parent closed the device, or died
                dev.write(command)
    except BrokenPipeError:
        return 0  # the parent is gone
    finally:
        dev.close()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
