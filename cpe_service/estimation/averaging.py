"""Raw IMU samples -> filter updates at a fixed rate (numpy, no per-sample loop).

Samples of both sensors (up to 1600 Hz each) are binned on a fixed grid of
``1/rate_hz`` from the stream's first instant; each finished bin gives, per
sensor, the mean calibrated accelerometer reading (sensor frame, m/s^2), its
within-bin variance (vibration, taps), the mean gyro (sensor frame, rad/s),
the mean die temperature (degC), the sample counts, whether any sample was saturated and whether the raw
accelerometer values did not change at all (a stuck sensor).

Calibration is applied here: ``corrected = accel_matrix @ (raw - bias)``.
Saturated or invalid accelerometer samples are left out of the accel mean
(their gyro still counts when its valid flag is set).

A bin is finished when a sample at least ``latency`` past its end has been
seen (the two sensors' packets interleave but are not simultaneous), or when
:meth:`Averager.pop` is called with ``flush=True`` at the end of a stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FLAG_ACCEL_VALID = 1
FLAG_GYRO_VALID = 2
FLAG_ACCEL_SATURATED = 4


@dataclass
class Bins:
    """K finished bins; arrays indexed [bin] or [bin, sensor(2)] (, axis(3)).

    Attributes:
        index: bin number on the grid (int64, K).
        t_us: bin centre, device time (us, float, K).
        n_accel: usable accelerometer samples (K, 2).
        n_gyro: valid gyro samples (K, 2).
        n_total: samples received (K, 2).
        accel: mean calibrated reading, sensor frame (K, 2, 3) m/s^2 (nan where n_accel = 0).
        accel_var: mean per-axis within-bin variance (K, 2) (m/s^2)^2.
        gyro: mean gyro, sensor frame (K, 2, 3) rad/s (nan where n_gyro = 0).
        saturated: any saturated sample (K, 2) bool.
        frozen: >= 2 samples with identical raw accel values (K, 2) bool.
        temp_c: mean die temperature of the bin's samples (K, 2) degC (nan where n_total = 0).
    """

    index: np.ndarray
    t_us: np.ndarray
    n_accel: np.ndarray
    n_gyro: np.ndarray
    n_total: np.ndarray
    accel: np.ndarray
    accel_var: np.ndarray
    gyro: np.ndarray
    saturated: np.ndarray
    frozen: np.ndarray
    temp_c: np.ndarray

    def __len__(self) -> int:
        return int(self.index.size)


class Averager:
    """Streaming binning of IMU samples.

    Args:
        rate_hz: filter update rate.
        bias: per-sensor accelerometer bias (2, 3) m/s^2, sensor frame.
        matrix: per-sensor correction matrices (2, 3, 3).
        latency_s: how long after a bin's end to wait for late samples.
    """

    def __init__(
        self,
        rate_hz: float,
        bias: np.ndarray | None = None,
        matrix: np.ndarray | None = None,
        latency_s: float | None = None,
    ) -> None:
        self.period_us = 1e6 / float(rate_hz)
        self.latency_us = self.period_us * 0.5 if latency_s is None else latency_s * 1e6
        self.bias = np.zeros((2, 3)) if bias is None else np.asarray(bias, dtype=float).reshape(2, 3)
        self.matrix = np.broadcast_to(np.eye(3), (2, 3, 3)).copy() if matrix is None else np.asarray(matrix, float)
        self.t0_us: int | None = None
        self._next_bin = 0  # first bin not yet emitted
        self._latest_us = -np.inf
        self.late_samples = 0
        self._parts: list[tuple[np.ndarray, ...]] = []

    def set_origin(self, t0_us: int) -> None:
        """The grid starts at device time t0_us (the stream's first packet)."""
        if self.t0_us is None:
            self.t0_us = int(t0_us)

    @property
    def due_us(self) -> float:
        """Device time (us) from which a sample finishes the next bin: :meth:`pop` returns
        nothing while every sample and ``now_us`` are earlier (-inf before the origin)."""
        if self.t0_us is None:
            return -math.inf
        return self.t0_us + (self._next_bin + 1) * self.period_us + self.latency_us

    def add(
        self,
        t_us: np.ndarray,
        sensor: np.ndarray,
        flags: np.ndarray,
        accel: np.ndarray,
        gyro: np.ndarray,
        accel_raw: np.ndarray,
        temp_c: np.ndarray | None = None,
    ) -> None:
        """Append N samples (arrays of length N; accel/gyro (N, 3) sensor frame,
        m/s^2 and rad/s, accel_raw (N, 3) the integer counts, temp_c (N,) degC,
        0 when not given)."""
        if len(t_us) == 0:
            return
        temp_c = np.zeros(len(t_us)) if temp_c is None else np.asarray(temp_c, dtype=float)
        t_us = np.asarray(t_us, dtype=np.int64)
        if self.t0_us is None:
            self.t0_us = int(t_us[0])
        sensor = np.asarray(sensor, dtype=np.int64)
        keep = (sensor == 0) | (sensor == 1)
        if not keep.all():
            t_us, sensor = t_us[keep], sensor[keep]
            flags, accel, gyro, accel_raw = flags[keep], accel[keep], gyro[keep], accel_raw[keep]
            temp_c = temp_c[keep]
        self._parts.append(
            (t_us, sensor, np.asarray(flags, dtype=np.int64), np.asarray(accel, float), np.asarray(gyro, float),
             np.asarray(accel_raw, dtype=np.int64), temp_c)
        )
        if t_us.size:
            self._latest_us = max(self._latest_us, float(t_us.max()))

    def pop(self, flush: bool = False, now_us: float | None = None) -> Bins:
        """Finished bins, oldest first (possibly none).

        Args:
            flush: finish every bin that has samples (end of stream).
            now_us: device time known to have passed (e.g. from a non-IMU
                packet), so that bins finish even if a sensor is silent.
        """
        latest = self._latest_us if now_us is None else max(self._latest_us, float(now_us))
        if self.t0_us is None:
            return _empty()
        if self._parts:
            cols = [np.concatenate(c) for c in zip(*self._parts)] if len(self._parts) > 1 else list(self._parts[0])
        else:
            cols = [np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                    np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0)]
        t_us, sensor, flags, accel, gyro, raw, temp = cols
        k = np.floor((t_us - self.t0_us) / self.period_us).astype(np.int64)
        late = k < self._next_bin
        if late.any():
            self.late_samples += int(late.sum())
            keep = ~late
            t_us, sensor, flags, accel, gyro, raw, temp, k = (
                c[keep] for c in (t_us, sensor, flags, accel, gyro, raw, temp, k)
            )
        if flush:
            last = int(k.max()) if k.size else self._next_bin - 1
        else:
            last = int(np.floor((latest - self.latency_us - self.t0_us) / self.period_us)) - 1
        if last < self._next_bin:
            self._parts = [(t_us, sensor, flags, accel, gyro, raw, temp)] if t_us.size else []
            return _empty()
        done = k <= last
        rest = ~done
        self._parts = [tuple(c[rest] for c in (t_us, sensor, flags, accel, gyro, raw, temp))] if rest.any() else []
        first = self._next_bin
        self._next_bin = last + 1
        return self._reduce(
            first, last, k[done], sensor[done], flags[done], accel[done], gyro[done], raw[done], temp[done]
        )

    def _reduce(self, first, last, k, sensor, flags, accel, gyro, raw, temp) -> Bins:
        nb = last - first + 1
        cell = (k - first) * 2 + sensor  # (bin, sensor) cell index
        ncell = nb * 2
        a_ok = ((flags & FLAG_ACCEL_VALID) != 0) & ((flags & FLAG_ACCEL_SATURATED) == 0)
        g_ok = (flags & FLAG_GYRO_VALID) != 0
        sat = (flags & FLAG_ACCEL_SATURATED) != 0
        # calibration per sample: corrected = M (raw - bias), one matrix per sensor
        corr = np.where(
            (sensor == 0)[:, None],
            (accel - self.bias[0]) @ self.matrix[0].T,
            (accel - self.bias[1]) @ self.matrix[1].T,
        )
        wa = a_ok.astype(float)[:, None]
        wg = g_ok.astype(float)[:, None]
        rawf = raw.astype(float)
        # Every per-cell sum at once: S = onehot(cell) @ Q, Q's columns being
        # [1, a_ok, g_ok, sat, corr*wa (3), corr^2*wa (3), gyro*wg (3), raw (3), raw^2 (3), temp].
        q = np.concatenate(
            [np.ones((len(cell), 1)), wa, wg, sat.astype(float)[:, None], corr * wa, corr**2 * wa, gyro * wg, rawf, rawf**2,
             temp[:, None]],
            axis=1,
        )
        onehot = np.zeros((ncell, len(cell)))
        onehot[cell, np.arange(len(cell))] = 1.0
        s = onehot @ q
        n_tot, n_a, n_g, n_sat = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
        s1, s2, gs = s[:, 4:7], s[:, 7:10], s[:, 10:13]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = s1 / n_a[:, None]
            var = np.maximum(s2 / n_a[:, None] - mean**2, 0.0).mean(-1)
            gmean = gs / n_g[:, None]
            tmean = s[:, 19] / n_tot
        var = np.where(n_a > 0, var, np.nan)
        # frozen: >= 2 samples and every raw accel value in the cell equal, i.e.
        # n sum(x^2) - (sum x)^2 == 0 on each axis (exact: integer counts, sums < 2^53)
        spread = n_tot[:, None] * s[:, 16:19] - s[:, 13:16] ** 2
        frozen = (n_tot >= 2) & np.all(spread == 0, axis=-1)
        idx = np.arange(first, last + 1, dtype=np.int64)
        t_c = self.t0_us + (idx + 0.5) * self.period_us
        return Bins(
            index=idx,
            t_us=t_c,
            n_accel=n_a.reshape(nb, 2).astype(np.int64),
            n_gyro=n_g.reshape(nb, 2).astype(np.int64),
            n_total=n_tot.reshape(nb, 2).astype(np.int64),
            accel=mean.reshape(nb, 2, 3),
            accel_var=var.reshape(nb, 2),
            gyro=gmean.reshape(nb, 2, 3),
            saturated=(n_sat > 0).reshape(nb, 2),
            frozen=frozen.reshape(nb, 2),
            temp_c=tmean.reshape(nb, 2),
        )


def _empty() -> Bins:
    z = np.zeros(0)
    return Bins(
        index=np.zeros(0, np.int64),
        t_us=z,
        n_accel=np.zeros((0, 2), np.int64),
        n_gyro=np.zeros((0, 2), np.int64),
        n_total=np.zeros((0, 2), np.int64),
        accel=np.zeros((0, 2, 3)),
        accel_var=np.zeros((0, 2)),
        gyro=np.zeros((0, 2, 3)),
        saturated=np.zeros((0, 2), bool),
        frozen=np.zeros((0, 2), bool),
        temp_c=np.zeros((0, 2)),
    )
