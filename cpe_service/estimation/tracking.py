"""The tracking state machine: is the probe on the pipe, and is the filter following it.

States (:class:`TrackState`) and the triggers that move between them
(:class:`Trigger`) are written as one table, :data:`TRANSITIONS` (also in
``docs/estimation.md``; a test checks that the two agree).  A trigger that
the table does not list for the current state leaves the state unchanged.

* ``searching``: never placed; nothing is published.  The calm updates
  since the last contact (the settle window) are averaged for the first
  acquisition, whose side of the pipe comes from ``probe.heading_hint_deg``.
* ``tracking``: on the pipe, the filter runs, the pose is ``ok``.
* ``degraded``: on the pipe, the filter runs, but something the pose
  depends on is missing or in doubt (a sensor out, saturation, a gap, the
  readings gated for more than 0.1 s, an incline mismatch): ``degraded``.
* ``lifted``: off the pipe (contact switch, or a body rotation the pipe
  model cannot make): the gyroscope carries the body orientation
  (:class:`~.acquisition.OrientationCarrier`), poses are ``lost``; a
  placement re-acquires with the side of the carried orientation.
* ``reacquiring``: still on the pipe, but the filter's state is no longer
  a measure of the pose (diverged: readings rejected while the probe is
  still; a data gap; the pipe's OD changed; a numerical failure): at the next
  update the pose is acquired again from the inverse model, fused with the
  orientation the gyroscope carried.  If that fails the probe is ``lifted``.
"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from typing import Any

import numpy as np

from ..contact.geometry import Pipe, Probe, body_rotation
from ..errors import EstimationError, GeometryError
from ..records import make_event
from .acquisition import Acquirer, OrientationCarrier, rotation_angle
from .incline import InclineEstimator
from .model import PoseFilter
from .noise import NoiseModel
from .smoother import FilterHistory
from .stillness import GyroBiasAtRest, Stillness
from .ukf import wrap_pi
from .update import UpdateInput

log = logging.getLogger(__name__)

DEG = math.pi / 180.0


class TrackState(str, enum.Enum):
    """Where the tracking stands (the values are the names used in docs and stats)."""

    SEARCHING = "searching"
    TRACKING = "tracking"
    DEGRADED = "degraded"
    LIFTED = "lifted"
    REACQUIRING = "reacquiring"


class Trigger(str, enum.Enum):
    """What moves the state machine."""

    PLACED = "placed"  # an acquisition succeeded (first placement or after a lift)
    SUSPECT = "suspect"  # a pose input is missing or in doubt
    CLEARED = "cleared"  # nothing in doubt any more
    LIFT = "lift"  # contact switch open, or an off-model rotation without a switch
    DIVERGED = "diverged"  # readings rejected for reacquire_after_s while still and steady
    DATA_GAP = "data_gap"  # no data for more than reacquire_after_s
    PIPE_CHANGED = "pipe_changed"  # set_pipe_od
    FILTER_ERROR = "filter_error"  # a sigma point left the poses on three contacts, or a singular update
    REACQUIRED = "reacquired"  # the re-acquisition succeeded
    REACQUIRE_FAILED = "reacquire_failed"  # it did not: treated as a lift


S, T = TrackState, Trigger
#: (state, trigger) -> next state.  Anything not listed keeps the state.
TRANSITIONS: dict[tuple[TrackState, Trigger], TrackState] = {
    (S.SEARCHING, T.PLACED): S.TRACKING,
    (S.TRACKING, T.SUSPECT): S.DEGRADED,
    (S.DEGRADED, T.CLEARED): S.TRACKING,
    (S.TRACKING, T.LIFT): S.LIFTED,
    (S.DEGRADED, T.LIFT): S.LIFTED,
    (S.TRACKING, T.DIVERGED): S.REACQUIRING,
    (S.DEGRADED, T.DIVERGED): S.REACQUIRING,
    (S.TRACKING, T.DATA_GAP): S.REACQUIRING,
    (S.DEGRADED, T.DATA_GAP): S.REACQUIRING,
    (S.TRACKING, T.PIPE_CHANGED): S.REACQUIRING,
    (S.DEGRADED, T.PIPE_CHANGED): S.REACQUIRING,
    (S.TRACKING, T.FILTER_ERROR): S.REACQUIRING,
    (S.DEGRADED, T.FILTER_ERROR): S.REACQUIRING,
    (S.REACQUIRING, T.REACQUIRED): S.TRACKING,
    (S.REACQUIRING, T.REACQUIRE_FAILED): S.LIFTED,
    (S.REACQUIRING, T.LIFT): S.LIFTED,
    (S.LIFTED, T.PLACED): S.TRACKING,
}
del S, T

#: States in which the filter runs (the probe is on the pipe).
ON_PIPE = frozenset({TrackState.TRACKING, TrackState.DEGRADED, TrackState.REACQUIRING})


class StateMachine:
    """The current :class:`TrackState` and its history of changes."""

    def __init__(self) -> None:
        self.state = TrackState.SEARCHING
        self.changes = 0

    def fire(self, trigger: Trigger) -> TrackState:
        """Apply a trigger; the state after it (unchanged when the table has no entry)."""
        new = TRANSITIONS.get((self.state, trigger))
        if new is not None and new is not self.state:
            self.state = new
            self.changes += 1
        return self.state

    @property
    def on_pipe(self) -> bool:
        return self.state in ON_PIPE


class Tracker:
    """Runs the state machine and, on the pipe, the filter: one :meth:`step` per update.

    Args:
        params: the ``[estimator]`` section (numbers).
        sensor_ids: the enabled sensors.
        probe, pipe: geometry (SI).
        mounts: R_BS by sensor index.
        g: gravity (m/s^2).
        heading_hint_rad: the nominal heading (first placement).
        lever_m: the accelerometers' position from M, body frame (m).
        parts: the monitors and models it reads: ``noise`` (:class:`NoiseModel`),
            ``stillness`` (:class:`Stillness`), ``gyro_bias`` (:class:`GyroBiasAtRest`),
            ``incline`` (:class:`InclineEstimator`).
        stats: the estimator's counters (updated here).
    """

    def __init__(
        self,
        params: dict[str, float],
        sensor_ids: tuple[int, ...],
        probe: Probe,
        pipe: Pipe,
        mounts: dict[int, np.ndarray],
        g: float,
        heading_hint_rad: float,
        lever_m: np.ndarray,
        parts: dict[str, Any],
        stats: dict[str, Any],
    ) -> None:
        self.p = params
        self.dt = 1.0 / float(params["rate_hz"])
        self.sensor_ids = sensor_ids
        self.mounts = mounts
        self.g = float(g)
        self.heading_hint = float(heading_hint_rad)
        self.lever_m = lever_m
        self.noise: NoiseModel = parts["noise"]
        self.stillness: Stillness = parts["stillness"]
        self.gyro_bias: GyroBiasAtRest = parts["gyro_bias"]
        self.incline: InclineEstimator = parts["incline"]
        self.stats = stats
        self.machine = StateMachine()
        self.placed_once = False
        self.placed_t_s = 0.0
        self.carrier: OrientationCarrier | None = None
        self.contact: int | None = None  # last contact switch value, None: no switch seen
        self.contact_t_s = 0.0
        self.settle: deque = deque(maxlen=max(1, int(round(params["settle_s"] * params["rate_hz"]))))
        self.gated_s = 0.0
        self.off_angle = 0.0
        self._wd_prev: float | None = None  # previous omega_dot, rad/s
        self._wdd = 0.0  # omega_ddot smoothed over 30 ms, rad/s^2
        #: What the smoother needs (:mod:`.smoother`), recorded at each prediction; None: nothing recorded.
        self.history: FilterHistory | None = None
        self._t_post = 0.0  # time (s) of the filter's current posterior
        self.just_placed = False  # this update placed the probe (a placement, not a re-acquisition)
        self.build(probe, pipe)

    # ------------------------------------------------------------------ set-up

    def build(self, probe: Probe, pipe: Pipe) -> None:
        """(Re)build the filter and the acquirer for a probe on a pipe."""
        self.probe = probe
        self.pipe = pipe
        if self.history is not None:
            self.history.end()  # a new filter: nothing links it to the old one
        self.filter = PoseFilter(probe, pipe, self.mounts, self.g, gate_sigma=float(self.p["gate_sigma"]))
        self.acquirer = Acquirer(
            probe, pipe, self.mounts, self.g, self.heading_hint, bias_std=float(self.p["accel_bias_std_mps2"]),
            hint_std_rad=float(self.p["heading_hint_std_deg"]) * DEG,
        )

    @property
    def state(self) -> TrackState:
        return self.machine.state

    @property
    def on_pipe(self) -> bool:
        """The filter runs (tracking, degraded or about to re-acquire)."""
        return self.machine.on_pipe

    def set_heading_hint(self, rad: float) -> None:
        """The nominal heading; on a level pipe the pose moves to the twin on the
        other side when it is more than 90 deg from the new hint."""
        self.heading_hint = float(rad)
        self.acquirer.heading_hint = self.heading_hint
        if self.on_pipe and self.pipe.incline_rad == 0.0:
            x = self.filter.x
            if abs(float(wrap_pi(x[1] - self.heading_hint))) > math.pi / 2:
                p = self.filter.P.copy()
                self.filter.initialize((-x[0]) % (2 * math.pi), float(wrap_pi(x[1] + math.pi)), p[:2, :2])
                self._segment_start()

    def set_pipe(self, pipe: Pipe) -> None:
        """A new pipe (OD): rebuild, and re-acquire with the orientation carried from the old one."""
        carried = self.carrier_from_filter() if self.on_pipe else None  # on the old pipe
        self.build(self.probe, pipe)
        if self.on_pipe:
            self.carrier = carried
            self.machine.fire(Trigger.PIPE_CHANGED)

    def current_rotation(self) -> np.ndarray | None:
        """R_PB now: the filter's on the pipe, the carried one off it, None before the first placement."""
        if self.on_pipe:
            x = self.filter.x
            return body_rotation(x[1], x[0], self.probe, self.pipe)
        if self.carrier is not None:
            return self.carrier.r_pb
        return None

    # ------------------------------------------------------------------ events from the device

    def contact_switch(self, value: int, t_s: float) -> dict[str, Any] | None:
        """The contact switch changed; the ``lifted`` event when it opened on the pipe."""
        prev = self.contact
        self.contact = value
        self.contact_t_s = t_s
        self.settle.clear()
        if value == 0 and prev != 0 and self.on_pipe:
            return self.lift(t_s, "contact")
        return None

    def data_gap(self, gap_s: float) -> None:
        """Nothing came in for ``gap_s``: past ``reacquire_after_s`` the probe may have turned."""
        if gap_s > float(self.p["reacquire_after_s"]) and self.on_pipe:
            self.carrier = self.carrier_from_filter(min_std_rad=1.0 * DEG)
            self.machine.fire(Trigger.DATA_GAP)

    # ------------------------------------------------------------------ one update

    def step(self, u: UpdateInput, events: list[dict[str, Any]], flags: list[str]) -> None:
        """One update: re-acquire, search for a placement, or run the filter."""
        self.just_placed = False
        self._step(u, events, flags)
        h = self.history
        if h is not None and self.on_pipe:
            f = self.filter
            self._t_post = u.t_s
            h.tail(u.t_s, f.x.copy(), f.P.copy())

    def _step(self, u: UpdateInput, events: list[dict[str, Any]], flags: list[str]) -> None:
        if self.state is TrackState.REACQUIRING:
            if self._try_acquire(u, events, carried=None if self.carrier is None else self.carrier.r_pb):
                self.machine.fire(Trigger.REACQUIRED)
            else:
                self.machine.fire(Trigger.REACQUIRE_FAILED)
                if self.history is not None:
                    self.history.end()
        if not self.on_pipe:
            w_body = u.w_body
            if self.carrier is not None and w_body is not None:
                self.carrier.rotate(w_body, self.dt)
            rate = u.rate
            # calm enough to average for acquisition (a hand's tremor is allowed)
            if u.usable and rate < 30 * DEG and u.mag_err < 0.15 * self.g and u.vib < 0.5:
                self.settle.append(dict(u.readings))
            else:
                self.settle.clear()
            if self._can_place(u.t_s) and u.usable:
                carried = None if self.carrier is None else self.carrier.r_pb
                if self._try_acquire(u, events, carried=carried):
                    self.machine.fire(Trigger.PLACED)
                    self.just_placed = True
        else:
            self._track(u, events, flags)

    def mark(self, in_doubt: bool) -> None:
        """The pose of this update is in doubt (degraded) or not."""
        if self.state in (TrackState.TRACKING, TrackState.DEGRADED):
            self.machine.fire(Trigger.SUSPECT if in_doubt else Trigger.CLEARED)

    def _can_place(self, t_s: float) -> bool:
        """Time to (re)acquire: the probe rests on the pipe and the settle window
        (calm updates since the placement) is full enough."""
        if self.contact == 0:
            return False
        full = self.settle.maxlen
        if self.contact == 1:
            since = t_s - self.contact_t_s
            return (since >= float(self.p["settle_s"]) and len(self.settle) >= max(1, full // 2)) or (
                since > 1.0 and len(self.settle) >= 1
            )
        return len(self.settle) >= full

    def _try_acquire(self, u: UpdateInput, events, carried) -> bool:
        usable = u.usable
        if not usable:
            return False
        on_pipe = self.on_pipe
        elapsed = self.carrier.elapsed_s if self.carrier is not None else 0.0
        carried_std = self.carried_std(u.bias_var)
        readings = dict(u.readings)
        # the reading's error now: noise, vibration, |f| - g, jitter
        sigma = self.noise.acquisition_sigma(u)
        window = [r for r in self.settle if set(r) == set(usable)] if not on_pipe else []
        if len(window) >= 2:
            # average the calm updates since placement: tremor and noise average out;
            # neighbouring updates are correlated (tremor ~10 Hz), so count 1 in 5
            stack = {s: np.stack([r[s] for r in window]) for s in usable}
            readings = {s: v.mean(axis=0) for s, v in stack.items()}
            spread = max(float(v.var(axis=0).mean()) for v in stack.values())
            n_eff = max(1.0, len(window) / 5.0)
            sigma = math.sqrt((float(self.p["accel_noise_mps2"]) ** 2 + spread) / n_eff)
        try:
            omega, alpha, cov, _ = self.acquirer.acquire(readings, sigma, carried, carried_std)
        except (EstimationError, GeometryError) as exc:
            log.debug("acquisition failed at t=%.3f s: %s", u.t_s, exc)
            return False
        if carried is not None and self.state is TrackState.LIFTED and self.contact is None:
            # Without a contact switch a probe held still in the air also fits some
            # pose on the pipe; but the gyroscope carried its orientation: on the
            # pipe the two agree.
            mismatch = rotation_angle(body_rotation(alpha, omega, self.probe, self.pipe), carried)
            # (a tolerance for the in-air test, wider than the carried orientation's sigma)
            if mismatch > max(8.0 * DEG, 3.0 * (1.0 + 0.5 * elapsed) * DEG):
                self.stats["placements_refused"] += 1
                return False
        init_std = float(self.p["acquire_std_deg"]) * DEG
        p0 = cov + np.eye(2) * init_std**2
        # the sigma points must stay on one side of the ambiguities (at 12:00 the
        # heading's mirror reads the same): at most 20 deg of spread
        cap = (20.0 * DEG) ** 2
        sc = np.sqrt(np.minimum(1.0, cap / np.diag(p0)))
        self.filter.initialize(omega, alpha, p0 * np.outer(sc, sc), rate_std=0.3)
        self._t_post = u.t_s
        self._segment_start()
        self.carrier = None
        self.gated_s = 0.0
        self.off_angle = 0.0
        self.stats["acquisitions"] += 1
        if on_pipe:
            self.stats["reacquisitions"] += 1
            return True
        self.placed_once = True
        self.placed_t_s = u.t_s
        events.append(
            make_event(u.t_s, "placed", omega_deg=round(math.degrees(omega) % 360.0, 3), alpha_deg=round(math.degrees(alpha), 3))
        )
        return True

    def _segment_start(self) -> None:
        """The filter was (re)initialised: the smoother's history starts a new segment there."""
        h = self.history
        if h is not None:
            h.start(self.filter.consider)
            h.tail(self._t_post, self.filter.x.copy(), self.filter.P.copy())

    def body_rate(self, u: UpdateInput) -> np.ndarray | None:
        """The body angular rate of this update (rad/s, body frame) with the gyroscopes'
        offsets removed, None without a gyro."""
        return u.w_body

    def carry_noise(self, u: UpdateInput) -> tuple[float, float, float]:
        """What an orientation carried by the gyroscope alone gathers: (noise variance per
        second (rad^2/s), variance of the residual offset (rad^2/s^2), scale error (fraction))."""
        noise_var = (float(self.p["gyro_noise_dps"]) * DEG) ** 2 * self.dt
        return noise_var, float(u.bias_var), float(self.p["gyro_scale_error"])

    def carrier_from_filter(self, min_std_rad: float = 0.0) -> OrientationCarrier:
        """The gyroscope carries the filter's pose from here, with the filter's
        variance of the two angles (the clock angle's with the offsets' floor),
        at least ``min_std_rad`` (a filter that diverged, a gap without data)."""
        f = self.filter
        floor = f.floor_cov(float(self.p["accel_bias_std_mps2"]), self.sensor_ids)
        var = max(float(f.P[0, 0] + floor[0, 0] + f.P[1, 1]), min_std_rad**2)
        return OrientationCarrier(body_rotation(f.x[1], f.x[0], self.probe, self.pipe), min(var, (20.0 * DEG) ** 2))

    def carried_std(self, bias_var: float) -> float:
        """1-sigma (rad) of the orientation the gyroscope carried (see
        :meth:`OrientationCarrier.std_rad`): the filter's at the start, the
        residual zero-rate offset over the time carried, the gyro noise and its
        scale and cross-axis error of the angle turned.  ``bias_var``: variance
        of the removed zero-rate offset (rad^2/s^2)."""
        c = self.carrier
        if c is None:
            return 1.0 * DEG
        noise_var = (float(self.p["gyro_noise_dps"]) * DEG) ** 2 * self.dt  # rad^2 per s
        return c.std_rad(math.sqrt(bias_var), noise_var, float(self.p["gyro_scale_error"]))

    def lift(self, t_s: float, reason: str) -> dict[str, Any]:
        """Off the pipe: the gyroscope carries the orientation from here; the ``lifted`` event."""
        if self.history is not None:
            self.history.end()
        self.carrier = self.carrier_from_filter()
        self.machine.fire(Trigger.LIFT)
        self.settle.clear()
        self.stats["lifts"] += 1
        return make_event(t_s, "lifted", reason=reason)

    # ------------------------------------------------------------------ on the pipe

    def _track(self, u: UpdateInput, events: list[dict[str, Any]], flags: list[str]) -> None:
        """Predict with the gyroscope, check the rotation against the pipe model,
        correct with the accelerometers; gate, and detect a divergence."""
        f = self.filter
        p = self.p
        dt = u.dt
        w_body = u.w_body
        rate = 0.0 if w_body is None else u.rate
        rate_std = self.noise.rate_std(rate, u.bias_var)
        h = self.history
        if h is not None:
            x_post, p_post = f.x.copy(), f.P.copy()
        try:
            off = f.predict(dt, w_body, rate_std)
        except (GeometryError, np.linalg.LinAlgError):
            self.machine.fire(Trigger.FILTER_ERROR)
            return
        if h is not None:
            h.link(self._t_post, x_post, p_post, f.x.copy(), f.P.copy(), f.cross_covariance())
        # off-model rotation (lift, tilt): leaky integral of the rate the pipe model cannot make
        self.off_angle = self.off_angle * math.exp(-dt / 0.5) + off * dt
        if self.contact != 1 and self.off_angle > float(p["off_model_deg"]) * DEG:
            events.append(self.lift(u.t_s, "off_model"))
            return
        usable = u.usable
        if w_body is not None and usable:
            g_mat, _ = f.rate_map.matrix(float(f.x[1]))
            self.incline.add(u.f_body, w_body, f.x[2:4], g_mat[:, 1], dt)
        if not usable:
            return
        # the sensors turn with the probe about the pipe axis: remove their
        # centripetal and tangential acceleration (lever arm from the axis)
        wd = float(f.x[2])
        if self._wd_prev is not None and w_body is not None:
            self._wdd += min(1.0, dt / 0.03) * ((wd - self._wd_prev) / dt - self._wdd)
        else:
            self._wdd = 0.0
        self._wd_prev = wd if w_body is not None else None
        a_b = f.rate_map.turning_accel(float(f.x[1]), wd, self._wdd, self.lever_m)
        z = np.concatenate([u.readings[s] - a_b @ self.mounts[s] for s in usable])
        r_mat = self.noise.measurement_cov(
            u, rate, (float(f.x[0]), float(f.x[1])), float(f.P[1, 1]), self.stillness.time_s,
            (self.probe, self.pipe, self.mounts),
        )
        self.stats["updates"] += 1
        try:
            res = f.update(z, usable, r_mat)
        except (GeometryError, np.linalg.LinAlgError):
            self.machine.fire(Trigger.FILTER_ERROR)
            return
        if res.accepted and float(f.floor_cov(float(p["accel_bias_std_mps2"]), usable)[1, 1]) > (
            float(p["consider_heading_deg"]) * DEG
        ) ** 2:
            # gravity hardly sees the heading here (near 12:00 and 6:00): the
            # accelerometers do not correct it, the gyroscope carries it
            f.consider_heading()
            flags.append("heading_from_gyro")
        if res.accepted:
            # The filter does not model the accelerometers' constant offsets, so
            # its heading variance would shrink far below the error they leave
            # and later corrections would crawl; keep it at least at the offset
            # floor (up to 1 deg: beyond, the heading is too weakly seen to be
            # pulled by the accelerometers at all).
            floor_a = min(float(f.floor_cov(float(p["accel_bias_std_mps2"]), usable)[1, 1]), DEG**2)
            pa = float(f.ukf.P[1, 1])
            if 0 < pa < floor_a:
                sc = np.ones(f.ukf.P.shape[0])
                sc[1] = math.sqrt(floor_a / pa)
                f.ukf.P = f.ukf.P * np.outer(sc, sc)
            self.stats["accepted"] += 1
            self.gated_s = 0.0
        else:
            self.stats["gated"] += 1
            self.gated_s += dt
            flags.append("gated")
            if self.gated_s > float(p["reacquire_after_s"]) and u.quasi_static and rate < 5 * DEG:
                # diverged: the readings are still and steady yet disagree with the filter
                # (whose variance is then no measure of its error)
                self.carrier = self.carrier_from_filter(min_std_rad=1.0 * DEG)
                self.machine.fire(Trigger.DIVERGED)
                flags.append("reacquired")
