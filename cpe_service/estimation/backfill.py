"""Placement back-fill: the poses between touching the pipe and the acquisition.

A placement is acquired once the readings have settled (``estimator.settle_s``
of calm updates after the contact closed): the array touched the pipe that
long before the first pose, and the probe is often already being pushed.
Those updates are kept while the probe is off the pipe (:class:`PlacementRecorder`);
once the placement is acquired, the gyroscope carries the acquired pose
backwards over them (:meth:`PlacementWindow.poses`): with ``(omega_dot,
alpha_dot) = G(alpha)^+ w_B`` the pose rates of the body rate of each update
(:class:`.model.RateMap`),

    theta(t_{j-1}) = theta(t_j) - dt_j (omega_dot, alpha_dot)_j

from the contact instant (with a contact switch; without one, from the first
update of the calm run the acquisition averaged) up to the acquisition.  The
covariance grows backwards as a carried orientation's does: the gyro noise
over the time carried, the residual offset times that time, the scale error
times the angle turned.

Back-filled poses go into the coverage map (a track is painted from where the
array touched the pipe) and into ``cpe process --smooth``'s poses, flagged
``backfill``; they are never published on the live pose stream, which stays
causal.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..records import make_pose

#: Longest back-fill (s): a placement acquired later than this after the contact keeps only the last part.
MAX_BACKFILL_S = 2.0


@dataclass
class Update:
    """One update while the probe is off the pipe: what a back-filled pose needs."""

    t_s: float
    w_body: np.ndarray | None  # body rate, offsets removed (rad/s), None without a gyro
    axial_m: float | None
    ticks: int | None
    scanning: bool
    track: int | None
    rates_hz: dict[str, float]
    seq: int | None = None  # seq of the (lost) pose published at this update, None: none was


@dataclass
class PlacementWindow:
    """The updates from the contact to an acquisition, and what carrying them needs.

    Attributes:
        updates: the updates before the acquisition (oldest first).
        w_acquired: the body rate of the acquisition's own update (rad/s), None: no gyro.
        t_acquired: time (s) of the acquisition (its pose's ``t_s``).
        rate_map: the pipe's :class:`.model.RateMap` (body rate -> pose rates).
        noise_var, bias_var, scale_error: see :meth:`.tracking.Tracker.carry_noise`.
        radius_m, upstream_view: for the pose records.
    """

    updates: list[Update]
    w_acquired: np.ndarray | None
    t_acquired: float
    rate_map: Any
    noise_var: float
    bias_var: float
    scale_error: float
    radius_m: float
    upstream_view: bool

    @property
    def t_from(self) -> float:
        """Time (s) of the first back-filled pose (the acquisition's when there is none)."""
        return self.updates[0].t_s if self.updates else self.t_acquired

    def carry(self, omega: float, alpha: float, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Carry the pose (rad) at the acquisition, with its 2x2 covariance (rad^2), back over
        the window: (omega (N,), alpha (N,), var (N, 2)) at the updates' instants, oldest first."""
        ups = self.updates
        n = len(ups)
        om, al, var = np.empty(n), np.empty(n), np.empty((n, 2))
        w, a = float(omega), float(alpha)
        turned = 0.0
        elapsed = 0.0
        w_next = self.w_acquired
        t_next = self.t_acquired
        for j in range(n - 1, -1, -1):
            u = ups[j]
            # the mean rate of the update after j, over (t_j, t_{j+1}], carries theta(t_{j+1}) back to theta(t_j)
            dt = t_next - u.t_s
            if w_next is not None:
                rates, _ = self.rate_map.pose_rates(a, w_next)
                w -= dt * float(rates[0])
                a -= dt * float(rates[1])
                turned += dt * float(np.hypot(rates[0], rates[1]))
            elapsed += dt
            om[j] = w % (2.0 * math.pi)
            al[j] = math.pi - (math.pi - a) % (2.0 * math.pi)
            grow = self.noise_var * elapsed + self.bias_var * elapsed**2 + (self.scale_error * turned) ** 2
            var[j] = (cov[0, 0] + grow, cov[1, 1] + grow)
            w_next, t_next = u.w_body, u.t_s
        return om, al, var

    def poses(
        self, omega: float, alpha: float, cov: np.ndarray, lost_std_rad: float, first_seq: int,
        t_offset_s: float = 0.0, seq_offset: int = 0, flags=("backfill",),
    ) -> list[dict[str, Any]]:
        """The back-filled pose records, oldest first.

        Args:
            omega, alpha, cov: the pose at the acquisition (rad, 2x2 rad^2): the filter's, or the
                smoother's.
            lost_std_rad: above this omega 1-sigma a pose is ``lost`` (flag ``uncertain``).
            first_seq: ``seq`` of the acquisition's pose; an update that published no pose (the
                first placement) takes the numbers before it, counting back.
            t_offset_s, seq_offset: added to the times and to the published poses' ``seq`` (a
                daemon continuing the numbers of a restarted device).
        """
        om, al, var = self.carry(omega, alpha, cov)
        out = []
        n = len(self.updates)
        for j, u in enumerate(self.updates):
            std_w = math.sqrt(var[j, 0])
            quality, fl = ("ok", list(flags)) if std_w <= lost_std_rad else ("lost", [*flags, "uncertain"])
            out.append(make_pose(
                t_s=u.t_s + t_offset_s, seq=u.seq + seq_offset if u.seq is not None else first_seq - (n - j),
                omega_rad=float(om[j]),
                alpha_rad=float(al[j]), omega_std_rad=std_w, alpha_std_rad=min(math.sqrt(var[j, 1]), math.pi),
                radius_m=self.radius_m, quality=quality, flags=fl, axial_m=u.axial_m, encoder_ticks=u.ticks,
                on_pipe=True, scanning=u.scanning, track=u.track, rates_hz=u.rates_hz,
                upstream_view=self.upstream_view,
            ))
        return out


class PlacementRecorder:
    """Keeps the updates while the probe is off the pipe, for the next placement's back-fill.

    Args:
        rate_hz: update rate (sizes the buffer of :data:`MAX_BACKFILL_S`).
    """

    def __init__(self, rate_hz: float) -> None:
        self._updates: deque[Update] = deque(maxlen=max(1, int(round(MAX_BACKFILL_S * rate_hz))))

    def add(self, update: Update) -> None:
        self._updates.append(update)

    def clear(self) -> None:
        self._updates.clear()

    def t_of_last(self, n: int) -> float | None:
        """Time (s) of the first of the last ``n`` updates kept (None: none kept)."""
        if n <= 0 or not self._updates:
            return None
        return self._updates[-min(n, len(self._updates))].t_s

    def window(self, t_from: float | None, n_last: int | None) -> list[Update]:
        """The updates kept at or after ``t_from`` (s; the contact instant), or the last ``n_last``
        of them (the calm run the acquisition averaged; no contact switch); then cleared."""
        ups = list(self._updates)
        self._updates.clear()
        if t_from is not None:
            return [u for u in ups if u.t_s >= t_from - 1e-9]
        if n_last is not None and n_last > 0:
            return ups[-n_last:]
        return []
