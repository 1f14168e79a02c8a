"""The processing engine: bytes -> records -> poses/events -> coverage.

``Engine(config).feed(data) -> Output(poses, events, coverage_changed)``
(ARCHITECTURE.md): ``drivers.protocol.Decoder`` -> ``Estimator`` ->
``CoverageMap`` (when :mod:`cpe_service.coverage` is available).  The same
object serves ``cpe process`` (a capture file, as fast as possible) and
``cpe run`` (a live device).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any

from .config import Config
from .estimation import Estimator

log = logging.getLogger(__name__)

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
    """

    def __init__(self, config: Config, coverage: bool = True) -> None:
        from drivers.protocol import Decoder

        self.config = config
        self.decoder = Decoder()
        self.estimator = Estimator(config)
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
        # Poses and events queued for the coverage map by deferred feeds.
        self._cov_poses: list[dict[str, Any]] = []
        self._cov_events: list[dict[str, Any]] = []

    def feed(self, data: bytes, *, defer_coverage: bool = False) -> Output:
        """Decode a chunk of the device's byte stream and process what it completes.

        With ``defer_coverage`` the poses and events are only queued for the
        coverage map, which :meth:`update_coverage` then runs: the daemon publishes
        the poses first and paints the map in batches, off the latency path.
        """
        self.bytes_in += len(data)
        records = self.decoder.feed(data)
        if not records:
            return Output()
        # Records are held until one of them is late enough to finish the next filter
        # update (the averager's due time; 1 us early, against rounding): feeding the
        # estimator earlier would only append them, at a fixed cost per feed that a live
        # device's small reads pay thousands of times a second.  What the estimator
        # produces, and when, is unchanged; the pose leaves with the packet completing it.
        held = self._held
        held.extend(records)
        if max(map(_T_US, records)) < self.estimator.averager.due_us - 1.0:
            return Output()
        self._held = []
        poses, events = self.estimator.feed(held)
        return self._finish(poses, events, defer_coverage)

    def flush(self) -> Output:
        """End of stream: emit the last updates (and run any queued coverage)."""
        held, self._held = self._held, []
        poses, events = self.estimator.feed(held) if held else ([], [])
        more_poses, more_events = self.estimator.flush()
        return self._finish(poses + more_poses, events + more_events, False)

    def update_coverage(self, min_interval_s: float = 0.0) -> Output:
        """Run the coverage map over what deferred feeds queued, once the queued poses
        span ``min_interval_s`` of device time (or any event is queued).  Returns the
        coverage events (``poses`` empty) and whether the coverage changed."""
        if self.coverage is None or not (self._cov_poses or self._cov_events):
            return Output()
        if not self._cov_events and min_interval_s > 0:
            span = self._cov_poses[-1]["t_s"] - self._cov_poses[0]["t_s"]
            if span < min_interval_s:
                return Output()
        poses, events = self._cov_poses, self._cov_events
        self._cov_poses, self._cov_events = [], []
        produced = list(self.coverage.update(poses, events))
        return Output([], produced, bool(getattr(self.coverage, "changed", bool(poses))))

    def _finish(self, poses: list[dict[str, Any]], events: list[dict[str, Any]], defer: bool) -> Output:
        if "no_device_info" in self.decoder.flags:
            for p in poses:
                if "no_device_info" not in p["flags"]:
                    p["flags"].append("no_device_info")
                    if p["quality"] == "ok":
                        p["quality"] = "degraded"
        out = Output(poses, events, False)
        if self.coverage is not None and (poses or events):
            self._cov_poses.extend(poses)
            self._cov_events.extend(events)
            if not defer:
                cov = self.update_coverage()
                out.events = events + cov.events
                out.coverage_changed = cov.coverage_changed
        return out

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
