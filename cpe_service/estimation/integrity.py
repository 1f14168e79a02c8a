"""The integrity monitor: does the pipe model hold, and does the filter agree with its readings.

Every published pose lies within its sigma or says that it may not.  Over a
short sliding window (``WINDOW_S``) of updates on the pipe the monitor checks

* ``inconsistent``: the normalized innovation squared of the accepted
  accelerometer updates against its chi-square bound (the sum over the
  window, ``sum NIS > chi2(sum dof)`` at 3 sigma), or most of the window's
  updates rejected by the gate: the filter and the readings disagree more
  than their covariances allow.  The reported covariance is widened by the
  ratio ``sum NIS / sum dof`` (the innovations are that much larger than the
  model predicts, and so, likely, is the pose's error);
* ``off_model``: the body rotation that the gyroscope measures about the axis
  the pipe model leaves out (:meth:`.model.RateMap.off_axis`) against what
  noise, scale errors and the offset's uncertainty explain (``sum q >
  chi2(n)`` at 3 sigma, ``q = (n . w)^2 / sigma^2``): the probe rocks, twists,
  slides or is lifted at one end.  The filter itself widens the pose's
  covariance by the rotation it cannot explain (:meth:`.model.PoseFilter.predict`);
* ``accelerating``: ``|f| - g`` beyond 0.1 g over the window: the
  accelerometers do not measure gravity (the noise model already trusts them
  less).

Any cause makes the pose ``degraded`` with the cause among its flags; the
model plainly does not hold (``lost``) when the innovations are ten times
their bound (``sum NIS / sum dof > 10``) or the rotation the model cannot
make exceeds ``LOST_OFF_RATE`` on average over the window.  Every change of
the verdict is an ``integrity`` event (``state``, ``causes`` and the window's
numbers), so a C-scan tool can mark the samples it covers.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from .ukf import chi2_quantile

DEG = math.pi / 180.0


@dataclass
class Verdict:
    """The monitor's verdict on one update.

    Attributes:
        state: ``ok``, ``degraded`` or ``lost``.
        causes: the checks that failed (``inconsistent``, ``off_model``, ``accelerating``).
        cov_scale: factor (>= 1) for the reported covariance.
        nis_ratio: the window's sum NIS / sum dof (nan without updates).
        off_model_dps: the window's RMS rotation rate about the left-out axis (deg/s).
    """

    state: str = "ok"
    causes: list[str] = field(default_factory=list)
    cov_scale: float = 1.0
    nis_ratio: float = math.nan
    off_model_dps: float = 0.0


class IntegrityMonitor:
    """Sliding-window consistency checks, one :meth:`step` per update on the pipe.

    Args:
        rate_hz: update rate (Hz).
        g: gravity (m/s^2).
    """

    WINDOW_S = 0.5
    Z_SIGMA = 3.0
    LOST_NIS_RATIO = 10.0
    LOST_OFF_RATE = 10.0 * DEG  # rad/s, RMS over the window
    GATED_SHARE = 0.5
    ACCEL_G = 0.1

    def __init__(self, rate_hz: float, g: float) -> None:
        self.n_max = max(2, int(round(self.WINDOW_S * rate_hz)))
        self.g = float(g)
        self._bounds: dict[int, float] = {}
        self.reset()

    def reset(self) -> None:
        """Off the pipe, or a new placement: the window starts again."""
        self._nis: deque = deque()  # (nis, dof, accepted) per update with accelerometers
        self._off: deque = deque()  # (q, off_rate^2) per update with a gyro
        # running sums over the window: accepted NIS and dof, gated count, q, rate^2
        self._s = [0.0, 0, 0, 0.0, 0.0]
        self.verdict = Verdict()

    def _bound(self, dof: int) -> float:
        b = self._bounds.get(dof)
        if b is None:
            b = self._bounds[dof] = chi2_quantile(dof, self.Z_SIGMA)
        return b

    def step(
        self,
        nis: tuple[float, int, bool] | None,
        off_rate: float | None,
        off_sigma: float,
        mag_err: float,
    ) -> Verdict:
        """One update on the pipe.

        Args:
            nis: the accelerometer update's (NIS, dof, accepted), None without one.
            off_rate: the measured rotation rate about the left-out axis (rad/s), None without a gyro.
            off_sigma: what noise, scale errors and the offset's uncertainty explain of it (rad/s).
            mag_err: ``|f| - g`` smoothed (m/s^2).
        """
        s = self._s
        if nis is not None:
            self._nis.append(nis)
            self._add_nis(nis, 1)
            if len(self._nis) > self.n_max:
                self._add_nis(self._nis.popleft(), -1)
        if off_rate is not None:
            e = ((off_rate / max(off_sigma, 1e-12)) ** 2, off_rate**2)
            self._off.append(e)
            s[3] += e[0]
            s[4] += e[1]
            if len(self._off) > self.n_max:
                q, r2 = self._off.popleft()
                s[3] -= q
                s[4] -= r2
        causes: list[str] = []
        state = "ok"
        scale = 1.0
        ratio = math.nan
        half = self.n_max // 2
        n = len(self._nis)
        if s[1] > 0:
            ratio = max(s[0], 0.0) / s[1]
            if n >= half and s[0] > self._bound(s[1]):
                causes.append("inconsistent")
                scale = max(scale, ratio)
                if ratio > self.LOST_NIS_RATIO:
                    state = "lost"
        if n >= half and s[2] > self.GATED_SHARE * n and "inconsistent" not in causes:
            causes.append("inconsistent")
        off_rms = 0.0
        m = len(self._off)
        if m:
            off_rms = math.sqrt(max(s[4], 0.0) / m)
            if m >= half and s[3] > self._bound(m):
                causes.append("off_model")
                if off_rms > self.LOST_OFF_RATE:
                    state = "lost"
        if abs(mag_err) > self.ACCEL_G * self.g:
            causes.append("accelerating")
        if causes and state == "ok":
            state = "degraded"
        self.verdict = Verdict(state, causes, scale, ratio, math.degrees(off_rms))
        return self.verdict

    def _add_nis(self, e: tuple[float, int, bool], sign: int) -> None:
        nis, dof, ok = e
        s = self._s
        if ok:
            s[0] += sign * nis
            s[1] += sign * dof
        else:
            s[2] += sign
