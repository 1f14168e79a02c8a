"""Kinematics of a probe moving on (and carried off) a pipe.

A trajectory gives the pose of the probe body at any device time ``t`` (s,
``t_s`` of CONVENTIONS: 0 at the first packet of the stream): the rotation
``R_PB`` (columns = body axes in the pipe frame P) and the position of the
reference point M in P (m).  On the pipe the pose comes from the forward
model (:mod:`cpe_service.contact.geometry`) at the heading alpha, clock angle omega
and axial position; while lifted the probe is carried smoothly: the same
"shadow" pose, raised along the outward normal by the lift height, so that
the gyroscope sees every turn made in the air.

:func:`sensor_motion` turns a trajectory into what an IMU at a lever arm
from M measures, vectorized over all sample times at once:

* specific force ``f_B = R_PB^T (a - g_P)`` where ``a`` is the second
  derivative of the sensor position ``M + R_PB imu_lever`` (fourth-order
  central differences, step ``h``), plus any impact acceleration;
* body angular rate ``omega_B = vee(R_PB^T dR_PB/dt)``.

SI units throughout: s, m, rad, m/s^2, rad/s.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from cpe_service.contact.geometry import STANDARD_GRAVITY, Pipe, Probe, body_rotation, contacts

#: Lift height (m) below which the probe counts as resting on the pipe.
ON_PIPE_LIFT_M = 0.5e-3


def smoothstep(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk step 10 s^3 - 15 s^4 + 6 s^5 on [0, 1], clamped outside.

    Zero velocity and acceleration at both ends, so moves built from it are C2.
    """
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _ramp_integral(s: np.ndarray) -> np.ndarray:
    """Integral of smoothstep from 0 to s: 0 before, 2.5 s^4 - 3 s^5 + s^6 on [0, 1], then s - 0.5."""
    c = np.clip(s, 0.0, 1.0)
    inside = c**4 * (2.5 + c * (-3.0 + c))
    return np.where(s > 1.0, s - 0.5, inside)


@dataclass
class Channel:
    """One scalar coordinate of a trajectory as a function of time.

    ``x(t) = start + sum_k delta_k * step_k(t)
    + sum_j amp_j * w_j(t) * sin(2 pi f_j t + phase_j)``, with ``w_j`` a smooth
    window that is 1 on ``[on_j, off_j]`` and ramps over ``ramp_j`` seconds.
    A step is either minimum-jerk over its duration (``ramp = 0``) or a cruise:
    constant speed between minimum-jerk speed ramps of ``ramp`` seconds
    (speed ``delta / (dur - ramp)``).
    """

    start: float = 0.0
    steps: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t0, dur, delta, ramp)
    waves: list[tuple[float, float, float, float, float, float]] = field(default_factory=list)
    # (amp, freq_hz, phase_rad, on_s, off_s, ramp_s)

    def add_step(self, t0: float, dur: float, delta: float, ramp: float = 0.0) -> None:
        if delta != 0.0:
            dur = max(float(dur), 1e-6)
            self.steps.append((float(t0), dur, float(delta), min(max(float(ramp), 0.0), 0.5 * dur)))

    def add_wave(self, amp: float, freq_hz: float, phase: float, on_s: float, off_s: float, ramp_s: float = 0.5) -> None:
        self.waves.append((float(amp), float(freq_hz), float(phase), float(on_s), float(off_s), max(float(ramp_s), 1e-3)))

    def end_value(self) -> float:
        return self.start + sum(st[2] for st in self.steps)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        x = np.full(t.shape, self.start)
        for t0, dur, delta, ramp in self.steps:
            if ramp > 0.0:
                x += delta / (dur - ramp) * ramp * (_ramp_integral((t - t0) / ramp) - _ramp_integral((t - t0 - dur + ramp) / ramp))
            else:
                x += delta * smoothstep((t - t0) / dur)
        for amp, f, ph, on, off, ramp in self.waves:
            w = smoothstep((t - on) / ramp) * (1.0 - smoothstep((t - off) / ramp))
            x += amp * w * np.sin(2.0 * np.pi * f * t + ph)
        return x


@dataclass(frozen=True)
class Impact:
    """A tap: a damped oscillation of acceleration along the outward normal.

    ``a(t) = peak * exp(-(t - t0)/decay) * sin(2 pi f (t - t0))`` for t >= t0
    (m/s^2 in P along n(omega)); its displacement (a millimetre or two for
    the slow taps a 200 Hz sensor can see) is left out of the pose.
    """

    t0: float
    peak_mps2: float
    freq_hz: float = 30.0
    decay_s: float = 0.02

    def accel(self, t: np.ndarray) -> np.ndarray:
        dt = np.asarray(t, dtype=float) - self.t0
        on = (dt >= 0) & (dt < 12.0 * self.decay_s)
        d = np.where(on, dt, 0.0)
        # The sine's first peak is at 1/(4f); scale so that the largest |a| is peak_mps2.
        tp = np.arctan(2.0 * np.pi * self.freq_hz * self.decay_s) / (2.0 * np.pi * self.freq_hz)
        norm = np.exp(-tp / self.decay_s) * np.sin(2.0 * np.pi * self.freq_hz * tp)
        return np.where(on, self.peak_mps2 / norm * np.exp(-d / self.decay_s) * np.sin(2.0 * np.pi * self.freq_hz * d), 0.0)


class Trajectory(ABC):
    """A probe pose as a function of time (s since the first packet)."""

    duration_s: float

    @abstractmethod
    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_PB (..., 3, 3), M (..., 3) in m)`` at times ``t`` (...)."""

    @abstractmethod
    def truth(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """``alpha_rad``, ``omega_rad`` (unwrapped), ``axial_m``, ``on_pipe`` (bool: touching
        the pipe), optionally ``on_model`` (bool: on three contacts, where the pipe model
        holds; ``on_pipe`` when absent) and ``up_b`` (the world's up in B; from
        :meth:`pose` when absent)."""

    def extra_accel(self, t: np.ndarray) -> np.ndarray | None:
        """Acceleration in P (m/s^2, (..., 3)) not contained in the pose (impacts)."""
        return None

    def rolled(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Surface velocities at ``t`` for wheel encoders: speed of M along body x
        (m/s), heading rate (rad/s) and on_pipe (bool).  Default: never on the pipe."""
        z = np.zeros(np.shape(t))
        return z, z, np.zeros(np.shape(t), dtype=bool)


class PipeSurface:
    """The resting pose on a cylinder, from the geometry module's forward model."""

    def __init__(self, probe: Probe, pipe: Pipe) -> None:
        self.probe = probe
        self.pipe = pipe

    def rest_pose(self, alpha: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_PB and M (with axial 0) of the probe resting at (alpha, omega), rad."""
        return body_rotation(alpha, omega, self.probe, self.pipe), contacts(alpha, omega, self.probe, self.pipe).m

    @property
    def outer_radius_m(self) -> float:
        return self.pipe.radius_m


class PipeTrajectory(Trajectory):
    """A probe on a pipe: heading, clock angle, axial position and lift as channels.

    Args:
        alpha, omega: heading and clock angle channels (rad; omega unwrapped).
        axial: X position of M (m).
        lift: height above the resting pose along the outward normal (m, >= 0).
        surface: the resting-pose model (cylinder or an oval pipe).
        impacts: taps added as acceleration.
        duration_s: nominal length of the scenario (s).
    """

    def __init__(
        self,
        alpha: Channel,
        omega: Channel,
        axial: Channel,
        lift: Channel,
        surface: PipeSurface,
        duration_s: float,
        impacts: list[Impact] | None = None,
    ) -> None:
        self.alpha, self.omega, self.axial, self.lift = alpha, omega, axial, lift
        self.surface = surface
        self.duration_s = float(duration_s)
        self.impacts = list(impacts or [])

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, w = self.alpha(t), self.omega(t)
        r_pb, m = self.surface.rest_pose(a, w)
        normal = np.stack([np.zeros_like(w), -np.sin(w), np.cos(w)], -1)
        m = m + self.lift(t)[..., None] * normal
        m[..., 0] += self.axial(t)
        return r_pb, m

    def truth(self, t: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "alpha_rad": self.alpha(t),
            "omega_rad": self.omega(t),
            "axial_m": self.axial(t),
            "on_pipe": self.lift(t) < ON_PIPE_LIFT_M,
        }

    def extra_accel(self, t: np.ndarray) -> np.ndarray | None:
        if not self.impacts:
            return None
        t = np.asarray(t, dtype=float)
        mag = sum(imp.accel(t) for imp in self.impacts)
        w = self.omega(t)
        normal = np.stack([np.zeros_like(w), -np.sin(w), np.cos(w)], -1)
        return mag[..., None] * normal

    def rolled(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Speed of M along the heading on the unrolled outer surface and heading rate."""
        h = 1e-3
        r = self.surface.outer_radius_m
        a = self.alpha(t)
        dx = (self.axial(t + h) - self.axial(t - h)) / (2 * h)
        dw = (self.omega(t + h) - self.omega(t - h)) / (2 * h)
        da = (self.alpha(t + h) - self.alpha(t - h)) / (2 * h)
        # Unrolled velocity (dx, r dw); the heading's direction there is (cos a, -sin a).
        v = dx * np.cos(a) - r * dw * np.sin(a)
        return v, da, self.lift(t) < ON_PIPE_LIFT_M


class Motion(NamedTuple):
    """What one IMU experiences at its sample times (body frame B)."""

    r_pb: np.ndarray  # (N, 3, 3)
    position_m: np.ndarray  # (N, 3), sensor position in P
    specific_force_b: np.ndarray  # (N, 3) m/s^2
    rate_b: np.ndarray  # (N, 3) rad/s


# Fourth-order central-difference weights at offsets -2h..2h.
_D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0
_D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0


def sensor_motion(
    traj: Trajectory,
    t: np.ndarray,
    lever_m: np.ndarray,
    pipe: Pipe,
    g: float = STANDARD_GRAVITY,
    h: float = 1e-3,
) -> Motion:
    """Specific force and angular rate in B at times ``t`` (N,) for an IMU at
    ``lever_m`` (body frame, m) from M, on the (true) ``pipe`` (its incline sets gravity).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    tt = t[:, None] + h * np.arange(-2, 3)[None, :]
    r_pb, m = traj.pose(tt)  # (N,5,3,3), (N,5,3)
    p = m + np.einsum("nkij,j->nki", r_pb, np.asarray(lever_m, dtype=float))
    acc = np.einsum("k,nki->ni", _D2, p) / (h * h)
    extra = traj.extra_accel(t)
    if extra is not None:
        acc = acc + extra
    dr = np.einsum("k,nkij->nij", _D1, r_pb) / h
    r0 = r_pb[:, 2]
    # f_B = R^T (a - g_P), with -g_P the specific force at rest in P.
    f_b = np.einsum("nji,nj->ni", r0, acc + pipe.specific_force_pipe(g))
    # Omega_B = R^T dR/dt (skew); take the antisymmetric part for robustness.
    w = np.einsum("nji,njk->nik", r0, dr)
    rate = 0.5 * np.stack([w[:, 2, 1] - w[:, 1, 2], w[:, 0, 2] - w[:, 2, 0], w[:, 1, 0] - w[:, 0, 1]], -1)
    return Motion(r0, p[:, 2], f_b, rate)


class FreeTrajectory(Trajectory):
    """The probe held in the air (never on the pipe): keyframe orientations
    ``R_PB`` held still over given windows, turned between them by a
    minimum-jerk slerp while raised along a smooth arc.

    Args:
        rotations: (K, 3, 3) orientations R_PB.
        holds: (K, 2) start and end (s) of each still window, increasing.
        position_m: where M is held (P, m).
        rise_m: height of the arc between holds.
    """

    def __init__(self, rotations: np.ndarray, holds: np.ndarray, position_m, duration_s: float, rise_m: float = 0.03) -> None:
        from scipy.spatial.transform import Rotation

        self.rotations = np.asarray(rotations, dtype=float)
        self.holds = np.asarray(holds, dtype=float)
        self.position_m = np.asarray(position_m, dtype=float)
        self.duration_s = float(duration_s)
        self.rise_m = float(rise_m)
        rel = np.einsum("kji,kjl->kil", self.rotations[:-1], self.rotations[1:])
        self._rotvec = Rotation.from_matrix(rel).as_rotvec() if len(rel) else np.zeros((0, 3))
        self._rotation = Rotation

    def _segment(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # index of the last hold started at or before t, and progress of the turn after it
        k = np.clip(np.searchsorted(self.holds[:, 0], t, side="right") - 1, 0, len(self.holds) - 1)
        end = self.holds[k, 1]
        nxt = self.holds[np.minimum(k + 1, len(self.holds) - 1), 0]
        span = np.maximum(nxt - end, 1e-9)
        u = np.where(k < len(self.holds) - 1, (t - end) / span, 0.0)
        return k, np.clip(u, 0.0, 1.0)

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        k, u = self._segment(t.reshape(-1))
        s = smoothstep(u)
        base = self.rotations[k]
        if len(self._rotvec):
            vec = self._rotvec[np.minimum(k, len(self._rotvec) - 1)] * s[:, None]
            turn = self._rotation.from_rotvec(vec).as_matrix()
        else:
            turn = np.broadcast_to(np.eye(3), base.shape)
        r = base @ turn
        m = np.broadcast_to(self.position_m, (len(k), 3)).copy()
        m[:, 2] += self.rise_m * np.sin(np.pi * s)
        return r.reshape(t.shape + (3, 3)), m.reshape(t.shape + (3,))

    def truth(self, t: np.ndarray) -> dict[str, np.ndarray]:
        t = np.asarray(t, dtype=float)
        nan = np.full(t.shape, np.nan)
        return {"alpha_rad": nan, "omega_rad": nan.copy(), "axial_m": np.full(t.shape, self.position_m[0]),
                "on_pipe": np.zeros(t.shape, dtype=bool), "on_model": np.zeros(t.shape, dtype=bool)}


# --------------------------------------------------------------------------- off the model


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) by ``angle`` (rad, (...)) about unit ``axis`` ((..., 3))."""
    k = np.asarray(axis, dtype=float)
    a = np.asarray(angle, dtype=float)[..., None, None]
    z = np.zeros(k.shape[:-1])
    kx = np.stack([np.stack([z, -k[..., 2], k[..., 1]], -1),
                   np.stack([k[..., 2], z, -k[..., 0]], -1),
                   np.stack([-k[..., 1], k[..., 0], z], -1)], -2)
    return np.eye(3) + np.sin(a) * kx + (1.0 - np.cos(a)) * (kx @ kx)


def pose_truth(r_pb: np.ndarray, m: np.ndarray, pipe: Pipe) -> dict[str, np.ndarray]:
    """What a probe body at ``(R_PB, M)`` is, read on the pipe: the clock angle of M
    (rad, ``atan2(-M_y, M_z)``), the heading of body x projected onto the tangent
    plane at M (rad, CONVENTIONS: +90 deg toward decreasing omega), the axial
    position of M (m) and the world's up direction in B (unit, (..., 3)).

    On three contacts these are exactly the forward model's (alpha, omega); off
    the model they are where the probe is and how it points, which is what a
    C-scan tool would need a published pose to say.
    """
    w = np.arctan2(-m[..., 1], m[..., 2])
    x = r_pb[..., :, 0]
    # body x seen at the top of the pipe: Rx(omega)^T x
    cw, sw = np.cos(w), np.sin(w)
    x_top_y = cw * x[..., 1] + sw * x[..., 2]
    a = np.arctan2(x_top_y, x[..., 0])
    up_p = pipe.specific_force_pipe(1.0)
    up_b = np.einsum("...ji,j->...i", r_pb, up_p)
    return {"omega_rad": w, "alpha_rad": a, "axial_m": m[..., 0], "up_b": up_b}


def contact_clearance(r_pb: np.ndarray, m: np.ndarray, rest_body: tuple[np.ndarray, ...], pipe: Pipe) -> np.ndarray:
    """Height (m) of each contact (D1, D2, C) above the pipe's surface, (..., 3);
    ``rest_body`` holds the contacts in B (from M) as the probe carries them."""
    r = pipe.radius_m
    out = []
    for cb in rest_body:
        p = m + np.einsum("...ij,...j->...i", r_pb, cb)
        out.append(np.hypot(p[..., 1], p[..., 2]) - r)
    return np.stack(out, -1)


#: Pivot lines of :class:`Tilt`: (contact on the line, direction from, direction to, contacts it lifts).
PIVOTS = {
    "d1-c": ("d1", "d1", "c", ("d2",)),  # rock onto the left wheel and C: D2 lifts
    "d2-c": ("d2", "d2", "c", ("d1",)),  # rock onto the right wheel and C: D1 lifts
    "d1-d2": ("d1", "d1", "d2", ("c",)),  # the C end raised, pivoting on the paired contacts
    "c|d1-d2": ("c", "d1", "d2", ("d1", "d2")),  # the paired end raised, pivoting on C
}


@dataclass
class Tilt:
    """A rotation of the probe off its resting pose, by ``angle`` (a :class:`Channel`, rad):

    * ``pivot`` one of :data:`PIVOTS`: about a line through two contacts (or through
      C parallel to D1-D2) of the resting pose; a positive angle lifts the other
      contact(s) off the pipe;
    * ``pivot = "vertical"``: about the world's vertical through M (a twist by the
      hand), then set down onto its lowest contact (the probe keeps touching).
    """

    angle: Channel
    pivot: str

    def __post_init__(self) -> None:
        if self.pivot not in PIVOTS and self.pivot != "vertical":
            raise ValueError(f"unknown pivot {self.pivot!r}; choose one of {', '.join([*PIVOTS, 'vertical'])}")


class OffModelTrajectory(Trajectory):
    """A probe moved by :class:`PipeTrajectory` channels and, on top, rotated off
    its three-contact pose by :class:`Tilt` s (rocking on two contacts, one end
    raised, twisted about the vertical).  The truth then comes from the body's
    actual pose (:func:`pose_truth`): ``on_pipe`` while any contact touches,
    ``on_model`` while all three do (within :data:`ON_PIPE_LIFT_M`).
    """

    def __init__(self, base: PipeTrajectory, tilts: list[Tilt]) -> None:
        self.base = base
        self.tilts = list(tilts)
        self.duration_s = base.duration_s
        self.pipe = base.surface.pipe
        self.probe = base.surface.probe

    def _rest_contacts(self, a: np.ndarray, w: np.ndarray) -> dict[str, np.ndarray]:
        from cpe_service.contact.geometry import contacts as _contacts

        c = _contacts(a, w, self.probe, self.pipe)
        return {"d1": c.d1, "d2": c.d2, "c": c.c, "m": c.m}

    def _rest_body(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Contacts in B (from M) at the base pose, (N, 3) each."""
        a, w = self.base.alpha(t), self.base.omega(t)
        r0, _ = self.base.surface.rest_pose(a, w)
        rc = self._rest_contacts(a, w)
        return tuple(np.einsum("...ji,...j->...i", r0, rc[k] - rc["m"]) for k in ("d1", "d2", "c"))

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        shape = t.shape
        tf = t.reshape(-1)
        r, m = self.base.pose(tf)
        if not self.tilts:
            return r.reshape(shape + (3, 3)), m.reshape(shape + (3,))
        a, w = self.base.alpha(tf), self.base.omega(tf)
        rc = self._rest_contacts(a, w)
        shift = m - rc["m"]  # axial position and lift of the base pose
        pts = {k: v + shift for k, v in rc.items()}
        rest_body = tuple(np.einsum("...ji,...j->...i", r, pts[k] - m) for k in ("d1", "d2", "c"))
        for tilt in self.tilts:
            ang = tilt.angle(tf)
            if not np.any(ang):
                continue
            if tilt.pivot == "vertical":
                axis = np.broadcast_to(self.pipe.specific_force_pipe(1.0), m.shape)
                q = m
            else:
                on, frm, to, lifts = PIVOTS[tilt.pivot]
                q = m + np.einsum("...ij,...j->...i", r, rest_body[("d1", "d2", "c").index(on)])
                p_from = m + np.einsum("...ij,...j->...i", r, rest_body[("d1", "d2", "c").index(frm)])
                p_to = m + np.einsum("...ij,...j->...i", r, rest_body[("d1", "d2", "c").index(to)])
                axis = p_to - p_from
                axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
                free = m + np.einsum("...ij,...j->...i", r, rest_body[("d1", "d2", "c").index(lifts[0])])
                radial = free * np.array([0.0, 1.0, 1.0])
                lift_dir = np.einsum("...i,...i->...", np.cross(axis, free - q), radial)
                axis = axis * np.where(lift_dir < 0.0, -1.0, 1.0)[..., None]
            rot = _rodrigues(axis, ang)
            r = rot @ r
            m = q + np.einsum("...ij,...j->...i", rot, m - q)
            if tilt.pivot == "vertical":
                # set it down on its lowest contact, at the base pose's lift
                lift = self.base.lift(tf)
                for _ in range(3):
                    gap = contact_clearance(r, m, rest_body, self.pipe).min(axis=-1) - lift
                    n = m * np.array([0.0, 1.0, 1.0])
                    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
                    m = m - gap[..., None] * n
        return r.reshape(shape + (3, 3)), m.reshape(shape + (3,))

    def truth(self, t: np.ndarray) -> dict[str, np.ndarray]:
        t = np.asarray(t, dtype=float)
        r, m = self.pose(t)
        out = pose_truth(r, m, self.pipe)
        # keep omega continuous with the base channel (unwrapped, as PipeTrajectory gives it)
        w_base = self.base.omega(t)
        out["omega_rad"] = w_base + np.mod(out["omega_rad"] - w_base + np.pi, 2.0 * np.pi) - np.pi
        a_base = self.base.alpha(t)
        out["alpha_rad"] = a_base + np.mod(out["alpha_rad"] - a_base + np.pi, 2.0 * np.pi) - np.pi
        clear = contact_clearance(r, m, self._rest_body(t), self.pipe)
        out["on_pipe"] = clear.min(axis=-1) < ON_PIPE_LIFT_M
        out["on_model"] = clear.max(axis=-1) < ON_PIPE_LIFT_M
        return out

    def extra_accel(self, t: np.ndarray) -> np.ndarray | None:
        return self.base.extra_accel(t)

    def rolled(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The base motion's surface speeds; on the pipe while any contact touches."""
        v, da, _ = self.base.rolled(t)
        r, m = self.pose(t)
        clear = contact_clearance(r, m, self._rest_body(t), self.pipe)
        return v, da, clear.min(axis=-1) < ON_PIPE_LIFT_M


class WavedTrajectory(Trajectory):
    """A bare IMU in the hand, no pipe at all: a :class:`FreeTrajectory` (rests and
    turns between them) with the hand's waving on top: a small rotation vector
    ``rot`` (three :class:`Channel` s, rad, in B) and a displacement ``pos`` (three
    :class:`Channel` s, m, in P), both usually windowed to the moves.

    The truth has no pipe pose (``alpha_rad``, ``omega_rad`` NaN, ``on_pipe`` and
    ``on_model`` False) but the body's true up direction (``up_b``).
    """

    def __init__(self, free: FreeTrajectory, rot: tuple[Channel, Channel, Channel], pos: tuple[Channel, Channel, Channel]) -> None:
        self.free = free
        self.rot = tuple(rot)
        self.pos = tuple(pos)
        self.duration_s = free.duration_s

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        r, m = self.free.pose(t)
        vec = np.stack([c(t) for c in self.rot], -1)
        ang = np.linalg.norm(vec, axis=-1)
        axis = np.where(ang[..., None] > 0.0, vec / np.maximum(ang, 1e-300)[..., None], np.array([1.0, 0.0, 0.0]))
        r = r @ _rodrigues(axis, ang)
        m = m + np.stack([c(t) for c in self.pos], -1)
        return r, m

    def truth(self, t: np.ndarray) -> dict[str, np.ndarray]:
        out = self.free.truth(t)
        out["axial_m"] = out["axial_m"] + self.pos[0](np.asarray(t, dtype=float))
        return out
