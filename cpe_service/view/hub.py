"""What the view knows of each probe, and the pages it feeds.

:class:`Hub` receives the records of :mod:`cpe_service.client` callbacks (on
zenoh's threads: they are only appended to an inbox, a thread-safe deque) and
works on them on the view's asyncio loop every :data:`TICK_S`:

- per probe (:class:`ProbeState`): the latest pose, coverage, status and grid,
  the last :data:`MAX_EVENTS` events in words, the pose rate, the decimated
  path of M per track (:class:`Trail`, for the map and for late-opened pages)
  and every pose spooled to disk (:class:`~cpe_service.view.spool.PoseSpool`);
- per open page (:class:`Page`): a bounded queue of JSON messages.  Poses go out
  in one batch per tick; a page that falls :data:`PAGE_QUEUE` messages behind
  is not waited for: its queue is emptied and it is sent a fresh snapshot.

Nothing here blocks the loop: the grid (``coverage/grid``) is asked for on a
worker thread when a coverage record arrives, one query at a time per probe.

Message types sent to a probe's page (JSON objects, ``type`` first):
``snapshot`` (everything, on connect and on resync), ``poses`` (``poses``: pose
records with ``flag_words``; ``trail``: new path points ``[track, axial_mm,
omega_deg, starts_a_piece]``), ``coverage``, ``grid``, ``status``, ``event``, ``alive``,
``trail_reset`` (the coverage was reset or the daemon restarted).  To the site
page: ``site`` (``probes``: :meth:`ProbeState.summary` of each alive probe).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from array import array
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, fields, is_dataclass
from typing import Any

from ..client import Coverage, Event, Liveliness, Pose, Status
from ..service.ratelog import RateLimitedLog
from .spool import PoseSpool
from .words import describe_event, describe_flags, event_level

_log = logging.getLogger("cpe.view")

TICK_S = 0.02  # how often the inbox is worked through and poses sent (adds at most this to the latency)
MAX_EVENTS = 200  # events kept per probe for late-opened pages
PAGE_QUEUE = 400  # messages a page may fall behind before it is resynchronised
TRAIL_STEP_MM = 5.0  # a path point every this much axial motion ...
TRAIL_STEP_DEG = 0.5  # ... or this much clock motion
TRAIL_MAX_POINTS = 60_000  # per probe (about 300 m of scanning at 5 mm)
TRAIL_BREAK_DEG = 20.0  # a clock jump larger than this between kept points starts a new piece
SITE_PERIOD_S = 0.5
RATE_WINDOW_S = 2.0


_POSE_FIELDS = tuple(f.name for f in fields(Pose) if f.name not in ("probe_id", "extra"))


def pose_dict(pose: Pose) -> dict[str, Any]:
    """A pose as sent (:meth:`Pose.to_dict`'s result, without its per-call field lookup: 100 Hz)."""
    d = {k: getattr(pose, k) for k in _POSE_FIELDS}
    d["flags"] = list(pose.flags)
    d.update(pose.extra)
    return d


def record_dict(rec: Any) -> dict[str, Any]:
    """A typed client record (Pose, Coverage, Status, Event) as the JSON object sent."""
    if isinstance(rec, Pose):
        return pose_dict(rec)
    if isinstance(rec, Event):
        return {"t_s": rec.t_s, "event": rec.event, **rec.details}
    if not is_dataclass(rec):
        raise TypeError(f"not a client record: {type(rec).__name__}")
    d = asdict(rec)
    d.pop("probe_id", None)
    d.update(d.pop("extra", {}) or {})
    return d


def dumps(obj: Any) -> str:
    """Strict JSON text (NaN and infinities as null)."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False)


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _older(pose: Pose, last: dict[str, Any]) -> bool:
    """``pose`` is ``last`` again, or older than it (same daemon run: lower seq and stamp)."""
    seq, stamp = last.get("seq"), last.get("stamp_ns")
    if seq is None or stamp is None:
        return False
    return pose.seq <= seq and pose.stamp_ns <= stamp


class Trail:
    """The path of M on the chart, per track, decimated to a point every
    :data:`TRAIL_STEP_MM` / :data:`TRAIL_STEP_DEG`; at most ``max_points`` kept (oldest
    pieces dropped first).  Points: axial mm, omega deg."""

    def __init__(self, max_points: int = TRAIL_MAX_POINTS) -> None:
        self.max_points = max_points
        self.pieces: deque[tuple[int, array, array]] = deque()  # (track, axial_mm, omega_deg)
        self._points = 0
        self._last: tuple[int, float, float] | None = None
        self._broken = True

    def clear(self) -> None:
        self.pieces.clear()
        self._points = 0
        self._last = None
        self._broken = True

    def add(self, pose: Pose) -> tuple[int, float, float, int] | None:
        """Feed a pose; returns the point kept, if any: ``(track, axial_mm, omega_deg, fresh)``
        (``fresh`` 1 when it starts a new piece of path)."""
        usable = (
            pose.on_pipe is not False
            and pose.scanning is not False
            and pose.quality != "lost"
            and pose.axial_mm is not None
            and pose.omega_deg is not None
            and math.isfinite(pose.axial_mm)
            and math.isfinite(pose.omega_deg)
        )
        if not usable:
            self._broken = True
            return None
        track = int(pose.track) if pose.track is not None else 0
        x, w = float(pose.axial_mm), float(pose.omega_deg)
        last = self._last
        if last is not None and not self._broken and last[0] == track:
            dw = (w - last[2] + 180.0) % 360.0 - 180.0
            if abs(x - last[1]) < TRAIL_STEP_MM and abs(dw) < TRAIL_STEP_DEG:
                return None
            if abs(dw) > TRAIL_BREAK_DEG:
                self._broken = True
        fresh = self._broken or last is None or last[0] != track
        if fresh:
            self.pieces.append((track, array("f"), array("f")))
            self._broken = False
        piece = self.pieces[-1]
        piece[1].append(x)
        piece[2].append(w)
        self._points += 1
        self._last = (track, x, w)
        while self._points > self.max_points and len(self.pieces) > 1:
            self._points -= len(self.pieces.popleft()[1])
        return (track, round(x, 1), round(w, 2), int(fresh))

    def to_json(self) -> list[dict[str, Any]]:
        """Every piece: ``{"track", "axial_mm": [...], "omega_deg": [...]}``."""
        return [
            {"track": t, "axial_mm": [round(v, 1) for v in xs], "omega_deg": [round(v, 2) for v in ws]}
            for t, xs, ws in self.pieces
        ]


class Page:
    """One open page: a bounded queue of messages its WebSocket handler sends."""

    def __init__(self, probe_id: str | None) -> None:
        self.probe_id = probe_id
        self.queue: asyncio.Queue[str] = asyncio.Queue(PAGE_QUEUE)
        self.resyncs = 0

    def send(self, text: str) -> bool:
        """Queue a message; False when the page is too far behind (the caller resyncs it)."""
        try:
            self.queue.put_nowait(text)
            return True
        except asyncio.QueueFull:
            return False


class ProbeState:
    """One probe as the view knows it (see the module doc)."""

    def __init__(self, probe_id: str, spool: PoseSpool, clock: Callable[[], float] = time.monotonic) -> None:
        self.probe_id = probe_id
        self.alive: bool | None = None
        self.alive_changed_ns: int | None = None
        self.pose: dict[str, Any] | None = None
        self.coverage: dict[str, Any] | None = None
        self.status: dict[str, Any] | None = None
        self.grid: dict[str, Any] | None = None
        self.grid_error: str | None = None
        self.events: deque[dict[str, Any]] = deque(maxlen=MAX_EVENTS)
        self.trail = Trail()
        self.spool = spool
        self.poses_received = 0
        self._arrivals: deque[tuple[float, int]] = deque()  # (monotonic s, poses) per batch, last 2 s
        self._arrived_n = 0
        self._clock = clock
        self.grid_inflight = False
        self.grid_dirty = False
        self.pages: set[Page] = set()

    def arrived(self, n: int, now: float) -> None:
        """``n`` poses arrived at monotonic ``now``."""
        a = self._arrivals
        a.append((now, n))
        self._arrived_n += n
        while len(a) > 1 and now - a[0][0] > RATE_WINDOW_S:
            self._arrived_n -= a.popleft()[1]

    def pose_rate_hz(self) -> float:
        """Poses per second received over the last :data:`RATE_WINDOW_S` (0 when none for 1 s)."""
        a = self._arrivals
        now = self._clock()
        if len(a) < 2 or now - a[-1][0] > 1.0:
            return 0.0
        # the poses after the first batch, over the time since it
        return (self._arrived_n - a[0][1]) / max(a[-1][0] - a[0][0], 1e-9)

    def last_pose_age_s(self) -> float | None:
        return self._clock() - self._arrivals[-1][0] if self._arrivals else None

    def snapshot(self) -> dict[str, Any]:
        return {
            "type": "snapshot",
            "probe": self.probe_id,
            "alive": self.alive,
            "alive_changed_ns": self.alive_changed_ns,
            "pose": self.pose,
            "coverage": self.coverage,
            "status": self.status,
            "grid": self.grid,
            "grid_error": self.grid_error,
            "events": list(self.events),
            "trail": self.trail.to_json(),
            "pose_rate_hz": round(self.pose_rate_hz(), 1),
        }

    def summary(self) -> dict[str, Any]:
        """One line of the site page."""
        pose, cov, st = self.pose or {}, self.coverage or {}, self.status or {}
        dev = st.get("device") or {}
        return {
            "probe": self.probe_id,
            "alive": self.alive,
            "quality": pose.get("quality"),
            "flag_words": pose.get("flag_words", []),
            "omega_deg": pose.get("omega_deg"),
            "omega_std_deg": pose.get("omega_std_deg"),
            "clock": pose.get("clock"),
            "axial_mm": pose.get("axial_mm"),
            "track": pose.get("track"),
            "covered_fraction": cov.get("covered_fraction"),
            "gaps": len(cov.get("gaps") or []),
            "tracks": len(cov.get("tracks") or []),
            "device_state": dev.get("state"),
            "device_url": dev.get("url"),
            "pose_rate_hz": round(self.pose_rate_hz(), 1),
            "last_pose_age_s": None if self.last_pose_age_s() is None else round(self.last_pose_age_s(), 1),
        }


class Hub:
    """Every probe's state and every open page, on one asyncio loop.

    Args:
        loop: the loop everything runs on (callbacks from other threads only append to the inbox).
        fetch_grid: ``probe_id -> grid payload`` (blocking; run on a worker thread of ``executor``,
            the loop's default when None).
        spool_factory: ``() -> PoseSpool`` for a new probe.
        probe_filter: the only probe to keep (None: every probe).
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        fetch_grid: Callable[[str], dict[str, Any]],
        spool_factory: Callable[[], PoseSpool] = PoseSpool,
        probe_filter: str | None = None,
        executor: Any = None,
    ) -> None:
        self.loop = loop
        self._executor = executor
        self._fetch_grid = fetch_grid
        self._spool_factory = spool_factory
        self.probe_filter = probe_filter
        self.probes: dict[str, ProbeState] = {}
        self.site_pages: set[Page] = set()
        self._inbox: deque[tuple[str, Any]] = deque()
        self._log = RateLimitedLog(_log)
        self._timer: asyncio.TimerHandle | None = None
        self._next_site = 0.0
        self._site_text = ""
        self._closed = False
        self.counters = {"poses": 0, "messages": 0, "resyncs": 0, "grid_queries": 0, "grid_errors": 0, "duplicates": 0}

    # ------------------------------------------------------------ client callbacks (any thread)

    def on_pose(self, pose: Pose) -> None:
        self._inbox.append(("pose", pose))

    def on_coverage(self, cov: Coverage) -> None:
        self._inbox.append(("coverage", cov))

    def on_event(self, ev: Event) -> None:
        self._inbox.append(("event", ev))

    def on_status(self, st: Status) -> None:
        self._inbox.append(("status", st))

    def on_alive(self, lv: Liveliness) -> None:
        self._inbox.append(("alive", lv))

    # ------------------------------------------------------------ the loop

    def start(self) -> None:
        self._timer = self.loop.call_later(TICK_S, self._tick)

    def close(self) -> None:
        self._closed = True
        if self._timer is not None:
            self._timer.cancel()
        for st in self.probes.values():
            st.spool.close()

    def state(self, probe_id: str, create: bool = False) -> ProbeState | None:
        st = self.probes.get(probe_id)
        if st is None and create and (self.probe_filter is None or probe_id == self.probe_filter):
            st = self.probes[probe_id] = ProbeState(probe_id, self._spool_factory())
        return st

    def _tick(self) -> None:
        if self._closed:
            return
        try:
            self.work()
        except Exception as exc:  # the view's resilience boundary: a bad record must not stop the pages
            self._log.error("view_tick_failed", error=repr(exc))
            _log.debug("tick failed", exc_info=True)
        self._timer = self.loop.call_later(TICK_S, self._tick)

    def work(self) -> None:
        """Work through the inbox: update the states, send to the pages."""
        batches: dict[str, list[Pose]] = {}
        n = len(self._inbox)
        for _ in range(n):
            kind, rec = self._inbox.popleft()
            if kind == "pose":
                batches.setdefault(rec.probe_id, []).append(rec)
                continue
            # keep the order: a pose batch goes out before what followed it
            if rec.probe_id in batches:
                self._poses(rec.probe_id, batches.pop(rec.probe_id))
            getattr(self, f"_{kind}")(rec)
        for probe_id, poses in batches.items():
            self._poses(probe_id, poses)
        now = time.monotonic()
        if self.site_pages and now >= self._next_site:
            self._next_site = now + SITE_PERIOD_S
            text = dumps({"type": "site", "probes": self.site_summaries()})
            if text != self._site_text:
                self._site_text = text
                for page in list(self.site_pages):
                    if not page.send(text):
                        self._resync(page)

    def site_summaries(self) -> list[dict[str, Any]]:
        return [st.summary() for _, st in sorted(self.probes.items()) if st.alive]

    def _broadcast(self, st: ProbeState, msg: dict[str, Any]) -> None:
        if st.pages:
            self._broadcast_text(st, dumps(msg))

    def _broadcast_text(self, st: ProbeState, text: str) -> None:
        self.counters["messages"] += 1
        for page in list(st.pages):
            if not page.send(text):
                self._resync(page)

    def _resync(self, page: Page) -> None:
        """A page too far behind: drop what it has queued, send it everything afresh."""
        self.counters["resyncs"] += 1
        page.resyncs += 1
        while not page.queue.empty():
            page.queue.get_nowait()
        if page.probe_id is None:
            page.send(dumps({"type": "site", "probes": self.site_summaries()}))
        else:
            st = self.state(page.probe_id)
            page.send(dumps(st.snapshot() if st is not None else {"type": "snapshot", "probe": page.probe_id}))

    def _poses(self, probe_id: str, poses: list[Pose]) -> None:
        st = self.state(probe_id, create=True)
        if st is None:
            return
        now = time.monotonic()
        out, points, rows = [], [], []
        last = st.pose
        for p in poses:
            if last is not None and _older(p, last):
                # the late-join answer of ``state`` and the live stream can both carry the
                # latest pose: a pose seen already (or older) is dropped
                self.counters["duplicates"] += 1
                continue
            d = pose_dict(p)
            last = d
            if p.flags:
                d["flag_words"] = describe_flags(p.flags)
            out.append(d)
            rows.append(d)
            pt = st.trail.add(p)
            if pt is not None:
                points.append(pt)
        if not out:
            return
        st.arrived(len(out), now)
        st.poses_received += len(out)
        self.counters["poses"] += len(out)
        st.pose = out[-1]
        text = dumps(out)  # once, for the spool and the pages
        st.spool.add(rows, text)
        if st.pages:
            self._broadcast_text(
                st,
                f'{{"type":"poses","poses":{text},"trail":{dumps(points)},"pose_rate_hz":{round(st.pose_rate_hz(), 1)}}}',
            )

    def _coverage(self, cov: Coverage) -> None:
        st = self.state(cov.probe_id, create=True)
        if st is None:
            return
        d = record_dict(cov)
        old = st.coverage
        if old is not None and (
            len(d.get("tracks") or []) < len(old.get("tracks") or [])
            or (d.get("covered_area_mm2") or 0) < (old.get("covered_area_mm2") or 0)
        ):
            # reset_coverage, or a new daemon: the old path no longer belongs to this map
            st.trail.clear()
            self._broadcast(st, {"type": "trail_reset"})
        st.coverage = d
        self._broadcast(st, {"type": "coverage", "coverage": d})
        self._want_grid(st)

    def _status(self, s: Status) -> None:
        st = self.state(s.probe_id, create=True)
        if st is None:
            return
        st.status = record_dict(s)
        st.spool.flush()
        self._broadcast(st, {"type": "status", "status": st.status, "pose_rate_hz": round(st.pose_rate_hz(), 1)})

    def _event(self, ev: Event) -> None:
        st = self.state(ev.probe_id, create=True)
        if st is None:
            return
        self._add_event(st, record_dict(ev))

    def _add_event(self, st: ProbeState, d: dict[str, Any]) -> None:
        name = str(d.get("event"))
        d["text"] = describe_event(name, d)
        d["level"] = event_level(name)
        d["received_ns"] = time.time_ns()
        st.events.append(d)
        self._broadcast(st, {"type": "event", "event": d})

    def _alive(self, lv: Liveliness) -> None:
        st = self.state(lv.probe_id, create=True)
        if st is None or st.alive == lv.alive:
            return
        was = st.alive
        st.alive = lv.alive
        st.alive_changed_ns = time.time_ns()
        self._broadcast(st, {"type": "alive", "alive": lv.alive, "alive_changed_ns": st.alive_changed_ns})
        if not lv.alive:
            self._add_event(st, {"t_s": None, "event": "daemon_stopped", "message": "the daemon stopped (its alive token is gone)"})
        elif was is False:
            self._add_event(st, {"t_s": None, "event": "daemon_back", "message": "the daemon is back"})
        self._next_site = 0.0

    # ------------------------------------------------------------ the grid

    def _want_grid(self, st: ProbeState) -> None:
        if st.alive is False:
            return
        if st.grid_inflight:
            st.grid_dirty = True
            return
        st.grid_inflight = True
        st.grid_dirty = False
        self.counters["grid_queries"] += 1
        fut = self.loop.run_in_executor(self._executor, self._fetch_grid, st.probe_id)
        fut.add_done_callback(lambda f: self._grid_done(st, f))

    def _grid_done(self, st: ProbeState, fut: asyncio.Future) -> None:
        st.grid_inflight = False
        if self._closed or fut.cancelled():
            return
        exc = fut.exception()
        if exc is not None:
            self.counters["grid_errors"] += 1
            st.grid_error = str(exc)
            self._log.warning("grid_query_failed", probe=st.probe_id, error=exc)
        else:
            st.grid = fut.result()
            st.grid_error = None
            self._broadcast(st, {"type": "grid", "grid": st.grid})
        if st.grid_dirty:
            self._want_grid(st)

    # ------------------------------------------------------------ pages

    def attach(self, probe_id: str | None) -> Page:
        """A new page (``probe_id`` None: the site page), sent its first message."""
        page = Page(probe_id)
        if probe_id is None:
            self.site_pages.add(page)
            page.send(dumps({"type": "site", "probes": self.site_summaries()}))
        else:
            st = self.state(probe_id, create=True)
            if st is not None:
                st.pages.add(page)
                page.send(dumps(st.snapshot()))
        return page

    def detach(self, page: Page) -> None:
        if page.probe_id is None:
            self.site_pages.discard(page)
        else:
            st = self.state(page.probe_id)
            if st is not None:
                st.pages.discard(page)
