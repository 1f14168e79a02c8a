"""Pose records from the tracking state: the reported pose, its sigma, quality and flags.

Quality: ``lost`` off the pipe (flag ``lifted``), without accelerometer data
for ``lost_after_s`` (``no_accel``), with the clock angle's sigma above
``lost_std_deg`` (``uncertain``) or when the integrity monitor finds the
model plainly not holding; ``degraded`` when a sensor is out (``one_sensor``
or ``s<i>_<fault>``), a sample saturated, no gyro, a data gap, the readings
gated for more than 0.1 s (``motion``), the incline does not match the
configured one (``incline_mismatch``) or the integrity monitor raises a cause
(``inconsistent``, ``off_model``, ``accelerating``: :mod:`.integrity`, which
also widens the reported covariance); ``ok`` otherwise.  The covariance is the
filter's (:mod:`.model`), no floor added.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..records import make_event, make_pose
from .encoders import EncoderTracker
from .incline import InclineEstimator
from .integrity import Verdict
from .tracking import Tracker

DEG = math.pi / 180.0


class PoseReporter:
    """Builds the pose records and numbers them.

    Args:
        params: the ``[estimator]`` section (numbers).
        sensor_ids: the enabled sensors.
        encoders: axial position.
        incline: the online incline check (its mismatch flags the poses, once as an event).
        upstream_view: the clock string as seen looking upstream.
        stats: the estimator's counters (``poses``, ``incline_estimate_deg``).
    """

    def __init__(
        self,
        params: dict[str, float],
        sensor_ids: tuple[int, ...],
        encoders: EncoderTracker,
        incline: InclineEstimator,
        upstream_view: bool,
        stats: dict[str, Any],
    ) -> None:
        self.p = params
        self.sensor_ids = sensor_ids
        self.encoders = encoders
        self.incline = incline
        self.upstream_view = upstream_view
        self.stats = stats
        self.seq = 0
        self.last: dict[str, Any] | None = None
        self.scanning = False
        self.track: int | None = None
        self.rates: dict[str, float] = {}
        self._incline_flagged = False

    def pose(
        self, t_s: float, tracker: Tracker, usable: tuple[int, ...], flags: list[str], no_accel_s: float,
        events: list[dict[str, Any]], verdict: Verdict | None = None,
    ) -> dict[str, Any]:
        """The pose record of this update (and the ``incline_mismatch`` event, once).

        Args:
            verdict: the integrity monitor's on this update: its causes become flags, its
                state lowers the quality, its scale widens the covariance."""
        f = tracker.filter
        quality = "ok"
        if not tracker.on_pipe:
            flags.insert(0, "lifted")
            last = self.last
            omega, alpha = (f.x[0], f.x[1])
            cov = np.diag([math.radians(last["omega_std_deg"]) ** 2, math.radians(last["alpha_std_deg"]) ** 2]) if last else np.eye(2)
            pose = self.make(t_s, omega, alpha, cov, "lost", flags, on_pipe=False, radius_m=tracker.pipe.radius_m)
            self.last = pose
            return pose
        # the reported covariance is the filter's: the accelerometer and gyro offsets are
        # states of the model, so what they leave is already in it
        cov = f.P[:2, :2].copy()
        if verdict is not None and verdict.causes:
            flags.extend(verdict.causes)
            cov *= verdict.cov_scale
            cov += np.eye(2) * verdict.cov_add
        omega_std = math.sqrt(cov[0, 0])
        if no_accel_s > float(self.p["lost_after_s"]):
            flags.append("no_accel")
            quality = "lost"
        elif omega_std > float(self.p["lost_std_deg"]) * DEG:
            flags.append("uncertain")
            quality = "lost"
        elif verdict is not None and verdict.state == "lost":
            quality = "lost"
        rep = self.incline.report()
        if rep.incline_rad is not None:
            self.stats["incline_estimate_deg"] = round(math.degrees(rep.incline_rad), 3)
            if rep.mismatch:
                flags.append("incline_mismatch")
                if not self._incline_flagged:
                    self._incline_flagged = True
                    events.append(make_event(
                        t_s, "incline_mismatch",
                        estimated_deg=round(math.degrees(rep.incline_rad), 2),
                        std_deg=round(math.degrees(rep.std_rad or 0.0), 2),
                        configured_deg=round(math.degrees(tracker.pipe.incline_rad), 2),
                    ))
        in_doubt = (
            len(usable) < len(self.sensor_ids) or "saturated" in flags or "no_gyro" in flags or "data_gap" in flags
            or tracker.gated_s > 0.1 or "incline_mismatch" in flags or (verdict is not None and verdict.state != "ok")
        )
        tracker.mark(in_doubt)
        if quality == "ok" and in_doubt:
            quality = "degraded"
            if len(usable) < len(self.sensor_ids) and not any(fl.startswith("s") and "_" in fl for fl in flags):
                flags.append("one_sensor")
            if tracker.gated_s > 0.1:
                flags.append("motion")
        pose = self.make(t_s, f.x[0], f.x[1], cov, quality, flags, on_pipe=True, radius_m=tracker.pipe.radius_m)
        self.last = pose
        return pose

    def make(
        self, t_s, omega, alpha, cov, quality, flags, on_pipe, radius_m: float, count: bool = True
    ) -> dict[str, Any]:
        """A pose record (angles rad, cov 2x2 [omega, alpha] rad^2); ``count``: a
        published pose (takes the next ``seq``), not a still capture's."""
        enc = self.encoders.state
        pose = make_pose(
            t_s=t_s,
            seq=self.seq if count else max(self.seq - 1, 0),
            omega_rad=float(omega),
            alpha_rad=float(alpha),
            omega_std_rad=math.sqrt(max(float(cov[0, 0]), 0.0)),
            alpha_std_rad=min(math.sqrt(max(float(cov[1, 1]), 0.0)), math.pi),
            radius_m=radius_m,
            quality=quality,
            flags=flags,
            axial_m=enc.axial_m,
            encoder_ticks=enc.ticks,
            on_pipe=on_pipe,
            scanning=self.scanning,
            track=self.track,
            rates_hz=self.rates,
            upstream_view=self.upstream_view,
        )
        if count:
            self.seq += 1
            self.stats["poses"] += 1
        return pose
