"""The daemon of ``cpe run``: device -> engine (decoder, estimator, coverage) -> zenoh.

One loop on one thread owns the engine; nothing it calls waits for the outside
world (a device that does not open, a disk that does not sync, a router that is
not there):

1. read what the device has, as soon as it has it (a blocking read of at most
   ``READ_TIMEOUT_S``, which returns with the first bytes; the device is opened and
   reopened on a thread of its own, :mod:`drivers.reconnect`), queue it for the raw
   recording (written and fsync'd by a :class:`~.writer.BackgroundWriter` thread),
   send it on ``raw`` when enabled;
2. feed the engine with every read: it decodes the bytes and holds the records until
   one finishes a filter update (:meth:`cpe_service.engine.Engine.updates`), so a pose is
   published with the packet that completes it, and a read that completes nothing
   costs little more than its decoding; publish each update's pose and events as soon
   as it is computed (a read that carries several updates, after the loop fell behind,
   sends the first before computing the next); paint the coverage map in batches after
   publishing and send its record when it changed (at most 2 Hz);
3. run the control commands that zenoh's threads queued (reset coverage, new track,
   set pipe OD, still capture, heading hint, grid snapshots); a command that waited
   longer than ``COMMAND_TIMEOUT_S`` was cancelled and answered "not applied", so it
   never runs late;
4. right after a pose has left (the next is a filter period away) or while no bytes
   come: the coverage record when due, and every second ``status`` and the systemd
   watchdog; so nothing periodic runs between a packet and the pose it completes.

The zenoh session is opened by a thread of its own (:class:`_SessionOpener`), retried
with backoff up to ``zenoh.retry_max_s`` while it cannot open (in client mode no
router yet; the listen port still in use) and reported in the logs and in the
systemd ``STATUS=``; the loop runs meanwhile (the recording goes on, poses are
computed but not sent).  Once the session is open, a daemon of the same probe id
already alive on the network stops this one (a configuration error, exit status 2).
Every pose and status carries ``run_id``, new at each start, so that a subscriber
sees a restart even though ``seq`` and ``t_s`` start again.

Nothing the outside world does stops it: a bad frame is counted by the decoder,
an error inside the engine is logged (rate-limited) and the chunk skipped, a lost
device is reopened with backoff (``device_lost`` / ``device_back`` events), and
publishing never blocks on subscribers.  A device whose clock restarted (power
cycle, a replay started again) gets a fresh decoder and estimator, the coverage map
kept and ``seq``/``t_s`` continued (:meth:`Daemon._restart_stream`).
:meth:`Daemon.stop` (SIGTERM, SIGINT) ends the loop within one read timeout; the
recording is closed (within ``RECORD_CLOSE_S``: what the disk has not synced by then
is left to the OS), the liveliness token withdrawn and the session closed before
:meth:`Daemon.run` returns -- in well under a second whatever the device or the disk do.
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

from .. import __version__
from ..config import Config
from ..records import RUN_ID
from ..errors import ConfigurationError, DeviceError, EstimationError, ProtocolError, SessionError
from .heap import HeapTrimmer
from .ratelog import RateLimitedLog, clip, logfmt
from .sdnotify import Notifier

_log = logging.getLogger("cpe.daemon")

READ_TIMEOUT_S = 0.02  # the longest the loop waits for bytes (a read returns with the first): bounds command and stop latency
STATUS_PERIOD_S = 1.0
COMMAND_TIMEOUT_S = 3.0
RESTART_AFTER_S = 0.3  # bytes without poses after a seq backstep: the device restarted
CHORES_LATE_S = 0.05  # the periodic work waits for a pose to have left at most this long (see _loop)
SWITCH_INTERVAL_S = 0.001  # the interpreter's thread switch interval while the daemon runs (see run)
COVERAGE_BATCH_S = 0.1  # the coverage map is painted in batches of this much device time, after publishing
RECORD_CLOSE_S = 0.4  # the longest shutdown waits for the recording's last write and fsync
OPEN_RETRY_INITIAL_S = 0.25  # first wait before opening the zenoh session again (doubling to zenoh.retry_max_s)
DUPLICATE_QUERY_S = 1.0  # how long the start waits for another daemon's alive token
DUPLICATE_GRACE_S = 3.0  # a token still there after this long is another daemon, not our predecessor's
GRID_MIN_INTERVAL_S = 0.25  # coverage/grid queries closer than this share one computed grid


class CommandNotApplied(TimeoutError):
    """A control command waited too long for the loop; it was cancelled and changed nothing."""


class DuplicateProbe(ConfigurationError):
    """Another daemon with this probe id is alive on the zenoh network."""


class _Offline:
    """Stands in for the :class:`~.publisher.Publisher` until the zenoh session is open:
    every publish is counted as not sent; the latest events are kept to be sent when
    it opens (subscribers then recover them from the events cache)."""

    def __init__(self) -> None:
        self.counters = {"unsent_poses": 0, "unsent_events": 0}
        self.events: deque[dict[str, Any]] = deque(maxlen=64)

    def publish_poses(self, poses: Any) -> None:
        self.counters["unsent_poses"] += len(poses)

    def publish_events(self, events: Any) -> None:
        for ev in events:
            self.events.append(dict(ev))
            self.counters["unsent_events"] += 1

    def coverage_due(self) -> bool:
        return False

    def publish_coverage(self, record: Any, *, force: bool = False) -> bool:
        return False

    def publish_status(self, status: Any) -> None:
        return None

    def publish_raw(self, data: bytes) -> None:
        return None

    def close(self) -> None:
        return None


class _SessionOpener:
    """Opens the daemon's zenoh session on a thread: retried with backoff (from
    ``OPEN_RETRY_INITIAL_S`` doubling up to ``zenoh.retry_max_s``) while zenoh cannot
    open it, every failure logged (rate-limited) and told to systemd (``STATUS=``).
    ``make(session)`` builds what the loop adopts (the publisher) and raises
    :class:`ConfigurationError` to stop the daemon (a duplicate probe id)."""

    def __init__(self, daemon: Daemon, make: Callable[[Any], Any]) -> None:
        self.daemon = daemon
        self.make = make
        self.session: Any = None
        self.ready: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.error: ConfigurationError | None = None
        self.state = "opening"
        self.last_error: str | None = None
        self.attempts = 0
        self._thread = threading.Thread(target=self._run, name="cpe-zenoh-open", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from .zenoh_config import open_session

        d = self.daemon
        wait = OPEN_RETRY_INITIAL_S
        retry_max = float(d.config["zenoh"]["retry_max_s"])
        while not d._stop.is_set():
            self.attempts += 1
            try:
                session = open_session(d.config, "service")
            except SessionError as exc:
                self.state, self.last_error = "waiting", str(exc)
                d._log.warning("zenoh_unavailable", error=exc, attempt=self.attempts, retry_in_s=round(wait, 2))
                d.notifier.status(f"waiting for zenoh, retrying every {retry_max:g} s: {clip(str(exc), 160)}")
                d._stop.wait(wait)
                wait = min(wait * 2.0, retry_max)
                continue
            except ConfigurationError as exc:
                self.error = exc
                d.stop()
                return
            if d._stop.is_set():
                session.close()
                return
            self.session = session
            try:
                made = self.make(session)
            except ConfigurationError as exc:
                self.error = exc
                d.stop()
                return
            except Exception as exc:  # resilience boundary: a declaration zenoh refused; a new session later
                self.session = None
                session.close()
                self.state, self.last_error = "waiting", repr(exc)
                d._log.error("zenoh_declare_failed", error=repr(exc), retry_in_s=round(wait, 2))
                d.notifier.status(f"zenoh session unusable, retrying: {clip(repr(exc), 160)}")
                d._stop.wait(wait)
                wait = min(wait * 2.0, retry_max)
                continue
            if self.attempts > 1:
                d._log.warning("zenoh_open", attempts=self.attempts)
            self.state, self.last_error = "open", None
            self.ready.put(made)
            return
COVERAGE_IDLE_S = 1.0  # no pose for this long (wall time): what waits for the map's lag is painted


class _Rate:
    """Events per second over the last ``window_s``."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._marks: deque[tuple[float, int]] = deque()
        self._total = 0

    def add(self, n: int, now: float) -> None:
        self._total += n
        self._marks.append((now, self._total))
        while self._marks and now - self._marks[0][0] > self.window_s:
            self._marks.popleft()

    def hz(self, now: float) -> float:
        while self._marks and now - self._marks[0][0] > self.window_s:
            self._marks.popleft()
        if len(self._marks) < 2:
            return 0.0
        (t0, n0), (t1, n1) = self._marks[0], self._marks[-1]
        return (n1 - n0) / max(now - t0, t1 - t0, 1e-9)


def _plain(obj: Any) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        return {k: _plain(v) for k, v in asdict(obj).items()}
    if isinstance(obj, bytes):
        return obj.decode("ascii", "replace").rstrip("\0")
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    return obj


class Daemon:
    """Runs one probe until :meth:`stop`.

    Args:
        config: the validated configuration (``device.url`` empty: the simulated probe).
        notifier: systemd notifications (default: from the environment).
    """

    def __init__(self, config: Config, *, notifier: Notifier | None = None) -> None:
        self.config = config
        self.url = config.device_url
        self.probe_id = config.probe_id
        self.notifier = notifier or Notifier()
        self._stop = threading.Event()
        self._commands: queue.Queue[tuple[str, dict[str, Any], Future]] = queue.Queue()
        self._log = RateLimitedLog(_log)
        self.state = "starting"  # connecting, connected, lost, finished, stopped
        self.counters: dict[str, int] = {
            "bytes": 0,
            "chunks": 0,
            "poses": 0,
            "events": 0,
            "engine_errors": 0,
            "device_errors": 0,
            "device_reconnects": 0,
            "commands": 0,
            "stream_restarts": 0,
        }
        self._device: Any = None
        self._engine: Any = None
        self._publisher: Any = None
        self._record: Any = None  # drivers.capture.CaptureWriter
        self._nde: Any = None  # report.nde.live.LiveNdeWriter (nde.path): poses and coverage, own thread
        self._last_pose: dict[str, Any] | None = None
        self._coverage_pending = False
        self._started = time.monotonic()
        self._was_connected = False
        self._last_pose_at = 0.0
        self._backsteps = 0
        self._backstep_at: float | None = None
        self._seq_offset = 0
        self._t_offset = 0.0
        self._since_backstep: list[bytes] = []
        self._chunks_since_back = 0
        self._settings: dict[str, dict[str, Any]] = {}  # estimator settings made by control commands
        self._rates = {"poses": _Rate(), "bytes": _Rate()}
        #: New at each start: tells a subscriber that seq and t_s started again.
        self.run_id = uuid.uuid4().hex[:12]
        self.started_utc = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self._opener_thread: _SessionOpener | None = None
        self._grid_cache: tuple[float, dict[str, Any]] | None = None
        self._heap = HeapTrimmer()  # the C heap's free pages back to the system, among the chores

    # ------------------------------------------------------------------ control

    def stop(self) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        self._stop.set()

    def _submit(self, command: str, args: dict[str, Any]) -> Any:
        """Run ``command`` on the loop's thread and wait for its result (zenoh threads call this).

        Exactly once: a command the loop has not started within ``COMMAND_TIMEOUT_S`` is
        cancelled (it will never run) and answered :class:`CommandNotApplied`; one that
        started is waited for.

        Raises:
            CommandNotApplied: cancelled, nothing changed.
            RuntimeError: the daemon is stopping."""
        if self._stop.is_set():
            raise RuntimeError("the daemon is stopping")
        fut: Future = Future()
        self._commands.put((command, args, fut))
        try:
            return fut.result(timeout=COMMAND_TIMEOUT_S)
        except TimeoutError:
            if fut.cancel():
                self._log.warning("command_not_applied", command=command, waited_s=COMMAND_TIMEOUT_S)
                raise CommandNotApplied(
                    f"{command} not applied: the daemon was busy for {COMMAND_TIMEOUT_S:g} s and cancelled it; "
                    "nothing changed, send it again"
                ) from None
            return fut.result()  # it started just as we gave up: its answer is on its way

    def _on_control(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        return self._submit(command, args)

    def _grid(self) -> dict[str, Any]:
        return self._submit("grid", {})

    def _coverage_map(self) -> Any:
        cov = self._engine.coverage
        if cov is None:
            raise EstimationError("this daemon keeps no coverage map")
        self._update_coverage(flush=True)  # what is queued (the map's lag too) comes before the command
        return cov

    def _update_coverage(self, min_interval_s: float = COVERAGE_BATCH_S, flush: bool = False) -> None:
        """Paint the coverage map with the poses queued since the last batch (older than
        ``coverage.smooth_lag_s``, smoothed; ``flush``: all of them) and publish the coverage
        events it gives."""
        try:
            out = self._engine.update_coverage(min_interval_s, flush=flush)
        except Exception as exc:  # resilience boundary, as in _process
            self.counters["engine_errors"] += 1
            self._log.error("coverage_error", error=repr(exc))
            return
        if out.events:
            self._publisher.publish_events(out.events)
            self.counters["events"] += len(out.events)
        if out.coverage_changed:
            self._coverage_pending = True

    def _run_command(self, command: str, args: dict[str, Any], replay: bool = False) -> dict[str, Any]:
        """A control command, on the loop's thread (the engine is not thread-safe).
        ``replay``: re-apply a setting to a new engine (not counted).  A setting is
        recorded (to be re-applied after a stream restart) only once it succeeded."""
        eng = self._engine
        if command == "grid":
            now = time.monotonic()
            if self._grid_cache is not None and now - self._grid_cache[0] < GRID_MIN_INTERVAL_S:
                return self._grid_cache[1]
            grid = self._coverage_map().grid_payload()
            self._grid_cache = (now, grid)
            return grid
        if not replay:
            self.counters["commands"] += 1
        if command == "reset_coverage":
            self._coverage_map().reset()
            self._coverage_pending = True
            return {}
        if command == "new_track":
            events = list(self._coverage_map().new_track() or [])
            if events:
                self._publisher.publish_events(events)
                self.counters["events"] += len(events)
            self._coverage_pending = True
            return {"events": [e.get("event") for e in events]}
        if command == "set_pipe_od":
            eng.estimator.set_pipe_od(args["od_mm"])
            self._settings[command] = dict(args)
            return {"od_mm": args["od_mm"]}
        if command == "set_heading_hint":
            eng.estimator.set_heading_hint(args["heading_deg"])
            self._settings[command] = dict(args)
            return {"heading_deg": args["heading_deg"]}
        if command == "still_capture":
            event = eng.still_capture()  # the still_capture event (with its pose); EstimationError when not still
            self._publisher.publish_events([event])
            self.counters["events"] += 1
            return {k: v for k, v in event.items() if k not in ("event",)}
        raise ConfigurationError(f"unknown command {command!r}")

    def _drain_commands(self) -> None:
        while True:
            try:
                command, args, fut = self._commands.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue  # cancelled: its caller was told it was not applied
            try:
                fut.set_result(self._run_command(command, args))
            except Exception as exc:  # resilience boundary: every failure of a command is its answer
                if not isinstance(exc, (ConfigurationError, EstimationError, ValueError)):
                    self._log.error("command_failed", command=command, error=repr(exc))
                fut.set_exception(exc)

    # ------------------------------------------------------------------ device

    def _opener(self) -> Callable[[str], Any]:
        """``url -> Device``: :func:`cpe_service.devices.open_device` (sim: included), with
        the configured baud rate for serial ports."""
        from ..devices import open_device

        if self.config.simulated:
            return open_device
        baud = self.config["device"]["baudrate"]
        return lambda url: open_device(url, baudrate=baud) if not url.startswith("file:") else open_device(url)

    def _make_reader(self) -> Any:
        """The device wrapped in a :class:`drivers.reconnect.ReconnectingReader` that starts
        disconnected and keeps reopening it (following a serial port by USB serial number)."""
        from drivers.reconnect import ReconnectingReader
        from drivers.serial_port import DEFAULT_BAUDRATE

        dev = self.config["device"]
        # Every open on a thread of its own (background_open): a device that does not open
        # (a socket:// host that does not answer, a FIFO with no writer) never stalls the loop.
        kw = {
            "on_state": self._on_device_state,
            "backoff_initial_s": min(0.1, float(dev["reconnect_max_s"])),
            "backoff_max_s": float(dev["reconnect_max_s"]),
            "connect_now": True,
            "background_open": True,
        }
        url = self.url
        is_port = url.startswith("/") and not self.config.simulated
        if is_port and dev["baudrate"] == DEFAULT_BAUDRATE:
            return ReconnectingReader.for_serial(url, usb_serial_number=dev["usb_serial"] or None, **kw)
        return ReconnectingReader(url, self._opener(), watch_path=url if is_port else None, **kw)

    def _on_device_state(self, state: str, detail: str) -> None:
        """ReconnectingReader's callback (on the loop's thread, inside ``read``)."""
        if state == "device_back":
            self._chunks_since_back = 0
            if self._was_connected:
                self.counters["device_reconnects"] += 1
                self._device_event("device_back", port=detail)
                self._log.warning("device_back", url=detail)
            else:
                _log.info(logfmt("device_open", url=detail))
            self._was_connected = True
            self.state = "connected"
        elif state == "device_lost":
            if self._was_connected:
                self.counters["device_errors"] += 1
                self._device_event("device_lost", reason=detail)
                self._log.warning("device_lost", url=self.url, reason=detail)
                self.state = "lost"
            else:
                self.state = "connecting"
                self._log.info("device_opening", url=self.url)

    def _device_event(self, name: str, **details: Any) -> None:
        t_s = self._last_pose.get("t_s") if self._last_pose else None
        ev = {"t_s": t_s, "event": name, "url": self.url, **details}
        self._publisher.publish_events([ev])
        self.counters["events"] += 1

    # ------------------------------------------------------------------ the loop

    def _handle_bytes(self, data: bytes, now: float) -> bool:
        """Record, publish raw, process; True when poses came out."""
        self.counters["bytes"] += len(data)
        self.counters["chunks"] += 1
        self._rates["bytes"].add(len(data), now)
        if self._record is not None:
            self._record.write(data)  # queued: written and fsync'd on the writer's thread
        self._publisher.publish_raw(data)
        return self._process(data, now)

    def _process(self, data: bytes, now: float) -> bool:
        """Feed the engine and publish each update's pose and events as soon as it is
        computed (a read carrying several updates publishes the first before the
        estimator starts on the next); then paint the coverage map.  True when poses came out."""
        produced = False
        try:
            for out in self._engine.updates(data):
                if out.poses:
                    produced = True
                    self._publish_poses(out.poses, now)
                if out.events:
                    self._publisher.publish_events(out.events)
                    self.counters["events"] += len(out.events)
        except Exception as exc:  # the daemon's resilience boundary: whatever one chunk provokes
            # (a malformed record reaching a bug) is logged and counted; the next chunk goes on.
            self.counters["engine_errors"] += 1
            self._log.error("engine_error", error=repr(exc), bytes=len(data))
            _log.debug("engine error", exc_info=True)
            return produced
        self._update_coverage()
        self._watch_for_restart(data, produced, now)
        return produced

    def _publish_poses(self, poses: list[dict[str, Any]], now: float) -> None:
        """Publish poses (``run_id`` added), hand them to the .nde writer, count them."""
        for rec in poses:
            rec[RUN_ID] = self.run_id
        self._publisher.publish_poses(poses)
        self._to_nde(poses)
        self._last_pose = poses[-1]
        self._last_pose_at = now
        self.counters["poses"] += len(poses)
        self._rates["poses"].add(len(poses), now)

    def _watch_for_restart(self, data: bytes, had_poses: bool, now: float) -> None:
        """A device whose clock restarted (power cycle, firmware reset, a replay started
        again) sends ``seq``/``t_us`` from zero: the estimator would take every sample as
        late until device time passes where it was.  A ``seq`` backstep followed by
        ``RESTART_AFTER_S`` of bytes without a pose starts a new stream (see
        :meth:`_restart_stream`).  A duplicated packet is a backstep too, but the poses go on."""
        backsteps = int(self._engine.decoder.counters.get("seq_backsteps", 0))
        self._chunks_since_back += 1
        if backsteps > self._backsteps:
            self._backsteps = backsteps
            self._backstep_at = now
            # The first chunk after a reconnect is all new stream; otherwise the chunk with the
            # backstep also holds the old stream's tail, which the new decoder must not see.
            self._since_backstep = [data] if self._chunks_since_back == 1 else []
        elif self._backstep_at is not None:
            if had_poses:
                self._backstep_at = None
                self._since_backstep = []
            else:
                self._since_backstep.append(data)
        if self._backstep_at is not None and now - self._backstep_at >= RESTART_AFTER_S:
            self._restart_stream(now)

    def _restart_stream(self, now: float) -> None:
        """A fresh decoder and estimator for the new stream; the coverage map is kept (its
        open track ended), the control settings re-applied, and ``seq`` and ``t_s``
        continued so that subscribers see them increase."""
        from ..engine import Engine

        old = self._engine
        cov = old.coverage
        if cov is not None:
            self._update_coverage(flush=True)  # the old stream's last poses
            events = list(cov.new_track() or [])
            if events:
                self._publisher.publish_events(events)
        new = Engine(self.config)
        if cov is not None:
            new.coverage = cov
        self._engine = new
        for command, args in list(self._settings.items()):
            try:
                self._run_command(command, args, replay=True)
            except Exception as exc:  # resilience boundary: the new stream runs without that setting
                self._settings.pop(command, None)
                self._log.error("setting_not_reapplied", command=command, error=repr(exc))
        if self._last_pose is not None:
            self._seq_offset = int(self._last_pose["seq"]) + 1
            self._t_offset = float(self._last_pose["t_s"]) + max(now - self._last_pose_at, 0.0)
        new.set_stream_offsets(self._t_offset, self._seq_offset)  # the engine continues seq and t_s
        self._backsteps = 0
        self._backstep_at = None
        self.counters["stream_restarts"] += 1
        self._log.warning("device_restarted", url=self.url, seq_from=self._seq_offset, t_from_s=round(self._t_offset, 3))
        pending, self._since_backstep = self._since_backstep, []
        for chunk in pending:  # the new stream's first bytes, device info and events included
            self._process(chunk, now)

    def _flush_engine(self, now: float) -> None:
        """End of a finite stream (a file capture): the last filter updates."""
        try:
            out = self._engine.flush()
        except Exception as exc:  # resilience boundary, as in _process
            self._log.error("engine_error", error=repr(exc), at="flush")
            return
        if out.poses:
            self._publish_poses(out.poses, now)
        if out.events:
            self._publisher.publish_events(out.events)
            self.counters["events"] += len(out.events)
        self._coverage_pending = self._coverage_pending or out.coverage_changed

    def _publish_coverage(self) -> None:
        if not self._coverage_pending or not self._publisher.coverage_due():
            return
        if self._engine.coverage is None:
            self._coverage_pending = False
            return
        try:
            record = self._engine.coverage_record()
        except Exception as exc:  # resilience boundary, as in _process
            self._log.error("coverage_error", error=repr(exc))
            return
        self._publisher.publish_coverage(record, force=True)
        self._to_nde(record=record)
        self._coverage_pending = False

    def _to_nde(self, poses: list[dict[str, Any]] | None = None, record: dict[str, Any] | None = None,
                final: bool = False) -> None:
        """Hand poses / a coverage record to the live .nde writer (queued; its thread writes)."""
        if self._nde is None:
            return
        if poses:
            self._nde.add_poses(poses)
        if record is not None or final:
            cov = self._engine.coverage
            if cov is not None:
                self._nde.add_coverage(record if record is not None else cov.record(), cov, force=final)

    def status(self, now: float | None = None) -> dict[str, Any]:
        """The ``status`` message body."""
        now = time.monotonic() if now is None else now
        eng = self._engine
        decoder = eng.decoder
        info = decoder.device_info
        pose = self._last_pose or {}
        counters = dict(self.counters)
        counters.update({f"decoder_{k}": v for k, v in decoder.counters.items()})
        if self._publisher is not None:
            counters.update({f"published_{k}": v for k, v in self._publisher.counters.items()})
        if self._record is not None:
            counters.update({f"recording_{k}": v for k, v in self._record.counters.items()})
        opener = self._opener_thread
        est_stats = eng.estimator.stats
        return {
            "version": __version__,
            "run_id": self.run_id,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "started_utc": self.started_utc,
            "uptime_s": round(now - self._started, 3),
            "device": {
                "url": self.url,
                "state": self.state,
                "simulated": self.config.simulated,
                "info": _plain(info) if info is not None else None,
                "flags": sorted(decoder.flags),
            },
            "zenoh": {
                "mode": self.config["zenoh"]["mode"],
                "control": self.config["zenoh"]["control"],
                "session": opener.state if opener is not None else "opening",
            },
            "recording": str(self.config["device"]["record"]) or None,
            "counters": counters,
            "rates_hz": {
                "poses": round(self._rates["poses"].hz(now), 2),
                "bytes": round(self._rates["bytes"].hz(now), 1),
                **({"sensors": pose["rates_hz"]} if pose.get("rates_hz") else {}),
            },
            # A pose more than a second old says nothing about now.
            "quality": pose.get("quality") if now - self._last_pose_at <= 1.0 else ("lost" if pose else None),
            "flags": pose.get("flags", []) if now - self._last_pose_at <= 1.0 else (["no_recent_pose"] if pose else []),
            "estimator": _plain(est_stats) if isinstance(est_stats, dict) or is_dataclass(est_stats) else None,
            # why there is no pose on the pipe now (readings at rest that fit no pose), None when placed
            "refusal": (est_stats.get("refusal") or None) if isinstance(est_stats, dict) else None,
            "view": self._view_geometry(),
        }

    def _view_geometry(self) -> dict[str, Any]:
        """What a viewer needs to draw this probe on the unrolled pipe: the inspection
        array's width (mm, across body x) and its centre's offset from M (mm, body x and
        y), the pipe OD now (mm, after ``set_pipe_od``), and ``display.clock_view``."""
        probe = self.config["probe"]
        od = self._settings.get("set_pipe_od", {}).get("od_mm", self.config["pipe"]["od_mm"])
        return {
            "footprint_width_mm": float(probe["footprint_width_mm"]),
            "footprint_offset_mm": [float(v) for v in probe["footprint_offset_mm"]],
            "pipe_od_mm": float(od),
            "clock_view": self.config["display"]["clock_view"],
        }

    # ------------------------------------------------------------------ zenoh

    def _check_unique(self, session: Any) -> None:
        """Raise :class:`DuplicateProbe` when another daemon's ``cpe/<id>/alive`` token is
        up for longer than ``DUPLICATE_GRACE_S`` (a predecessor that just exited
        withdraws its token at once; one that is alive does not), naming it from its status."""
        from . import wire

        key = wire.key(self.probe_id, wire.ALIVE)
        deadline = time.monotonic() + DUPLICATE_GRACE_S
        while True:
            replies = [r for r in session.liveliness().get(key, timeout=DUPLICATE_QUERY_S) if r.ok is not None]
            if not replies or self._stop.is_set():
                return
            if time.monotonic() >= deadline:
                break
            self._stop.wait(0.5)
        who = "another daemon"
        for reply in session.get(wire.key(self.probe_id, wire.STATE), timeout=DUPLICATE_QUERY_S):
            if reply.ok is None:
                continue
            try:
                st = (wire.loads(reply.ok.payload.to_bytes()) or {}).get("status") or {}
            except ProtocolError:
                continue
            who = (
                f"run {st.get('run_id', '?')} on host {st.get('host', '?')} (pid {st.get('pid', '?')}, "
                f"started {st.get('started_utc', '?')}, device {(st.get('device') or {}).get('url', '?')})"
            )
            break
        raise DuplicateProbe(
            f"probe.id {self.probe_id!r} is already alive on this zenoh network: {clip(who, 300)}. "
            "Stop that daemon, or give this probe another probe.id"
        )

    def _make_publisher(self, session: Any) -> Any:
        """On the opener's thread, once the session is open: the duplicate check, then the
        publisher (its token last)."""
        from .publisher import Publisher

        self._check_unique(session)
        control = self.config["zenoh"]["control"]
        return Publisher(
            session,
            self.probe_id,
            publish_raw=bool(self.config["zenoh"]["publish_raw"]),
            on_control=None if control == "off" else self._on_control,
            grid=self._grid,
        )

    def _adopt_publisher(self) -> None:
        """On the loop: switch from :class:`_Offline` to the publisher the opener made."""
        opener = self._opener_thread
        if opener is None or not isinstance(self._publisher, _Offline):
            return
        try:
            publisher = opener.ready.get_nowait()
        except queue.Empty:
            return
        offline, self._publisher = self._publisher, publisher
        # The run's first event: subscribers see a restart, and the events' sequence starts
        # with something every subscriber gets (so a loss right after is detectable).
        t_s = self._last_pose.get("t_s") if self._last_pose else None
        publisher.publish_events([{"t_s": t_s, "event": "run_started", "run_id": self.run_id, "version": __version__,
                                   "url": self.url, "started_utc": self.started_utc}])
        self.counters["events"] += 1
        if offline.events:
            publisher.publish_events(list(offline.events))
        self._coverage_pending = True
        publisher.publish_status(self.status())
        self.notifier.status(f"publishing cpe/{self.probe_id}/ from {self.url}")
        _log.info(logfmt("publishing", probe=self.probe_id, unsent_poses=offline.counters["unsent_poses"]))

    # ------------------------------------------------------------------ lifetime

    def run(self) -> int:
        """Run until :meth:`stop`.  Returns 0.

        Raises:
            ConfigurationError: the recording file cannot be created, the zenoh
                configuration is refused, or another daemon has this probe id.
        """
        from drivers.capture import CaptureWriter

        from ..engine import Engine
        from ..numerics import limit_threads
        from .writer import BackgroundWriter
        from .zenoh_config import build_zenoh_config, exposure_warnings

        self._engine = Engine(self.config)
        pools = limit_threads()  # after the engine's imports loaded numpy's BLAS
        _log.debug(logfmt("numerics", pools=pools))
        build_zenoh_config(self.config, "service")  # a refused configuration is exit 2, before anything runs
        for text in exposure_warnings(self.config):
            _log.warning(logfmt("security", warning=text))
        rec_path = self.config["device"]["record"]
        if rec_path:
            try:
                capture = CaptureWriter(str(Path(rec_path)), self.url, __version__)
            except DeviceError as exc:
                raise ConfigurationError(f"device.record: {exc}") from exc
            self._record = BackgroundWriter(capture, name=str(rec_path))
        self._publisher = _Offline()
        # Other Python threads (the live view's asyncio loop, the .nde and recording writers, an
        # i2c:// transport's FIFO reader) hand the interpreter back within this, not the default
        # 5 ms: the loop's pose, and a FIFO read, wait for the GIL at most this long.
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_interval, SWITCH_INTERVAL_S))
        try:
            if self.config["nde"]["path"]:
                # the daemon wires the parts: the live .nde writer (report layer) is loaded only when asked for
                from ..report.nde import NdeError
                from ..report.nde.live import LiveNdeWriter

                try:
                    self._nde = LiveNdeWriter(self.config["nde"]["path"], self.config)
                except NdeError as exc:
                    raise ConfigurationError(f"nde.path: {exc}") from exc
            self._opener_thread = _SessionOpener(self, self._make_publisher)
            self._device = self._make_reader()
            self.notifier.ready(f"running cpe/{self.probe_id}/ from {self.url}; opening zenoh")
            _log.info(logfmt("started", probe=self.probe_id, url=self.url, version=__version__, run_id=self.run_id))
            self._loop()
        finally:
            self.state = "stopped"
            self.notifier.stopping()
            self._shutdown()
            sys.setswitchinterval(switch_interval)
        if self._opener_thread.error is not None:
            raise self._opener_thread.error
        return 0

    def _loop(self) -> None:
        wd = self.notifier.watchdog_interval_s
        next_status = 0.0
        next_wd = 0.0
        next_chores = 0.0
        eof_logged = False
        while not self._stop.is_set():
            self._adopt_publisher()
            self._drain_commands()
            data = self._device.read(READ_TIMEOUT_S)  # never raises: the reader reconnects
            produced = False
            if data:
                produced = self._handle_bytes(data, time.monotonic())
            elif self._device.eof:
                if not eof_logged:
                    _log.warning(logfmt("capture_finished", url=self.url, bytes=self.counters["bytes"]))
                    eof_logged = True
                    self._flush_engine(time.monotonic())
                self.state = "finished"
                self._stop.wait(READ_TIMEOUT_S)
            now = time.monotonic()
            # The periodic work (the coverage record, status, watchdog, the heap's trim) runs right after a
            # pose has left, when the next one is a filter period away, or while no bytes
            # come: never between a packet and the pose it completes (at most CHORES_LATE_S late).
            if not (produced or not data or now >= next_chores):
                continue
            next_chores = now + CHORES_LATE_S
            if now - self._last_pose_at > COVERAGE_IDLE_S and self._engine.coverage_pending:
                self._update_coverage(flush=True)  # the device went quiet: the lag would hold the last poses back
            self._publish_coverage()
            if now >= next_status:
                next_status = now + STATUS_PERIOD_S
                self._publisher.publish_status(self.status(now))
            if wd is not None and now >= next_wd:
                next_wd = now + wd
                self.notifier.watchdog()
            self._heap.maybe_trim(now)

    def _shutdown(self) -> None:
        """Within a second whatever the device or the disk do: queued commands answered,
        the device closed (an open stuck on its thread is abandoned), the recording closed
        (at most ``RECORD_CLOSE_S``), the token withdrawn, the session closed."""
        while True:
            try:
                _, _, fut = self._commands.get_nowait()
            except queue.Empty:
                break
            if fut.set_running_or_notify_cancel():
                fut.set_exception(RuntimeError("the daemon is stopping"))
        if self._nde is not None:
            try:
                self._to_nde(final=True)  # the coverage as it ends
            except Exception as exc:  # resilience boundary: the file still closes with its poses
                _log.error(logfmt("nde_final_coverage_failed", error=repr(exc)))
            self._nde.close()  # what is queued written, the file closed valid
        if self._device is not None:
            try:
                self._device.close()
            except (DeviceError, OSError) as exc:
                _log.debug("device close: %s", exc)
            self._device = None
        if self._record is not None:
            state = self._record.close(RECORD_CLOSE_S)
            if state != "durable":
                _log.error(logfmt("recording_not_synced", file=self._record.name, state=state,
                                  detail="the disk is slow: the OS finishes writing it"))
        if self._publisher is not None:
            self._publisher.close()  # withdraws the liveliness token
        opener = self._opener_thread
        if opener is not None:
            while True:  # made by the opener but not adopted yet
                try:
                    opener.ready.get_nowait().close()
                except queue.Empty:
                    break
            if opener.session is not None:
                opener.session.close()
        self.notifier.close()
        _log.info(logfmt("stopped", probe=self.probe_id, poses=self.counters["poses"], run_id=self.run_id))
