"""Encoders -> position of M on the unrolled pipe surface.

* Axial encoder (channel 0, a Spyne-type scanner wheel rolling along the
  pipe): ``axial = count / ticks_per_m`` (m).
* Differential-drive wheel encoders (channels 1 = left, 2 = right, on the
  paired contacts D1/D2, track b): the thesis's kinematics on the pipe
  (eq. 6.28) with the heading from the filter instead of the wheels' own
  (which drifts):

      v = (v_r + v_l) / 2
      axial_{t} = axial_{t-1} + v cos(alpha) dt
      arc_{t}   = arc_{t-1}   - v sin(alpha) dt

  (alpha = +90 deg points toward decreasing omega, CONVENTIONS), and the
  wheels' heading rate ``(v_r - v_l) / b`` is kept for a consistency check.
  Without an axial encoder the wheels give ``axial``; the reported ``arc``
  always comes from omega (absolute), the wheels' arc is dead reckoning.

``ticks_per_m`` comes from the device info (0 = no encoder).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AXIAL, LEFT, RIGHT = 0, 1, 2


@dataclass
class EncoderState:
    axial_m: float | None = None  # X of M, m (None: no encoder)
    ticks: int | None = None  # latest count used
    wheel_arc_m: float = 0.0  # dead-reckoned arc from the wheels, m
    wheel_heading_rad: float = 0.0  # integrated (v_r - v_l)/b, rad


class EncoderTracker:
    """Keeps the latest counts and integrates the wheels.

    Args:
        track_m: b, distance between the paired contacts (m).
    """

    def __init__(self, track_m: float) -> None:
        self.track_m = float(track_m)
        self.ticks_per_m = 0.0
        self.counts: dict[int, int] = {}
        self._wheel_prev: tuple[int, int] | None = None
        self._wheel_axial_m = 0.0
        self.state = EncoderState()

    def set_ticks_per_m(self, ticks_per_m: float) -> None:
        self.ticks_per_m = float(ticks_per_m)
        self._refresh()

    def count(self, channel: int, count: int, alpha_rad: float) -> None:
        """A new cumulative count on a channel; ``alpha_rad`` the filter's heading now."""
        self.counts[channel] = int(count)
        if channel in (LEFT, RIGHT) and LEFT in self.counts and RIGHT in self.counts:
            cur = (self.counts[LEFT], self.counts[RIGHT])
            if self._wheel_prev is not None and self.ticks_per_m > 0:
                dl = (cur[0] - self._wheel_prev[0]) / self.ticks_per_m
                dr = (cur[1] - self._wheel_prev[1]) / self.ticks_per_m
                ds = 0.5 * (dl + dr)
                # eq. 6.28 on the unrolled surface, heading from the filter
                self._wheel_axial_m += ds * math.cos(alpha_rad)
                self.state.wheel_arc_m -= ds * math.sin(alpha_rad)
                self.state.wheel_heading_rad += (dr - dl) / self.track_m
            self._wheel_prev = cur
        self._refresh()

    def _refresh(self) -> None:
        st = self.state
        if self.ticks_per_m <= 0:
            st.axial_m = None
            st.ticks = None
            return
        if AXIAL in self.counts:
            st.ticks = self.counts[AXIAL]
            st.axial_m = st.ticks / self.ticks_per_m
        elif LEFT in self.counts and RIGHT in self.counts:
            st.ticks = (self.counts[LEFT] + self.counts[RIGHT]) // 2
            st.axial_m = self._wheel_axial_m
        else:
            st.axial_m = None
            st.ticks = None
