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

A lift ends a segment at the posterior *before* it began (:meth:`FilterHistory.end`
with ``before_s``): the contact switch opens, and the off-model rotation
crosses its threshold, only after the hand has begun to accelerate and tilt
the probe, and the filter's last updates take that motion, which the pipe
model cannot make, partly into the slowly varying states (the gyro and
accelerometer offsets).  The filter's poses are hurt only over that short
stretch; a backward pass from such a tail would carry the error across the
whole segment (the offsets link every update of it).  So the tail is the
posterior :data:`LIFT_ONSET_S` before the lift, and the posteriors after it
are carried from the tail by the filter's predictions alone (the gyroscope's
rotation, :meth:`FilterHistory._carried`), without the accelerometer updates
that read the hand's acceleration as a pose (inclined: the filter's omega
max, 0.27 deg 5 ms before the contact opened, becomes 0.15 deg).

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
#: Predictions kept as the filter gave them before they are reduced to links in one stacked
#: :func:`gain` (the smoother reads them only after a lag or at the end).
PENDING = 16
#: How long (s) before a lift shows the motion that makes it begins (see the module docstring):
#: a lifted segment's tail is its posterior this long before the lift.  Measured on the
#: simulator's lifts (turnaround, inclined, tremor, slide): 0.1 to 0.3 s give the same results.
LIFT_ONSET_S = 0.2


def gain(p: np.ndarray, p_prior: np.ndarray, cross: np.ndarray, consider: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """The smoother gain of links and what the covariance recursion keeps of them, for
    (..., n, n) stacks: ``G = C (P^-)^-1`` (consider rows zero) and
    ``M = P - G P^- G^T`` (= ``P - G C^T`` without consider states), so that
    ``P_k^s = M_k + G_k P_{k+1}^s G_k^T``."""
    # solve P^- G^T = C^T (P^- symmetric)
    g = np.swapaxes(np.linalg.solve(p_prior, np.swapaxes(cross, -1, -2)), -1, -2)
    if consider:
        g[..., list(consider), :] = 0.0
        m = p - g @ p_prior @ np.swapaxes(g, -1, -2)
    else:
        m = p - g @ np.swapaxes(cross, -1, -2)
    return g, m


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
    if x.ndim != 2 or not len(x):
        return backward(np.empty((0, len(x_last))), np.empty((0, len(x_last))), np.empty((0,) + p_last.shape),
                        np.empty((0,) + p_last.shape), x_last, p_last, angles)
    g, m = gain(p, p_prior, cross, consider)
    return backward(x, x_prior, g, m, x_last, p_last, angles)


def backward(
    x: np.ndarray,
    x_prior: np.ndarray,
    gains: np.ndarray,
    m: np.ndarray,
    x_last: np.ndarray,
    p_last: np.ndarray,
    angles: tuple[int, ...] = ANGLES,
) -> tuple[np.ndarray, np.ndarray]:
    """The RTS backward pass over links reduced by :func:`gain`: from the last posterior
    ``(x_N, P_N)``, ``x_k^s = x_k (+) G_k (x_{k+1}^s (-) x_{k+1}^-)`` and
    ``P_k^s = M_k + G_k P_{k+1}^s G_k^T``.  Returns (xs (N+1, n), ps (N+1, n, n))."""
    n_links = len(x)
    dim = len(x_last)
    xs = np.empty((n_links + 1, dim))
    ps = np.empty((n_links + 1, dim, dim))
    xs[-1] = x_last
    ps[-1] = p_last
    first, rest = (angles[0], angles[1:]) if angles else (None, ())
    pi, two_pi = math.pi, TWO_PI
    for k in range(n_links - 1, -1, -1):
        g = gains[k]
        d = xs[k + 1] - x_prior[k]
        for i in angles:
            d[i] = pi - (pi - d[i]) % two_pi
        # x_k^s = x_k (+) G_k (x_{k+1}^s (-) x_{k+1}^-)
        xk = x[k] + g @ d
        if first is not None:
            xk[first] %= two_pi
        for i in rest:
            xk[i] = pi - (pi - xk[i]) % two_pi
        xs[k] = xk
        ps[k] = m[k] + g @ ps[k + 1] @ g.T
    if n_links:
        ps[:-1] = 0.5 * (ps[:-1] + np.swapaxes(ps[:-1], 1, 2))
    return xs, ps


@dataclass
class Smoothed:
    """Smoothed estimates at the posteriors' times, time-ordered (one segment or several).

    ``t_s`` (s), the smoothed state ``x`` (N, n), the smoothed covariance of the
    two angles ``p`` (N, 2, 2) and the filter's own ``p_filter`` (N, 2, 2): a
    pose's reported covariance less the filter's is what the reporter adds
    (kept on the smoothed pose)."""

    t_s: np.ndarray
    x: np.ndarray
    p: np.ndarray
    p_filter: np.ndarray

    @staticmethod
    def empty(dim: int) -> Smoothed:
        return Smoothed(np.empty(0), np.empty((0, dim)), np.empty((0, 2, 2)), np.empty((0, 2, 2)))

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
    and it gets the flag ``flag``.  The fields the smoother does not touch
    (axial position, encoder, quality, ...) are the pose's.
    """
    from ..contact.geometry import clock_string

    if not len(sm):
        return list(poses)
    index = {int(round(float(t) * 1e6)): i for i, t in enumerate(sm.t_s)}  # the last row at an instant wins
    which, rows = [], []
    for j, pose in enumerate(poses):
        if not pose.get("on_pipe"):
            continue
        us = int(round((float(pose["t_s"]) - t_offset_s) * 1e6))
        i = index.get(us)
        if i is None:
            i = index.get(us - 1, index.get(us + 1))
        if i is not None:
            which.append(j)
            rows.append(i)
    out = list(poses)
    if not rows:
        return out
    r = np.asarray(rows)
    deg = 180.0 / math.pi
    # what the reporter added to the filter's variance (rad^2): reported less the filter's
    rep = np.array([[poses[j].get("omega_std_deg") or 0.0, poses[j].get("alpha_std_deg") or 0.0] for j in which])
    pf = sm.p_filter[r]
    ps = sm.p[r]
    extra_w = np.maximum((rep[:, 0] / deg) ** 2 - pf[:, 0, 0], 0.0)
    extra_a = np.maximum((rep[:, 1] / deg) ** 2 - pf[:, 1, 1], 0.0)
    std_w = np.round(np.sqrt(np.maximum(ps[:, 0, 0], 0.0) + extra_w) * deg, 4)
    std_a = np.round(np.minimum(np.sqrt(np.maximum(ps[:, 1, 1], 0.0) + extra_a), math.pi) * deg, 4)
    w = np.round(np.mod(sm.x[r, 0] * deg, 360.0), 4) % 360.0
    a = np.round(180.0 - np.mod(180.0 - sm.x[r, 1] * deg, 360.0), 4)
    a[a <= -180.0] = 180.0
    arc = np.round(radius_m * np.radians(w) * 1e3, 3)
    for n, j in enumerate(which):
        new = dict(poses[j])
        wn = float(w[n])
        new["omega_deg"] = wn
        new["alpha_deg"] = float(a[n])
        new["omega_std_deg"] = float(std_w[n])
        new["alpha_std_deg"] = float(std_a[n])
        new["clock"] = clock_string(wn, upstream=upstream_view)
        new["arc_mm"] = float(arc[n])
        new["flags"] = list(dict.fromkeys([*new.get("flags", ()), flag]))
        out[j] = new
    return out


class _Segment:
    """The links of one stretch of the filter between (re)initialisations.

    A link is kept reduced to what the backward pass needs (:func:`gain`): its time, the
    posterior ``x_k``, the prior ``x_{k+1}^-``, the gain ``G_k``, ``M_k`` (its upper triangle)
    and the posterior's angle covariance (the reporter's part of a pose's sigma is measured
    against it): 2 n^2 / 2 + n^2 + 2 n + 5 numbers, about 3.4 kB at n = 16.
    """

    def __init__(self, maxlen: int | None, consider: tuple[int, ...], recent: int) -> None:
        self.consider = consider
        self.maxlen = maxlen
        # links: (t_post, x_post, x_prior, G, M upper triangle, P_post[:2, :2]); a ring (maxlen)
        # keeps them in preallocated arrays, written round
        self.links: list = []
        self._ring: list[np.ndarray] | None = None
        self._head = 0  # ring: where the next link goes
        self.blocks: list[tuple[np.ndarray, ...]] = []  # stacked links (full history)
        self.count = 0  # links recorded (the ring lets the oldest go)
        self.tail: tuple[float, np.ndarray, np.ndarray] | None = None
        self.tail_count = 0  # links recorded when the tail was
        # the last posteriors (t, x, P, links recorded then): where a lifted segment may end
        self.recent: deque[tuple[float, np.ndarray, np.ndarray, int]] = deque(maxlen=recent)
        self._tri: tuple[np.ndarray, np.ndarray] | None = None
        self._raw: list[tuple] = []  # predictions not reduced to links yet (add)

    def add(self, t_post: float, x, p, x_prior, p_prior, cross) -> None:
        """One prediction, kept as the filter gave it until :data:`PENDING` of them are
        reduced in one stacked :func:`gain` (a tenth of the cost per link, and off the
        filter's update: the pose leaves before its link is reduced)."""
        self.count += 1
        self._raw.append((t_post, x, x_prior, p, p_prior, cross))
        if len(self._raw) >= PENDING:
            self._reduce()

    def _reduce(self) -> None:
        """The pending predictions reduced to links (:func:`gain`, stacked), in order."""
        raw, self._raw = self._raw, []
        if not raw:
            return
        t_post, x, x_prior, p, p_prior, cross = zip(*raw)
        p = np.stack(p)
        g, m = gain(p, np.stack(p_prior), np.stack(cross), self.consider)
        if self._tri is None:
            self._tri = np.triu_indices(len(x[0]))
        iu, ju = self._tri
        tri = m[:, iu, ju]
        pf = p[:, :2, :2]
        if self.maxlen is not None:
            cols = (np.asarray(t_post, dtype=float), np.stack(x), np.stack(x_prior), g, tri, pf)
            if self._ring is None:
                self._ring = [np.empty((self.maxlen,) + c.shape[1:]) for c in cols]
            # written round from the head; of a batch longer than the ring only its last maxlen
            n = len(raw)
            keep = min(n, self.maxlen)
            slots = (self._head + np.arange(n - keep, n)) % self.maxlen
            for arr, c in zip(self._ring, cols):
                arr[slots] = c[n - keep:]
            self._head = (self._head + n) % self.maxlen
            return
        for i in range(len(raw)):
            self.links.append((t_post[i], x[i], x_prior[i], g[i], tri[i], pf[i]))
            if len(self.links) >= BLOCK:
                self.blocks.append(self._stack(self.links))
                self.links = []

    @staticmethod
    def _stack(links) -> tuple[np.ndarray, ...]:
        cols = list(zip(*links))
        return (np.array(cols[0], dtype=float),) + tuple(np.stack(c) for c in cols[1:])

    def set_tail(self, t_s: float, x, p) -> None:
        """The posterior after the update at ``t_s`` (s): the segment's last, for now."""
        self.tail = (t_s, x, p)
        self.tail_count = self.count
        self.recent.append((t_s, x, p, self.count))

    def cut(self, before_s: float) -> None:
        """End the segment at its last posterior at or before ``before_s`` (s): the links
        after it dangle (:meth:`parts` leaves them out).  Kept as it is when none of the
        recent posteriors is that old (the segment is shorter)."""
        for t_s, x, p, count in reversed(self.recent):
            if t_s <= before_s:
                self.tail = (t_s, x, p)
                self.tail_count = count
                return

    def t_last(self) -> float:
        return self.tail[0] if self.tail is not None else -math.inf

    def _stored(self) -> list[tuple[np.ndarray, ...]]:
        """Every link kept, oldest first, as blocks of (t, x, x^-, G, M upper triangle, P[:2, :2])."""
        self._reduce()
        parts = list(self.blocks)
        if self.links:
            parts.append(self._stack(self.links))
        if self._ring is not None:
            n = min(self.count, self.maxlen)
            h = self._head
            if n < self.maxlen:
                parts.append(tuple(a[:n] for a in self._ring))
            else:  # oldest first: from the head round
                parts.append(tuple(a[h:] for a in self._ring))
                parts.append(tuple(a[:h] for a in self._ring))
        return parts

    def after_tail(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """What a lifted segment recorded after its tail (:meth:`cut`): the times, states and
        angle covariances of the filter's posteriors from the tail on, and the state change
        each prediction made from one to the next, ``x_{k+1}^- (-) x_k`` (the gyroscope's,
        angles wrapped): (t (m,), x (m, n), P[:2, :2] (m, 2, 2), dx (m - 1, n)).  None when
        nothing came after the tail."""
        drop = self.count - self.tail_count
        if self.tail is None or drop <= 0 or not self.recent:
            return None
        t, x, xp, _, _, pf = (np.concatenate(z) for z in zip(*self._stored()))
        t, x, xp, pf = t[-drop:], x[-drop:], xp[-drop:], pf[-drop:]
        t_end, x_end, p_end, count_end = self.recent[-1]
        if count_end != self.count or t_end <= t[-1]:
            return None  # the last prediction has no posterior (the update never came)
        dx = xp - x
        for i in ANGLES:
            dx[:, i] = math.pi - (math.pi - dx[:, i]) % TWO_PI
        return (np.append(t, t_end), np.vstack([x, x_end[None]]),
                np.concatenate([pf, np.asarray(p_end)[None, :2, :2]]), dx)

    def parts(self, t_from: float = -math.inf) -> list[tuple[np.ndarray, ...]]:
        """The links that lead to the tail, those whose posterior is at or after ``t_from`` (s),
        as consecutive blocks of (t, x, x^-, G, M, P[:2, :2]) arrays (M square again; empty
        without a tail)."""
        if self.tail is None:
            return []
        parts = self._stored()
        # links recorded after the tail dangle: their priors have no posterior (the segment
        # ended right after a prediction)
        drop = self.count - self.tail_count
        while drop > 0 and parts:
            n = len(parts[-1][0])
            if n <= drop:
                parts.pop()
                drop -= n
            else:
                parts[-1] = tuple(a[: n - drop] for a in parts[-1])
                drop = 0
        if np.isfinite(t_from):
            while parts and parts[0][0][-1] < t_from:
                parts.pop(0)
            if parts:
                first = int(np.searchsorted(parts[0][0], t_from, side="left"))
                parts[0] = tuple(a[first:] for a in parts[0])
        if len(parts) > 1 and self._ring is not None:
            parts = [tuple(np.concatenate(z) for z in zip(*[q for q in parts if len(q[0])]))]
        out = []
        for t, x, xp, g, tri, pf in parts:
            if not len(t):
                continue
            n = x.shape[1]
            iu, ju = self._tri
            m = np.empty((len(t), n, n))
            m[:, iu, ju] = tri
            m[:, ju, iu] = tri
            out.append((t, x, xp, g, m, pf))
        return out


class FilterHistory:
    """What the filter records for the smoother (see the module docstring).

    Args:
        keep_s: seconds of links to keep (a ring: the fixed-lag smoother), None: all
            of them (the fixed-interval smoother of ``cpe process --smooth``).
        rate_hz: the filter's update rate (sizes the ring).

    Memory: a link is kept reduced to what the backward pass needs (the gain and
    the covariance recursion's constant term, :func:`gain`): about 3.4 kB at n = 16
    states.  The ring holds ``keep_s * rate_hz`` links.
    """

    def __init__(self, keep_s: float | None, rate_hz: float) -> None:
        self.keep_s = None if keep_s is None else float(keep_s)
        self._maxlen = None if keep_s is None else max(2, int(math.ceil(float(keep_s) * float(rate_hz))) + 2)
        self._recent = int(math.ceil(LIFT_ONSET_S * float(rate_hz))) + 2  # posteriors a lift may go back
        self._segments: list[_Segment] = []
        self._open: _Segment | None = None
        self.links = 0

    # ------------------------------------------------------------------ recording (the filter)

    def start(self, consider: tuple[int, ...] = ()) -> None:
        """The filter was (re)initialised: a new segment (``consider``: its consider states)."""
        self._open = _Segment(self._maxlen, tuple(consider), self._recent)
        self._segments.append(self._open)

    def end(self, before_s: float | None = None) -> None:
        """The filter stopped (a lift, a divergence): the open segment is finished; with
        ``before_s`` (s, a lift: ``t - LIFT_ONSET_S``) at its last posterior at or before it."""
        if self._open is not None and before_s is not None:
            self._open.cut(float(before_s))
        self._open = None

    def link(self, t_post: float, x_post, p_post, x_prior, p_prior, cross) -> None:
        """One prediction: the posterior (at ``t_post``, s) it started from, the prior it gave
        and their cross-covariance (the vectors are kept: copies are the caller's business)."""
        seg = self._open
        if seg is None:
            return
        seg.add(float(t_post), x_post, p_post, x_prior, p_prior, cross)
        self.links += 1

    def tail(self, t_s: float, x, p) -> None:
        """The posterior after the update at ``t_s`` (s): the segment's last, for now."""
        seg = self._open
        if seg is not None:
            seg.set_tail(float(t_s), x, p)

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

    @staticmethod
    def _carried(seg: _Segment, t_from: float) -> tuple[np.ndarray, ...] | None:
        """The posteriors a lift left after its segment's tail (:meth:`_Segment.cut`), carried
        from the tail by the filter's predictions alone: ``x_{k+1} = x_k (+) (x_{k+1}^- (-)
        x_k^f)``, the gyroscope's rotation without the accelerometer updates that took the
        hand's lift for the pose.  Their angle covariance is the filter's at the same instant
        (the tail's plus what the gyro gathers over at most :data:`LIFT_ONSET_S`, which the
        filter's covers).  Rows (t, x, P[:2, :2], P_filter[:2, :2]) after the tail, or None."""
        after = seg.after_tail()
        if after is None:
            return None
        t, xf, pf, dx = after
        xc = np.asarray(seg.tail[1], dtype=float) + np.cumsum(dx, axis=0)
        xc[:, ANGLES[0]] %= TWO_PI
        for i in ANGLES[1:]:
            xc[:, i] = math.pi - (math.pi - xc[:, i]) % TWO_PI
        keep = t[1:] >= t_from
        if not np.any(keep):
            return None
        return t[1:][keep], xc[keep], pf[1:][keep], pf[1:][keep]

    def smooth(self, t_from: float = -math.inf) -> Smoothed:
        """RTS over every kept segment, from its tail back to ``t_from`` (s): the smoothed
        estimates at the posteriors' times from ``t_from`` on, time-ordered.  A long segment
        is smoothed block by block (the backward pass carries the smoothed state from one
        block into the one before), keeping of each row only the angles' covariance."""
        out: list[tuple[np.ndarray, ...]] = []
        dim = 2
        for seg in self._segments:
            if seg.t_last() < t_from:
                continue
            t_tail, x_next, p_next = seg.tail
            dim = len(x_next)
            rows = [(np.array([t_tail]), np.asarray(x_next)[None], np.asarray(p_next)[None, :2, :2],
                     np.asarray(p_next)[None, :2, :2])]
            for t, x, xp, g, m, pf in reversed(seg.parts(t_from)):
                xs, ps = backward(x, xp, g, m, x_next, p_next)
                x_next, p_next = xs[0], ps[0]
                rows.append((t, xs[:-1], ps[:-1, :2, :2], pf))
            out.extend(reversed(rows))
            carried = self._carried(seg, t_from)
            if carried is not None:
                out.append(carried)
        if not out:
            return Smoothed.empty(dim)
        t, xs, ps, pf = (np.concatenate(z) for z in zip(*out))
        return Smoothed(t, xs, ps, pf)
