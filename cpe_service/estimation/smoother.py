"""Rauch-Tung-Striebel smoothing of the pose filter: what the filter records, and the smoother.

The filter only looks backwards; the poses after an instant say much about it.
The unscented RTS smoother (Sarkka 2008; filterpy's
``UnscentedKalmanFilter.rts_smoother`` computes the same) needs, for every
prediction ``k -> k+1`` of the filter, what the filter already has in hand:

* the posterior before the prediction, ``x_k``, ``P_k``;
* the prior after it, ``x_{k+1}^-``, ``P_{k+1}^-``;
* the cross-covariance of the two, ``C_{k+1} = Cov(x_k, x_{k+1}^-)``: from the
  sigma points the filter propagated, ``sum_i W_i (chi_i - x_k)(f(chi_i) -
  x_{k+1}^-)^T`` (residuals wrapped), or ``P_k F^T`` for a linear prediction
  ``x' = F x + B u``.

That is the whole interface (:meth:`FilterHistory.link`): it does not depend
on what the state holds beyond which entries are angles (:data:`ANGLES`) and
which are Schmidt *consider* states (:meth:`FilterHistory.start`), so a new
filter model records the same three things.  A segment starts wherever the
filter is (re)initialised (a placement, a re-acquisition after a divergence or
a data gap, a new pipe): nothing links it to the segment before.  The last
posterior of a segment is its *tail* (:meth:`FilterHistory.tail`, recorded
after every update).

Backwards over a segment, with ``(-)`` the wrapped difference of the angles:

    G_k   = C_{k+1} (P_{k+1}^-)^-1
    x_k^s = x_k (+) G_k (x_{k+1}^s (-) x_{k+1}^-)
    P_k^s = P_k + G_k (P_{k+1}^s - P_{k+1}^-) G_k^T

starting from the tail (``x_N^s = x_N``).  A consider state keeps its
filtered estimate and covariance (its rows of ``G`` are zero): the filter
never corrected it, so neither does the smoother.

:class:`FilterHistory` keeps either everything (``keep_s=None``: ``cpe process
--smooth``, a fixed-interval smoother over the whole session) or a ring of the
last ``keep_s`` seconds (the fixed-lag smoother of the live map).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi
#: The state's circular entries: omega in [0, 2 pi), alpha in (-pi, pi].
ANGLES = (0, 1)
#: Links gathered in lists before they are stacked into one block of arrays (full history).
BLOCK = 1024


def rts(
    x: np.ndarray,
    p: np.ndarray,
    x_prior: np.ndarray,
    p_prior: np.ndarray,
    cross: np.ndarray,
    x_last: np.ndarray,
    p_last: np.ndarray,
    consider: tuple[int, ...] = (),
    angles: tuple[int, ...] = ANGLES,
) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-interval RTS smoothing of one segment.

    Args:
        x, p: posteriors ``x_k``, ``P_k`` before each of the N predictions ((N, n), (N, n, n)).
        x_prior, p_prior: the priors ``x_{k+1}^-``, ``P_{k+1}^-`` each prediction gave.
        cross: ``C_{k+1} = Cov(x_k, x_{k+1}^-)`` ((N, n, n)).
        x_last, p_last: the segment's last posterior ``x_N``, ``P_N``.
        consider: indices of consider states (not smoothed).
        angles: indices of the circular states (rad): differences wrapped to (-pi, pi], the
            first smoothed into [0, 2 pi), the others into (-pi, pi] (the pose's omega, alpha).
    Returns:
        (xs (N+1, n), ps (N+1, n, n)): the smoothed states and covariances, the last row the tail's.
    """
    n_links, dim = x.shape if x.ndim == 2 else (0, len(x_last))
    xs = np.empty((n_links + 1, dim))
    ps = np.empty((n_links + 1, dim, dim))
    xs[-1] = x_last
    ps[-1] = p_last
    if n_links == 0:
        return xs, ps
    # G_k = C_{k+1} (P_{k+1}^-)^-1, all at once: solve P^- G^T = C^T (P^- symmetric)
    gains = np.linalg.solve(p_prior, np.swapaxes(cross, 1, 2)).swapaxes(1, 2)
    if consider:
        gains[:, list(consider), :] = 0.0
    first, rest = (angles[0], angles[1:]) if angles else (None, ())
    for k in range(n_links - 1, -1, -1):
        g = gains[k]
        d = xs[k + 1] - x_prior[k]
        for i in angles:
            d[i] = math.pi - (math.pi - d[i]) % TWO_PI
        # x_k^s = x_k (+) G_k (x_{k+1}^s (-) x_{k+1}^-)
        xk = x[k] + g @ d
        if first is not None:
            xk[first] %= TWO_PI
        for i in rest:
            xk[i] = math.pi - (math.pi - xk[i]) % TWO_PI
        xs[k] = xk
        # P_k^s = P_k + G_k (P_{k+1}^s - P_{k+1}^-) G_k^T
        pk = p[k] + g @ (ps[k + 1] - p_prior[k]) @ g.T
        ps[k] = 0.5 * (pk + pk.T)
    return xs, ps


@dataclass
class Smoothed:
    """Smoothed estimates at the posteriors' times, time-ordered (one segment or several).

    ``t_s`` (s), ``x`` (N, n), ``p`` (N, n, n) and, per row, the filter's own
    covariance of the two angles ``p_filter`` (N, 2, 2): a pose's reported
    covariance less the filter's is what the reporter adds (kept on the
    smoothed pose)."""

    t_s: np.ndarray
    x: np.ndarray
    p: np.ndarray
    p_filter: np.ndarray

    @staticmethod
    def empty(dim: int) -> Smoothed:
        return Smoothed(np.empty(0), np.empty((0, dim)), np.empty((0, dim, dim)), np.empty((0, 2, 2)))

    def __len__(self) -> int:
        return len(self.t_s)


def smoothed_poses(
    poses: list[dict], sm: Smoothed, radius_m: float, upstream_view: bool, flag: str = "smoothed",
    t_offset_s: float = 0.0,
) -> list[dict]:
    """The poses with their on-pipe estimates replaced by the smoothed ones (new dicts;
    the others as they are).

    A pose takes the smoothed row at its ``t_s`` (within a microsecond, after
    ``t_offset_s`` is taken off: a daemon continuing the times of a restarted
    device; the last row recorded at that instant: a re-acquisition's prediction
    starts from the acquisition at the same instant).  Its sigma is the smoothed
    covariance plus what the reporter added to the filter's (kept as it was),
    and it gets the flag ``flag``.
    """
    from ..records import make_pose

    if not len(sm):
        return list(poses)
    index = {int(round(float(t) * 1e6)): i for i, t in enumerate(sm.t_s)}  # the last row at an instant wins
    out = []
    for pose in poses:
        i = None
        if pose.get("on_pipe"):
            us = int(round((float(pose["t_s"]) - t_offset_s) * 1e6))
            i = index.get(us)
            if i is None:
                i = index.get(us - 1, index.get(us + 1))
        if i is None:
            out.append(pose)
            continue
        x, ps, pf = sm.x[i], sm.p[i], sm.p_filter[i]
        # what the reporter added to the filter's variance (the offsets' floor, a widened sigma)
        var_w = math.radians(pose["omega_std_deg"]) ** 2 if pose.get("omega_std_deg") is not None else pf[0, 0]
        var_a = math.radians(pose["alpha_std_deg"]) ** 2 if pose.get("alpha_std_deg") is not None else pf[1, 1]
        extra_w = max(var_w - float(pf[0, 0]), 0.0)
        extra_a = max(var_a - float(pf[1, 1]), 0.0)
        new = make_pose(
            t_s=pose["t_s"], seq=pose["seq"], omega_rad=float(x[0]), alpha_rad=float(x[1]),
            omega_std_rad=math.sqrt(max(float(ps[0, 0]), 0.0) + extra_w),
            alpha_std_rad=min(math.sqrt(max(float(ps[1, 1]), 0.0) + extra_a), math.pi),
            radius_m=radius_m, quality=pose["quality"], flags=[*pose.get("flags", ()), flag],
            on_pipe=True, scanning=bool(pose.get("scanning")), track=pose.get("track"),
            rates_hz=pose.get("rates_hz"), upstream_view=upstream_view, stamp_ns=pose.get("stamp_ns"),
        )
        # what the smoother does not touch stays as it was (axial position, encoder, other fields)
        for k, v in pose.items():
            if k not in new:
                new[k] = v
        new["axial_mm"] = pose.get("axial_mm")
        new["encoder_ticks"] = pose.get("encoder_ticks")
        out.append(new)
    return out


class _Segment:
    """The links of one stretch of the filter between (re)initialisations."""

    def __init__(self, maxlen: int | None, consider: tuple[int, ...]) -> None:
        self.consider = consider
        self.maxlen = maxlen
        # links: (t_post, x_post, P_post, x_prior, P_prior, C)
        self.links: deque | list = deque(maxlen=maxlen) if maxlen is not None else []
        self.blocks: list[tuple[np.ndarray, ...]] = []  # stacked links (full history)
        self.count = 0  # links recorded (the ring lets the oldest go)
        self.tail: tuple[float, np.ndarray, np.ndarray] | None = None
        self.tail_count = 0  # links recorded when the tail was

    def add(self, link: tuple) -> None:
        self.links.append(link)
        self.count += 1
        if self.maxlen is None and len(self.links) >= BLOCK:
            self._stack()

    def _stack(self) -> None:
        cols = list(zip(*self.links))
        self.blocks.append((np.array(cols[0], dtype=float),) + tuple(np.stack(c) for c in cols[1:]))
        self.links = []

    def t_last(self) -> float:
        return self.tail[0] if self.tail is not None else -math.inf

    def arrays(self, t_from: float = -math.inf) -> tuple[np.ndarray, ...] | None:
        """(t, x, P, x^-, P^-, C) of the links that lead to the tail, those whose posterior
        is at or after ``t_from`` (s); None without a tail."""
        if self.tail is None:
            return None
        parts = list(self.blocks)
        if self.links:
            cols = list(zip(*self.links))
            parts.append((np.array(cols[0], dtype=float),) + tuple(np.stack(c) for c in cols[1:]))
        if not parts:
            return None
        t, x, p, xp, pp, c = (np.concatenate(z) for z in zip(*parts)) if len(parts) > 1 else parts[0]
        # links recorded after the tail dangle: their priors have no posterior (the
        # segment ended right after a prediction)
        n = len(t) - (self.count - self.tail_count)
        first = int(np.searchsorted(t[:n], t_from, side="left")) if np.isfinite(t_from) else 0
        return t[first:n], x[first:n], p[first:n], xp[first:n], pp[first:n], c[first:n]


class FilterHistory:
    """What the filter records for the smoother (see the module docstring).

    Args:
        keep_s: seconds of links to keep (a ring: the fixed-lag smoother), None: all
            of them (the fixed-interval smoother of ``cpe process --smooth``).
        rate_hz: the filter's update rate (sizes the ring).

    Memory: each link holds three n x n matrices and three n-vectors (n = the
    state's size): about 1 kB at n = 6.  The ring holds ``keep_s * rate_hz`` links.
    """

    def __init__(self, keep_s: float | None, rate_hz: float) -> None:
        self.keep_s = None if keep_s is None else float(keep_s)
        self._maxlen = None if keep_s is None else max(2, int(math.ceil(float(keep_s) * float(rate_hz))) + 2)
        self._segments: list[_Segment] = []
        self._open: _Segment | None = None
        self.links = 0

    # ------------------------------------------------------------------ recording (the filter)

    def start(self, consider: tuple[int, ...] = ()) -> None:
        """The filter was (re)initialised: a new segment (``consider``: its consider states)."""
        self._open = _Segment(self._maxlen, tuple(consider))
        self._segments.append(self._open)

    def end(self) -> None:
        """The filter stopped (a lift, a divergence): the open segment is finished."""
        self._open = None

    def link(self, t_post: float, x_post, p_post, x_prior, p_prior, cross) -> None:
        """One prediction: the posterior (at ``t_post``, s) it started from, the prior it gave
        and their cross-covariance (copies are the caller's business: arrays are kept)."""
        seg = self._open
        if seg is None:
            return
        seg.add((float(t_post), x_post, p_post, x_prior, p_prior, cross))
        self.links += 1

    def tail(self, t_s: float, x, p) -> None:
        """The posterior after the update at ``t_s`` (s): the segment's last, for now."""
        seg = self._open
        if seg is not None:
            seg.tail = (float(t_s), x, p)
            seg.tail_count = seg.count

    # ------------------------------------------------------------------ smoothing

    @property
    def segments(self) -> int:
        """Segments kept."""
        return len(self._segments)

    @property
    def t_tail(self) -> float:
        """Time (s) of the newest posterior recorded (-inf: none)."""
        for seg in reversed(self._segments):
            if seg.tail is not None:
                return seg.tail[0]
        return -math.inf

    def forget(self, before_s: float) -> None:
        """Drop the segments that ended before ``before_s`` (s)."""
        self._segments = [s for s in self._segments if s is self._open or s.t_last() >= before_s]

    def smooth(self, t_from: float = -math.inf) -> Smoothed:
        """RTS over every kept segment, from its tail back to ``t_from`` (s): the smoothed
        estimates at the posteriors' times from ``t_from`` on, time-ordered."""
        out: list[tuple[np.ndarray, ...]] = []
        dim = None
        for seg in self._segments:
            if seg.t_last() < t_from:
                continue
            t_tail, x_last, p_last = seg.tail
            arr = seg.arrays(t_from)
            if arr is None:
                dim = len(x_last)
                arr = (np.empty(0), np.empty((0, dim)), np.empty((0, dim, dim)), np.empty((0, dim)),
                       np.empty((0, dim, dim)), np.empty((0, dim, dim)))
            t, x, p, xp, pp, c = arr
            xs, ps = rts(x, p, xp, pp, c, x_last, p_last, seg.consider)
            dim = xs.shape[1]
            p_filt = np.concatenate([p[:, :2, :2], np.asarray(p_last)[None, :2, :2]])
            out.append((np.concatenate([t, [t_tail]]), xs, ps, p_filt))
        if not out:
            return Smoothed.empty(dim or 2)
        t, xs, ps, pf = (np.concatenate(z) for z in zip(*out))
        return Smoothed(t, xs, ps, pf)
