"""Wheel encoders and device events of the simulated probe.

* Axial encoder (channel 0, a Spyne-type scanner wheel): counts the distance
  M rolls along the body x axis on the unrolled outer surface while the probe
  is on the pipe (a wheel in the air does not turn; a sideways slide does not
  turn it either).
* Crawler wheels (channels 1 left, 2 right, ``wheelbase_m`` apart, left at
  body +y): ``s_L = integral(v - w/2 dalpha/dt)``,
  ``s_R = integral(v + w/2 dalpha/dt)``.

Each wheel has a per-unit scale error (wheel diameter) and a slip fraction
(distance lost), counts are ``floor(s * ticks_per_m * scale)``, polled at
``poll_hz`` and sent on change and at least every ``keepalive_s``.

Contact switch events come from the trajectory's on_pipe, sampled on the
same poll grid (a debounced switch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kinematics import Trajectory

AXIAL, LEFT, RIGHT = 0, 1, 2


@dataclass(frozen=True)
class EncoderSpec:
    """Encoder hardware: resolution, channels, wheelbase and polling."""

    ticks_per_m: int = 20000
    channels: tuple[int, ...] = (AXIAL,)
    wheelbase_m: float = 0.06
    poll_hz: float = 100.0
    keepalive_s: float = 0.1
    slip: float = 0.0  # fraction of the rolled distance the wheel loses
    scale_sigma: float = 0.002  # 1-sigma wheel-diameter error per unit


@dataclass
class EncoderState:
    """Cumulative distance per channel (m) and the last count sent."""

    distance_m: dict[int, float] = field(default_factory=dict)
    last_count: dict[int, int] = field(default_factory=dict)
    last_on_pipe: bool | None = None


def poll_times(spec: EncoderSpec, t_from: float, t_to: float) -> tuple[np.ndarray, np.ndarray]:
    """Poll indices k and instants (s), first poll at 1/poll_hz, in [t_from, t_to)."""
    dt = 1.0 / spec.poll_hz
    k0 = max(1, int(np.ceil(t_from / dt - 1e-9)))
    k1 = max(1, int(np.ceil(t_to / dt - 1e-9)))
    k = np.arange(k0, k1, dtype=np.int64)
    return k, k * dt


def wheel_speeds(traj: Trajectory, t: np.ndarray, spec: EncoderSpec) -> dict[int, np.ndarray]:
    """Rolling speed of each wheel (m/s) at times t; zero off the pipe."""
    v, dalpha, on = traj.rolled(t)
    v = np.where(on, v, 0.0)
    dalpha = np.where(on, dalpha, 0.0)
    half = 0.5 * spec.wheelbase_m
    out = {}
    for ch in spec.channels:
        out[ch] = v if ch == AXIAL else (v - half * dalpha if ch == LEFT else v + half * dalpha)
    return out


def encoder_packets(
    traj: Trajectory,
    spec: EncoderSpec,
    scales: dict[int, float],
    state: EncoderState,
    t_from: float,
    t_to: float,
    time_of=lambda t: t,
) -> tuple[list[tuple[float, int, int]], list[tuple[float, int]]]:
    """Encoder packets ``(t, channel, count)`` and contact changes ``(t, value)``
    for polls in [t_from, t_to).  Updates ``state``.

    Args:
        scales: per-channel wheel scale (1 + diameter error).
        time_of: maps stream time to trajectory time (a looped scenario).
    """
    k, tp = poll_times(spec, t_from, t_to)
    if k.size == 0:
        return [], []
    dt = 1.0 / spec.poll_hz
    # Rolled distance over each poll interval, midpoint rule on 10 sub-steps.
    sub = (np.arange(10) + 0.5) / 10.0
    ts = (tp[:, None] - dt + dt * sub[None, :]).reshape(-1)
    speeds = wheel_speeds(traj, time_of(ts), spec)
    _, _, on = traj.rolled(time_of(tp))
    packets: list[tuple[float, int, int]] = []
    keep = max(1, int(round(spec.keepalive_s * spec.poll_hz)))
    for ch in spec.channels:
        inc = speeds[ch].reshape(k.size, 10).sum(axis=1) * (dt / 10.0) * (1.0 - spec.slip)
        dist = state.distance_m.get(ch, 0.0) + np.cumsum(inc)
        state.distance_m[ch] = float(dist[-1])
        counts = np.floor(dist * spec.ticks_per_m * scales.get(ch, 1.0) + 1e-9).astype(np.int64)
        prev = np.concatenate([[state.last_count.get(ch, 0)], counts[:-1]])
        send = (counts != prev) | (k % keep == 1) | (k == 1)
        state.last_count[ch] = int(counts[-1])
        packets.extend((float(t), ch, int(c)) for t, c in zip(tp[send], counts[send]))
    contact: list[tuple[float, int]] = []
    on_prev = np.concatenate([[state.last_on_pipe if state.last_on_pipe is not None else not on[0]], on[:-1]])
    for t, v in zip(tp[on != on_prev], on[on != on_prev]):
        contact.append((float(t), int(v)))
    state.last_on_pipe = bool(on[-1])
    return packets, contact
