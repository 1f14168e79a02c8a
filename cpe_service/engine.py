"""The processing engine: bytes -> records -> poses/events -> coverage.

``Engine(config).feed(data) -> Output(poses, events, coverage_changed)``
(ARCHITECTURE.md): ``drivers.protocol.Decoder`` -> ``Estimator`` ->
``CoverageMap`` (when :mod:`cpe_service.coverage` is available).  The same
object serves ``cpe process`` (a capture file, as fast as possible) and
``cpe run`` (a live device).

What the coverage map paints (docs/coverage.md, "What the map paints"):

* the poses as published, ``coverage.smooth_lag_s`` later and smoothed: the
  filter records what an RTS smoother needs (:mod:`.estimation.smoother`), and
  each batch of poses older than the lag is replaced by its smoothed estimate
  before it is painted (a fixed-lag smoother: each pose is painted with at
  least ``smooth_lag_s`` of the data after it).  ``smooth_lag_s = 0``: the
  poses as published, at once.  The published poses are never delayed.
* with ``coverage.backfill``, at each placement the poses from the contact to
  the acquisition, carried back by the gyroscope from the (smoothed) pose of
  the acquisition (:mod:`.estimation.backfill`), in place of the ``lost``
  poses published at those instants.
* ``Engine(config, smooth="full")`` (``cpe process --smooth``) keeps every
  pose and link and paints nothing until :meth:`Engine.flush`: then the whole
  session is smoothed (fixed-interval RTS per segment), back-filled and
  painted, and :attr:`Engine.session_poses` holds the smoothed session.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any

import numpy as np

from .config import Config
from .estimation import Estimator
from .estimation.backfill import MAX_BACKFILL_S, PlacementWindow
from .estimation.smoother import FilterHistory, smoothed_poses

log = logging.getLogger(__name__)

#: Device time (s) the ring of the fixed-lag smoother keeps beyond the lag.
LAG_MARGIN_S = 0.5
#: Device time (s) of the slices ``feed`` (not deferred) runs the coverage map on, as the daemon does.
SLICE_S = 0.1
DEG = math.pi / 180.0
_T_US = attrgetter("t_us")


@dataclass
class Output:
    """What one :meth:`Engine.feed` produced."""

    poses: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    coverage_changed: bool = False


class Engine:
    """Decoder -> Estimator -> CoverageMap.

    Args:
        config: a validated configuration.
        coverage: build the coverage map (if the coverage package is installed).
        smooth: ``"lag"`` (the live map: ``coverage.smooth_lag_s``) or ``"full"`` (the whole
            session smoothed at :meth:`flush`, ``cpe process --smooth``).
    """

    def __init__(self, config: Config, coverage: bool = True, smooth: str = "lag") -> None:
        from drivers.protocol import Decoder

        if smooth not in ("lag", "full"):
            raise ValueError(f"smooth must be 'lag' or 'full', got {smooth!r}")
        self.config = config
        self.decoder = Decoder()
        cov = config["coverage"]
        self.full = smooth == "full"
        self.lag_s = math.inf if self.full else float(cov["smooth_lag_s"])
        self.backfill = bool(cov["backfill"])
        rate = float(config["estimator"]["rate_hz"])
        history = None
        if self.full:
            history = FilterHistory(None, rate)
        elif coverage and self.lag_s > 0:
            history = FilterHistory(self.lag_s + LAG_MARGIN_S, rate)
        self.estimator = Estimator(config, history=history)
        self.history = history
        self.coverage = None
        if coverage:
            try:
                from .coverage import CoverageMap
            except ImportError as exc:  # the coverage layer is optional for processing
                log.info("coverage map not available: %s", exc)
            else:
                self.coverage = CoverageMap(config)
        self.bytes_in = 0
        self._held: list[Any] = []  # decoded records not given to the estimator yet (see feed)
        # Poses, events and placements queued for the coverage map (deferred feeds, the lag).
        self._cov_poses: list[dict[str, Any]] = []
        self._cov_events: list[dict[str, Any]] = []
        self._windows: list[PlacementWindow] = []
        self._t_newest = -math.inf  # device time (s) of the newest pose queued
        # Estimator feeds so far, and (feeds, min_interval_s) when update_coverage last found
        # nothing to paint: nothing it decides on changes between feeds, so the daemon's call
        # after every read (thousands a second) returns at once until the next feed.
        self._feeds = 0
        self._cov_idle: tuple[int, float] | None = None
        #: ``smooth="full"``: the smoothed session (after :meth:`flush`), with the back-fill.
        self.session_poses: list[dict[str, Any]] = []
        self._t_offset = 0.0
        self._seq_offset = 0

    def set_stream_offsets(self, t_offset_s: float, seq_offset: int) -> None:
        """Add ``t_offset_s`` to the time of every pose and event from here on, and ``seq_offset``
        to every pose's ``seq``: a daemon continuing the numbers of a device that restarted."""
        self._t_offset = float(t_offset_s)
        self._seq_offset = int(seq_offset)

    # ------------------------------------------------------------------ feeding

    def feed(self, data: bytes, *, defer_coverage: bool = False) -> Output:
        """Decode a chunk of the device's byte stream and process what it completes.

        With ``defer_coverage`` the poses and events are only queued for the
        coverage map, which :meth:`update_coverage` then runs: the daemon publishes
        the poses first and paints the map in batches, off the latency path.
        Without, the map is run as the daemon runs it: every :data:`SLICE_S` of
        device time (so that the fixed-lag map paints what the daemon's would).
        """
        records = self._due_records(data)
        if records is None:
            return Output()
        if defer_coverage or self.coverage is None or self.full:
            poses, events = self.estimator.feed(records)
            return self._finish(poses, events, defer_coverage)
        out = Output()
        for part in _slices(records, SLICE_S):
            poses, events = self.estimator.feed(part)
            o = self._finish(poses, events, False)
            out.poses.extend(o.poses)
            out.events.extend(o.events)
            out.coverage_changed = out.coverage_changed or o.coverage_changed
        return out

    def _due_records(self, data: bytes) -> list[Any] | None:
        """Decode ``data``; the records held so far once one of them finishes a filter update, else None.

        Records are held until one of them is late enough to finish the next filter
        update (the averager's due time; 1 us early, against rounding): feeding the
        estimator earlier would only append them, at a fixed cost per feed that a live
        device's small reads pay thousands of times a second.  What the estimator
        produces, and when, is unchanged; the pose leaves with the packet completing it."""
        self.bytes_in += len(data)
        records = self.decoder.feed(data)
        if not records:
            return None
        held = self._held
        held.extend(records)
        if max(map(_T_US, records)) < self.estimator.averager.due_us - 1.0:
            return None
        self._held = []
        return held

    def updates(self, data: bytes) -> Iterator[Output]:
        """:meth:`feed` with ``defer_coverage``, one :class:`Output` per filter update the
        chunk completes, as soon as it is computed: the daemon publishes each pose before
        the estimator starts on the next (a read that carries several updates, after the
        loop fell behind, no longer holds the first pose back for the others' cost).

        The held records are cut after each record whose device time reaches the next
        update's due time (the averager's ``due_us``, 1 us early as in :meth:`feed`), the
        last part keeping the tail; the estimator sees the records in stream order, each
        update computed as if the read had ended with the packet completing it (as a
        live device's reads mostly do).  The coverage map is only queued
        (:meth:`update_coverage`)."""
        held = self._due_records(data)
        if held is None:
            return
        averager = self.estimator.averager
        due = averager.due_us - 1.0
        # t_done[i]: the latest device time (us) among held[:i + 1]; a part ends at the first
        # record whose t_done reaches the due time (nothing before it completes an update)
        t_done = np.maximum.accumulate(np.fromiter(map(_T_US, held), float, len(held)))
        start, n = 0, len(held)
        while start < n:
            cut = int(np.searchsorted(t_done, due, side="left")) + 1 if math.isfinite(due) else n
            if cut >= n or cut <= start:
                cut = n  # the last part: the rest, tail included
            poses, events = self.estimator.feed(held[start:cut])
            start = cut
            yield self._finish(poses, events, True)
            due = averager.due_us - 1.0

    def flush(self) -> Output:
        """End of stream: emit the last updates and paint everything queued (smoothed as far
        as the data goes; ``smooth="full"``: the whole session)."""
        held, self._held = self._held, []
        poses, events = self.estimator.feed(held) if held else ([], [])
        more_poses, more_events = self.estimator.flush()
        out = self._finish(poses + more_poses, events + more_events, True)
        cov = self.update_coverage(flush=True)
        out.events = out.events + cov.events
        out.coverage_changed = cov.coverage_changed
        return out

    def update_coverage(self, min_interval_s: float = 0.0, *, flush: bool = False) -> Output:
        """Paint the coverage map with what is queued and older than ``coverage.smooth_lag_s``
        (smoothed), once that spans ``min_interval_s`` of device time (or holds an event);
        ``flush``: everything queued now.  Returns the coverage events (``poses`` empty) and
        whether the coverage changed."""
        if self.coverage is None or not (self._cov_poses or self._cov_events or self._windows):
            return Output()
        if self.full and not flush:
            return Output()
        idle = (self._feeds, float(min_interval_s))
        if not flush and idle == self._cov_idle:
            return Output()
        lag_cut = math.inf if flush else self._t_newest - self.lag_s
        cutoff = lag_cut
        if self.backfill and not flush:
            # what a placement would back-fill (the lost poses since the contact) waits for its
            # acquisition, so that the map is fed in time order (MAX_BACKFILL_S at most): a
            # placement that may come (settling now), or one acquired within the lag
            hold = self.estimator.backfill_from()
            if hold is not None:
                hold += self._t_offset
            for w in self._windows:
                if w.t_acquired + self._t_offset > lag_cut:
                    t = w.t_from + self._t_offset
                    hold = t if hold is None else min(hold, t)
            if hold is not None:
                cutoff = min(cutoff, max(hold, self._t_newest - MAX_BACKFILL_S) - 1e-6)
        poses, n_pose = self._cov_poses, _count_upto(self._cov_poses, cutoff)
        events = self._cov_events
        n_ev = sum(1 for e in events if not float(e.get("t_s", -math.inf)) > cutoff)
        if not flush and not n_ev:
            if not n_pose or (min_interval_s > 0 and poses[n_pose - 1]["t_s"] - poses[0]["t_s"] < min_interval_s):
                self._cov_idle = idle
                return Output()
        release, self._cov_poses = poses[:n_pose], poses[n_pose:]
        if n_ev == len(events):
            ev, self._cov_events = events, []
        else:
            ev = [e for e in events if not float(e.get("t_s", -math.inf)) > cutoff]
            self._cov_events = [e for e in events if float(e.get("t_s", -math.inf)) > cutoff]
        release = self._smooth(release)
        release = self._backfill(release, lag_cut)
        if self.full:
            self.session_poses = release
        produced = list(self.coverage.update(release, ev))
        return Output([], produced, bool(getattr(self.coverage, "changed", bool(release))))

    @property
    def coverage_pending(self) -> bool:
        """Poses or events wait for the coverage map (the lag, a deferred feed)."""
        return bool(self._cov_poses or self._cov_events or self._windows)

    def _finish(self, poses: list[dict[str, Any]], events: list[dict[str, Any]], defer: bool) -> Output:
        if self._t_offset or self._seq_offset:
            for rec in poses:
                rec["seq"] += self._seq_offset
                rec["t_s"] = round(rec["t_s"] + self._t_offset, 6)
            for rec in events:
                if isinstance(rec.get("t_s"), (int, float)):
                    rec["t_s"] = round(rec["t_s"] + self._t_offset, 6)
        if "no_device_info" in self.decoder.flags:
            for p in poses:
                if "no_device_info" not in p["flags"]:
                    p["flags"].append("no_device_info")
                    if p["quality"] == "ok":
                        p["quality"] = "degraded"
        windows = self.estimator.take_placements()
        self._feeds += 1  # the estimator changed: update_coverage decides afresh
        out = Output(poses, events, False)
        if self.coverage is not None and (poses or events or windows):
            self._cov_poses.extend(poses)
            self._cov_events.extend(events)
            if self.backfill:
                self._windows.extend(windows)
            if poses:
                self._t_newest = max(self._t_newest, float(poses[-1]["t_s"]))
            if not defer:
                cov = self.update_coverage()
                out.events = events + cov.events
                out.coverage_changed = cov.coverage_changed
        return out

    # ------------------------------------------------------------------ smoothing, back-fill

    def _smooth(self, poses: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """The on-pipe poses replaced by their smoothed estimates (from the filter's history)."""
        h = self.history
        if h is None or not poses:
            return poses
        t_from = next((float(p["t_s"]) for p in poses if p.get("on_pipe")), None)
        if t_from is None:
            return poses
        t_from -= self._t_offset + 1e-6  # the estimator's time
        sm = h.smooth(t_from)
        if not self.full:
            h.forget(t_from)
        est = self.estimator
        return smoothed_poses(poses, sm, est.pipe.radius_m, est.upstream_view, t_offset_s=self._t_offset)

    def _backfill(self, poses: list[dict[str, Any]], cutoff: float) -> list[dict[str, Any]]:
        """The placements whose acquisition is released: their back-filled poses in place of the
        poses published at those instants (off the pipe), time-ordered."""
        if not self._windows:
            return poses
        ready = [w for w in self._windows if w.t_acquired + self._t_offset <= cutoff]
        if not ready:
            return poses
        self._windows = [w for w in self._windows if w.t_acquired + self._t_offset > cutoff]
        times = [p["t_s"] for p in poses]
        lost_std = float(self.config["estimator"]["lost_std_deg"]) * DEG
        off = self._t_offset
        for w in ready:
            t_a = round(w.t_acquired + off, 6)
            i = bisect.bisect_left(times, t_a - 2e-6)
            if i >= len(poses) or abs(poses[i]["t_s"] - t_a) > 2e-6 or not w.updates:
                continue  # the acquisition's pose is not in this batch (painted as it was) or nothing to fill
            start = poses[i]
            cov = [[math.radians(start["omega_std_deg"]) ** 2, 0.0], [0.0, math.radians(start["alpha_std_deg"]) ** 2]]
            filled = w.poses(math.radians(start["omega_deg"]), math.radians(start["alpha_deg"]), _arr(cov), lost_std,
                             int(start["seq"]), off, self._seq_offset)
            lo = bisect.bisect_left(times, round(w.t_from + off, 6) - 2e-6)
            # the poses published at those instants (off the pipe, lost) give way to the back-fill
            poses = poses[:lo] + filled + poses[i:]
            times = [p["t_s"] for p in poses]
        return poses

    # ------------------------------------------------------------------ the rest

    def still_capture(self) -> dict[str, Any]:
        """The ``control`` command's still capture (see :meth:`Estimator.still_capture`)."""
        return self.estimator.still_capture()

    def coverage_record(self) -> dict[str, Any] | None:
        """The coverage record of CONVENTIONS, None without a coverage map."""
        return None if self.coverage is None else self.coverage.record()

    @property
    def stats(self) -> dict[str, Any]:
        """Decoder counters plus the estimator's statistics."""
        out: dict[str, Any] = dict(self.decoder.counters)
        out["decoder_flags"] = sorted(self.decoder.flags)
        out["estimator"] = dict(self.estimator.stats)
        out["bytes_in"] = self.bytes_in
        return out


def _arr(rows):
    import numpy as np

    return np.asarray(rows, dtype=float)


def _count_upto(items: list[dict[str, Any]], cutoff: float) -> int:
    """How many of the time-ordered items have ``t_s`` at or before ``cutoff`` (s)."""
    if cutoff == math.inf:
        return len(items)
    n = len(items)
    while n and not float(items[n - 1].get("t_s", -math.inf)) <= cutoff:
        n -= 1
    return n


def _slices(records: list, slice_s: float) -> list[list]:
    """Records cut where their device time crosses a multiple of ``slice_s`` (stream order kept)."""
    if len(records) < 2:
        return [records]
    step_us = slice_s * 1e6
    out: list[list] = []
    start = 0
    edge = (records[0].t_us // step_us + 1) * step_us
    for i in range(1, len(records)):
        if records[i].t_us >= edge:
            out.append(records[start:i])
            start = i
            edge = (records[i].t_us // step_us + 1) * step_us
    out.append(records[start:])
    return out
