"""Inverse model: heading alpha and clock angle omega from accelerometer readings at rest.

The thesis's Inverse Model (ch. 4) in the product's conventions
(``CONVENTIONS.md``):

1. **Start points.**  The thesis's analytical approximation (eqs 4.2-4.3,
   small-probe limit: a small probe reads ``g (sin a sin w, cos a sin w, cos w)``
   on a level pipe, so ``w = atan2(hypot(fx, fy), fz)``, ``a = atan2(fx, fy)``;
   on a pipe inclined by ``i``, ``Rz(a) f_B = g (sin i, cos i sin w, cos i cos w)``
   gives ``cos w = fz / (g cos i)`` and ``a = atan2(cos i sin w, sin i) -
   atan2(fy, fx)`` for either sign of ``sin w``) finds only two of the poses
   that fit a reading.  A large probe on its pipe (the thesis rig, b = l =
   180 mm on 507 mm OD) has up to six near 12:00 / 6:00 and crossways, and
   from the approximation alone Gauss-Newton misses the true pose for ~11 %
   of random poses.  So the primary starts come from an exact reduction to
   one equation in the heading (:func:`_root_starts`), all of whose roots are
   bracketed on a heading grid; the approximation is the fallback where the
   grid finds none, and where roots may share a grid cell the hint's (or the
   prior's) heading is a start too.
2. **Refinement** on the exact forward model
   (:func:`cpe_service.contact.geometry.reading_and_jacobian`, exact analytic
   Jacobian, never finite differences): a damped Gauss-Newton
   (Levenberg-Marquardt) on the two unknowns, on Python floats for one
   reading (``method="gn"``, the default), vectorized over readings and
   start points for :func:`solve_batch` (``method="batch"`` for one), or
   ``scipy.optimize.least_squares(method="lm")`` on the stacked sensor
   residuals with the Jacobian mapped through the mounts (``method="lm"``).
3. **Side of the pipe.**  On a level pipe (a, w) and (a + 180 deg, 360 deg - w)
   give identical readings; at 12:00 and 6:00 also (-a, w); on an inclined
   pipe the far-side solution still exists, just elsewhere.  Among the
   converged solutions whose chi-square is within :data:`SIDE_CHI2` of the
   best, the one nearest the ``prior`` pose, or else with the heading nearest
   ``heading_hint``, is returned.

Least squares over k sensors.  Sensor i reads ``y_i = R_i^T f_B`` (``R_i`` =
R_BS), so ``sum_i |R_i^T f_B - y_i|^2 / s_i^2 = W |f_B - b|^2 + const`` with
``W = sum 1/s_i^2`` and ``b`` the weighted mean of the body-frame readings
``R_i y_i``: the fast path solves that 3-residual problem, which has exactly
the same minimiser and normal matrix as the stacked 3k-residual problem.

Covariance: ``cov = (W J^T J + I / VAR_MAX)^-1`` (rad^2) with J the Jacobian
of f_B at the solution; the tiny regulariser ``1/VAR_MAX`` (VAR_MAX = pi^2/3,
the variance of a heading uniform on the circle) keeps it finite where the
heading is unobservable (exactly 12:00 or 6:00 for a small probe), so
``alpha_std`` grows there instead of becoming NaN.

SI units throughout: rad, m/s^2.  Depends on numpy; scipy only for
``method="lm"`` (imported there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from ..errors import EstimationError, GeometryError
from .geometry import (
    STANDARD_GRAVITY,
    Pipe,
    Probe,
    _kernel,
    _kernel_constants,
    _pitch,
    _where,
    contacts,
    reading_and_jacobian,
)

DEFAULT_SIGMA = 0.02
"""Per-axis accelerometer noise (1-sigma, m/s^2) assumed when none is given."""

MAGNITUDE_TOL = 0.1
"""A reading whose magnitude differs from g by more than this fraction of g is
rejected (the probe is moving or a sensor is faulty)."""

SIDE_CHI2 = 1.0
"""Solutions within this chi-square of the best fit (one sigma) are
indistinguishable from gravity alone; the heading hint (or the prior) chooses
among them.  Exact twins (the two sides of a level pipe) differ by 0."""

RESIDUAL_TOL = 0.05
"""A best fit whose residual exceeds this fraction of g is no solution (wrong
mounts, probe geometry or incline, or a moving probe)."""

VAR_MAX = np.pi**2 / 3.0
"""rad^2: variance of an angle uniform on the circle, caps the covariance."""

MAX_ITER = 200
SIDE_ITER = 40
"""Iterations for the starts that are not bracketed roots (the hint's heading,
the prior, the analytical approximation)."""
FOLD_RATIO = 0.02
"""A solution where the Jacobian's singular values differ by more than 1/FOLD_RATIO
lies near a fold: twins are close, and the hint's starts are refined to MAX_ITER."""

EXACT_FIT = 1e-13
"""A residual below this fraction of g is an exact fit: the iteration stops."""

ACCEPT_FIT = 1e-9
"""A start that runs out of iterations still converged if its residual is below
this fraction of g (far below any sensor's noise; seen at folds, where the steps
run along a flat valley)."""

STEP_TOL = 1e-10
"""rad: the iteration stops when a step is smaller than this (Gauss-Newton
converges quadratically on exact readings, so the error left is ~STEP_TOL^2)."""


class InverseResult(NamedTuple):
    """Pose from readings.

    For :func:`solve` the fields are scalars (cov a 2 x 2 array); for
    :func:`solve_batch` arrays of shape (N,) (cov (N, 2, 2)).

    Attributes:
        alpha_rad: heading in (-pi, pi].
        omega_rad: clock angle in [0, 2 pi).
        cov: covariance of (alpha, omega), rad^2.
        residual: norm of the stacked residual (model - readings), m/s^2.
        iterations: iterations used by the chosen start point.
        ok: the reading was usable and the solver converged (always True for
            :func:`solve`, which raises instead).
    """

    alpha_rad: Any
    omega_rad: Any
    cov: np.ndarray
    residual: Any
    iterations: Any
    ok: Any = True

    @property
    def alpha_std_rad(self):
        return np.sqrt(self.cov[..., 0, 0])

    @property
    def omega_std_rad(self):
        return np.sqrt(self.cov[..., 1, 1])


def _wrap_alpha(a: np.ndarray) -> np.ndarray:
    """(-pi, pi]"""
    a = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return np.where(a <= -np.pi, a + 2.0 * np.pi, a)


def _wrap_omega(w: np.ndarray) -> np.ndarray:
    """[0, 2 pi)"""
    w = np.mod(w, 2.0 * np.pi)
    return np.where(w >= 2.0 * np.pi - 1e-13, 0.0, w)


def _as_mounts(mounts, k: int) -> np.ndarray:
    """(k, 3, 3) R_BS from None (identity), one 3x3 matrix or a sequence of k."""
    if mounts is None:
        return np.broadcast_to(np.eye(3), (k, 3, 3))
    m = np.asarray(mounts, dtype=float)
    if m.shape == (3, 3):
        m = np.broadcast_to(m, (k, 3, 3))
    if m.shape != (k, 3, 3):
        raise ValueError(f"mounts must be one 3x3 R_BS or {k} of them (one per sensor), got shape {m.shape}")
    err = np.abs(np.einsum("kji,kjl->kil", m, m) - np.eye(3)).max()
    if err > 1e-6 or np.any(np.linalg.det(m) < 0):
        raise ValueError("mounts must be rotation matrices (R^T R = I, det = +1)")
    return m


def _as_sigma(sigma, k: int) -> np.ndarray:
    s = np.broadcast_to(np.asarray(DEFAULT_SIGMA if sigma is None else sigma, dtype=float), (k,))
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"sigma must be > 0 m/s^2, got {sigma!r}")
    return s


def _body_target(readings: np.ndarray, mounts: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted mean body-frame reading b (..., 3) and total weight W (1/(m/s^2)^2)."""
    weights = 1.0 / sigma**2
    body = np.einsum("kij,...kj->...ki", mounts, readings)  # f_B = R_BS f_S
    return np.einsum("k,...ki->...i", weights, body) / weights.sum(), float(weights.sum())


def approximate(body: np.ndarray, pipe: Pipe, g: float = STANDARD_GRAVITY) -> tuple[np.ndarray, np.ndarray]:
    """Analytical approximation (thesis eqs 4.2-4.3 in our conventions).

    Args:
        body: body-frame readings (..., 3), m/s^2.
    Returns:
        alpha, omega (rad), each (..., 2): the two signs of ``sin omega``
        (the first with ``sin omega >= 0``).
    """
    fx, fy, fz = body[..., 0], body[..., 1], body[..., 2]
    si, ci = np.sin(pipe.incline_rad), np.cos(pipe.incline_rad)
    norm = np.sqrt(fx * fx + fy * fy + fz * fz)
    scale = np.where(norm > 0, norm, g) * ci
    cw = np.clip(fz / scale, -1.0, 1.0)
    sw = np.sqrt(1.0 - cw * cw)
    psi = np.arctan2(fy, fx)
    alpha = np.stack([np.arctan2(ci * sw, si) - psi, np.arctan2(-ci * sw, si) - psi], -1)
    omega = np.stack([np.arctan2(sw, cw), np.arctan2(-sw, cw)], -1)
    return alpha, omega


def _feasible_alpha(probe: Probe, pipe: Pipe) -> np.ndarray:
    """Headings (rad, a grid of 720) where the probe can rest; GeometryError if none."""
    grid = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    _, _, valid = reading_and_jacobian(grid, 0.0, probe, pipe)
    if not np.any(valid):
        _no_heading(grid, probe, pipe)
    return grid[valid]


def _no_heading(grid: np.ndarray, probe: Probe, pipe: Pipe) -> None:
    """Raise GeometryError: the probe cannot rest at any heading (with the forward model's reason)."""
    reason = "the forward model has no solution"
    try:
        contacts(grid, 0.0, probe, pipe)
    except GeometryError as exc:
        reason = str(exc).split(" at alpha")[0]
        raise GeometryError(f"the probe cannot rest on three contacts at any heading: {reason}") from exc
    raise GeometryError(f"the probe cannot rest on three contacts at any heading: {reason}")


GN_CHUNK = 16384
"""Start points per chunk in the first :data:`GN_CHUNK_ITER` iterations of the batch
solver (keeps the working arrays in cache while most starts are still running)."""

GN_CHUNK_ITER = 2
"""Iterations run chunk by chunk before the remaining starts are merged."""


def _lm_step(jac, rx, ry, rz, lam, eps):
    """One damped Gauss-Newton (Levenberg-Marquardt) step on (alpha, omega).

    ``jac`` = (dfx/da, dfy/da, dfz/da, dfx/dw, dfy/dw, dfz/dw), ``r`` the
    residual f - target; plain arithmetic, so it serves Python floats (the
    single solve) and arrays (the batch) alike.  Returns (d_alpha, d_omega).
    """
    ja0, ja1, ja2, jw0, jw1, jw2 = jac
    # normal equations  (J^T J + lam diag(J^T J) + lam eps I) delta = -J^T r
    h11 = ja0 * ja0 + ja1 * ja1 + ja2 * ja2
    h22 = jw0 * jw0 + jw1 * jw1 + jw2 * jw2
    h12 = ja0 * jw0 + ja1 * jw1 + ja2 * jw2
    g1 = ja0 * rx + ja1 * ry + ja2 * rz
    g2 = jw0 * rx + jw1 * ry + jw2 * rz
    a11 = h11 + lam * (h11 + eps)
    a22 = h22 + lam * (h22 + eps)
    det = a11 * a22 - h12 * h12
    return -(a22 * g1 - h12 * g2) / det, -(a11 * g2 - h12 * g1) / det


def _gauss_newton(
    alpha: np.ndarray,
    omega: np.ndarray,
    target: np.ndarray,
    used: np.ndarray,
    probe: Probe,
    pipe: Pipe,
    g: float,
    max_iter: np.ndarray,
    per_row: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Damped Gauss-Newton (Levenberg-Marquardt) on |f_B(a, w) - target|^2, vectorized.

    The array twin of :func:`_gn_point` (same steps, same stopping rules),
    on the components of :func:`cpe_service.contact.geometry._kernel`; start points
    that have stopped leave the working set.

    Args:
        alpha, omega: start points (M,) rad; target (M / per_row, 3) m/s^2
            (start m refines towards target row m // per_row); used (M,)
            bool: the start points to refine (the others are left alone);
            max_iter (M,) iterations allowed per start.
    Returns:
        alpha, omega, cost (M,) (m/s^2)^2; J (6, U) m/s^2 per rad at the
        solutions of the U used starts (in the order of ``flatnonzero(used)``;
        rows dfx/da, dfy/da, dfz/da, dfx/dw, dfy/dw, dfz/dw, zero where the
        probe cannot rest at the start); iterations (M,), converged (M,) bool.
        Unused starts and starts where the probe cannot rest get cost inf and
        converged False.
    """
    consts = _kernel_constants(probe, pipe, g)
    m = alpha.shape[0]
    out_a = np.asarray(alpha, dtype=float).copy()
    out_w = np.asarray(omega, dtype=float).copy()
    out_cost = np.full(m, np.inf)
    out_it = np.zeros(m, dtype=int)
    out_conv = np.zeros(m, dtype=bool)
    flat = np.flatnonzero(used)
    out_jac = np.zeros((6, flat.size))
    caps = np.broadcast_to(np.asarray(max_iter), (m,))[flat]
    n_iter = int(np.max(max_iter, initial=0))
    floor = (EXACT_FIT * g) ** 2
    accept = (ACCEPT_FIT * g) ** 2
    step_tol2 = STEP_TOL**2
    eps = 1e-9 * g * g
    done = []  # (positions in flat, alpha, omega, cost, *J, iterations, converged) of the starts that stopped

    def evaluate(a, w, bx, by, bz):
        o = _kernel(np.cos(a), np.sin(a), np.cos(w), np.sin(w), *consts, np.sqrt, _where)
        rx, ry, rz = o[0] - bx, o[1] - by, o[2] - bz
        cost = rx * rx
        cost += ry * ry
        cost += rz * rz
        valid = o[9]
        if not valid.all():
            cost[~valid] = np.inf
        return list(o[3:9]), rx, ry, rz, cost, valid

    def begin(lo: int, hi: int) -> list[np.ndarray]:
        """Working state of the starts flat[lo:hi]: positions in flat, alpha, omega,
        target (3), residual (3), cost, damping, iteration cap, J (6); the starts
        where the probe cannot rest are left out (cost inf)."""
        f = flat[lo:hi]
        a, w = out_a[f], out_w[f]
        rows = f // per_row
        bx, by, bz = target[rows, 0], target[rows, 1], target[rows, 2]
        jac, rx, ry, rz, cost, valid = evaluate(a, w, bx, by, bz)
        out_cost[f] = cost
        state = [np.arange(lo, hi), a, w, bx, by, bz, rx, ry, rz, cost, np.full(f.size, 1e-6), caps[lo:hi], *jac]
        if not valid.all():
            keep = np.flatnonzero(valid)
            state = [v[keep] for v in state]
        return state

    def iterate(state: list[np.ndarray], it: int) -> list[np.ndarray]:
        """Iteration ``it`` on the working state; the starts that stop leave it (to ``done``)."""
        idx, a, w, bx, by, bz, rx, ry, rz, cost, lam, cap, *jac = state
        da, dw = _lm_step(jac, rx, ry, rz, lam, eps)
        a_n, w_n = a + da, w + dw
        jac_n, sx, sy, sz, c_n, _ = evaluate(a_n, w_n, bx, by, bz)
        acc = c_n <= cost
        lam_n = np.maximum(lam * 0.1, 1e-12)
        rej = np.flatnonzero(~acc)
        if rej.size:  # rejected steps: the point stays, the damping grows
            for new, old in zip((a_n, w_n, sx, sy, sz, c_n, *jac_n), (a, w, rx, ry, rz, cost, *jac)):
                new[rej] = old[rej]
            lam_n[rej] = lam[rej] * 10.0
        state = [idx, a_n, w_n, bx, by, bz, sx, sy, sz, c_n, lam_n, cap, *jac_n]
        # stop: a tiny step (|delta| < STEP_TOL) or an accepted exact fit; or no
        # step reduces the cost (a minimum to working precision)
        da *= da
        dw *= dw
        da += dw
        fin = (da < step_tol2) | (acc & (c_n < floor)) | (lam_n > 1e12)
        # out of iterations (a fold: long steps along a flat valley), a fit within
        # ACCEPT_FIT g is exact for any purpose
        out = it >= cap
        conv = fin | (out & (c_n < accept))
        fin |= out
        if not fin.any():
            return state
        f = np.flatnonzero(fin)
        done.append((idx[f], a_n[f], w_n[f], c_n[f], *(v[f] for v in jac_n), it, conv[f]))
        live = np.flatnonzero(~fin)
        return [v[live] for v in state]

    # the first iterations (most starts stop there) in chunks that stay in cache,
    # then the few starts still running all together
    first = min(GN_CHUNK_ITER, n_iter)
    parts = []
    for lo in range(0, flat.size, GN_CHUNK):
        state = begin(lo, min(lo + GN_CHUNK, flat.size))
        for it in range(1, first + 1):
            if state[0].size == 0:
                break
            state = iterate(state, it)
        parts.append(state)
    state = [np.concatenate(v) for v in zip(*parts)] if len(parts) > 1 else parts[0] if parts else begin(0, 0)
    for it in range(first + 1, n_iter + 1):
        if state[0].size == 0:
            break
        state = iterate(state, it)
    if done:  # the stopped starts, written once
        pos = np.concatenate([d[0] for d in done])
        for k in range(6):
            out_jac[k, pos] = np.concatenate([d[4 + k] for d in done])
        f_idx = flat[pos]
        out_a[f_idx], out_w[f_idx], out_cost[f_idx] = (np.concatenate([d[k] for d in done]) for k in (1, 2, 3))
        out_it[f_idx] = np.repeat([d[10] for d in done], [d[0].size for d in done])
        out_conv[f_idx] = np.concatenate([d[11] for d in done])
    return out_a, out_w, out_cost, out_jac, out_it, out_conv


def _pick(cond: bool, x: float, y: float) -> float:
    return x if cond else y


def _gn_point(a: float, w: float, b: tuple[float, float, float], consts: tuple, g: float, max_iter: int):
    """The damped Gauss-Newton of :func:`_gauss_newton` for one start, on Python floats.

    Same equations (:func:`cpe_service.contact.geometry._kernel`), without numpy's
    per-call overhead: the single-reading path.  Returns
    ``(alpha, omega, cost, (dfx/da, dfy/da, dfz/da, dfx/dw, dfy/dw, dfz/dw), iterations, converged)``.
    """
    cos, sin, sqrt = math.cos, math.sin, math.sqrt
    bx, by, bz = b
    o = _kernel(cos(a), sin(a), cos(w), sin(w), *consts, sqrt, _pick)
    if not o[9]:
        return a, w, math.inf, o[3:9], 0, False
    rx, ry, rz = o[0] - bx, o[1] - by, o[2] - bz
    cost = rx * rx + ry * ry + rz * rz
    floor = (EXACT_FIT * g) ** 2
    eps = 1e-9 * g * g
    lam = 1e-6
    for it in range(1, max_iter + 1):
        da, dw = _lm_step(o[3:9], rx, ry, rz, lam, eps)
        o2 = _kernel(cos(a + da), sin(a + da), cos(w + dw), sin(w + dw), *consts, sqrt, _pick)
        sx, sy, sz = o2[0] - bx, o2[1] - by, o2[2] - bz
        c2 = sx * sx + sy * sy + sz * sz
        small = math.hypot(da, dw) < STEP_TOL
        if o2[9] and c2 <= cost:
            a, w, o, cost, rx, ry, rz = a + da, w + dw, o2, c2, sx, sy, sz
            lam = max(lam * 0.1, 1e-12)
            if small or cost < floor:
                return a, w, cost, o[3:9], it, True
        elif small:  # a step this small changes nothing: converged (rounding decides the cost)
            return a, w, cost, o[3:9], it, True
        else:
            lam *= 10.0
            if lam > 1e12:  # no step reduces the cost: a minimum to working precision
                return a, w, cost, o[3:9], it, True
    # out of iterations (a fold: long steps along a flat valley); a fit this close is exact
    return a, w, cost, o[3:9], max_iter, cost < (ACCEPT_FIT * g) ** 2


ROOT_GRID = 72
"""Headings sampled (every 5 deg) to bracket the solutions of the 1-D reduction."""

MAX_ROOTS = 12
"""At most this many bracketed solutions per reading are refined."""

GRID_PHASE = 0.381966011250105
"""Offset of the heading grid, in steps (golden section)."""

ROOT_NEWTON = 2
"""Safeguarded Newton steps on each bracketed root of the 1-D reduction."""

EDGE_ROOT = 0.5
"""Grid headings next to infeasible ones are starts when |h| is below this fraction of |b|."""

ROOT_CHUNK = 4096
"""Readings per chunk of the heading grid (keeps the (chunk, grid) arrays in cache)."""

NEAR_ROOT = 0.05
"""A local minimum of |h| below this fraction of |b| is refined too (a double root)."""


def _root_starts(
    target: np.ndarray, probe: Probe, pipe: Pipe, newton: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Every solution of the exact 1-D reduction, bracketed on a heading grid.

    The body frame at (a, w) is ``R_PB = Rx(w) R0(a)`` with ``R0(a) = [x y z]``
    the body axes at the top, so a reading b satisfies
    ``R0(a) b = Rx(w)^T f_P = |b| (sin i, cos i sin w, cos i cos w)``.  Its
    first component is one equation in the heading alone,
    ``h(a) = p ca bx - sa by - q ca bz - |b| sin i = 0`` (p, q: cosine and sine
    of the probe's pitch at the top, from the forward model), linear in b:
    it is sampled on :data:`ROOT_GRID` headings for all readings at once
    (a matrix product, in chunks of rows), each sign change gives a heading
    by linear interpolation, and ``w = atan2(v1, v2)`` follows from the other
    two components.  Double roots do not change sign (at 12:00 / 6:00 on a
    level pipe ``h = ca (p bx - q bz)`` and the pitch is extremal at a = 0,
    180 deg), so local minima of |h| below :data:`NEAR_ROOT` |b| are starts
    too.  A large probe on a small pipe has up to six poses per reading near
    12:00 / 6:00 and crossways; the thesis's approximation (eqs 4.2-4.3)
    finds only two of them.

    Returns:
        alpha, omega (N, MAX_ROOTS) rad, ``used`` (N, MAX_ROOTS) bool, and
        ``clustered`` (N,) bool: not exactly two clean sign changes (solutions
        may lie closer together than a grid step), and whether the probe can
        rest at every grid heading.
    Raises:
        GeometryError: the probe cannot rest on the pipe at any heading.
    """
    # offset by an irrational fraction of a step so that round headings (0, 90 deg, ...)
    # where roots often sit are not grid points
    grid = -np.pi + (np.arange(ROOT_GRID) + GRID_PHASE) * (2.0 * np.pi / ROOT_GRID)
    level = Pipe(pipe.od_m)
    shape_consts = _kernel_constants(probe, level, 1.0)[:3]  # (r, b/2, l)
    # on a level pipe with unit gravity at the top, f_B = (q, 0, p)
    unit, _, valid = reading_and_jacobian(grid, 0.0, probe, level, 1.0)
    if not np.any(valid):
        _no_heading(grid, probe, pipe)
    q, p = unit[:, 0], unit[:, 2]
    ca, sa = np.cos(grid), np.sin(grid)
    m0 = np.stack([p * ca, -sa, -q * ca])  # (3, G): h + |b| sin i = b @ m0
    m0_ext = np.concatenate([m0[:, -1:], m0, m0[:, :1]], axis=1)
    ok_col = (valid & np.roll(valid, -1))[:, None]
    edge_cols = np.flatnonzero(valid & ~(np.roll(valid, -1) & np.roll(valid, 1)))
    si = np.sin(pipe.incline_rad)
    n = target.shape[0]
    alpha = np.zeros((n, MAX_ROOTS))
    omega = np.zeros((n, MAX_ROOTS))
    used = np.zeros((n, MAX_ROOTS), dtype=bool)
    clustered = np.zeros(n, dtype=bool)
    for lo in range(0, n, ROOT_CHUNK):
        b = target[lo : lo + ROOT_CHUNK]
        norm = np.sqrt(np.einsum("ni,ni->n", b, b))
        # h on the grid, heading by heading (rows contiguous over the readings), with one
        # wrapped heading each side: h_prev, h, h_next are views
        h_ext = m0_ext.T @ b.T
        if si != 0.0:
            h_ext -= norm * si
        h_prev, h, h_next = h_ext[:-2], h_ext[1:-1], h_ext[2:]
        cross = ok_col & ((h == 0.0) | (h * h_next < 0.0))  # a root in the cell [j, j+1]
        # |h| < NEAR_ROOT |b| is rare: the extrema tests run on those grid points only
        lim = NEAR_ROOT * norm
        c_s, r_s = np.divmod(np.flatnonzero(ok_col & (h < lim) & (h > -lim)), b.shape[0])
        h_s, h_p, h_n = h[c_s, r_s], h_prev[c_s, r_s], h_next[c_s, r_s]
        # local extrema of h near zero: double roots or two roots in one cell
        dip_rows = r_s[(h_p - h_s) * (h_n - h_s) > 0.0]
        m_s = np.abs(h_s)
        near = (m_s <= np.abs(h_p)) & (m_s <= np.abs(h_n)) & ~(cross[c_s, r_s] | cross[c_s - 1, r_s])
        pick = cross.T.copy()  # (readings, headings): the roots of a reading in heading order
        pick[r_s[near], c_s[near]] = True
        if edge_cols.size:
            # a solution next to a heading where the probe cannot rest is not bracketed
            c_e, r_e = np.nonzero(np.abs(h[edge_cols]) < EDGE_ROOT * norm)
            pick[r_e, edge_cols[c_e]] = True
        rows, cols = np.divmod(np.flatnonzero(pick), ROOT_GRID)
        rank = np.arange(rows.size) - np.searchsorted(rows, rows, side="left")
        keep = rank < MAX_ROOTS
        rows, cols, rank = rows[keep], cols[keep], rank[keep]
        h0, h1 = h[cols, rows], h_next[cols, rows]
        cross_rc = cross[cols, rows]
        frac = np.where(cross_rc & (h0 != 0.0), h0 / np.where(h0 == h1, 1.0, h0 - h1), 0.0)
        step = 2.0 * np.pi / ROOT_GRID
        a_root = grid[cols] + frac * step
        b0, b1, b2 = b[rows, 0], b[rows, 1], b[rows, 2]
        c_i = si * norm[rows]
        # safeguarded Newton on h inside each bracket [left, right] (bisection when Newton leaves it)
        bracketed = cross_rc & (h0 != 0.0)
        left, right, h_left = grid[cols], grid[cols] + step, h0
        for _ in range(newton):
            # on the level pipe with unit gravity the top reading is (q, 0, p): the pitch alone
            car, sar = np.cos(a_root), np.sin(a_root)
            qr, pr, dq, dp, _ = _pitch(car, sar, *shape_consts, np.sqrt, _where)
            hx = (pr * car) * b0 - sar * b1 - (qr * car) * b2 - c_i
            dh = (dp * car - pr * sar) * b0 - car * b1 - (dq * car - qr * sar) * b2
            same = (hx > 0.0) == (h_left > 0.0)
            left, h_left = np.where(same, a_root, left), np.where(same, hx, h_left)
            right = np.where(same, right, a_root)
            with np.errstate(divide="ignore", invalid="ignore"):
                a_new = a_root - hx / dh
            inside = np.isfinite(a_new) & (a_new > left) & (a_new < right)
            a_root = np.where(bracketed & (hx != 0.0), np.where(inside, a_new, 0.5 * (left + right)), a_root)
        car, sar = np.cos(a_root), np.sin(a_root)
        qr, pr, dq, dp, _ = _pitch(car, sar, *shape_consts, np.sqrt, _where)
        dh = (dp * car - pr * sar) * b0 - car * b1 - (dq * car - qr * sar) * b2
        # a root whose slope disagrees with the grid's secant over its cell (sign, or
        # more than a factor 2) shares the cell with other roots (a fold): refine
        # from the hint too
        span = np.where(bracketed, h1 - h0, h1 - h_prev[cols, rows])
        width = np.where(bracketed, step, 2.0 * step)
        ratio = np.abs(dh) * width
        folded = cross_rc & ((dh * span <= 0.0) | (ratio < 0.5 * np.abs(span)) | (ratio > 2.0 * np.abs(span)))
        fold_rows = np.zeros(b.shape[0], dtype=bool)
        fold_rows[rows[folded]] = True
        v1 = pr * sar * b0 + car * b1 - qr * sar * b2
        v2 = qr * b0 + pr * b2
        alpha[lo + rows, rank] = a_root
        omega[lo + rows, rank] = np.arctan2(v1, v2)
        used[lo + rows, rank] = True
        # near a small extremum of h a second root may share a cell
        fold_rows[dip_rows] = True
        clustered[lo : lo + ROOT_CHUNK] = (np.count_nonzero(cross, 0) != 2) | fold_rows
    return alpha, omega, used, clustered, bool(np.all(valid))


def _starts(
    target: np.ndarray, probe: Probe, pipe: Pipe, g: float, heading_hint, prior, newton: int = 3, force_hint=False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start points (N, S) rad and which are used, for body-frame targets (N, 3).

    ``newton``: safeguarded Newton steps on the bracketed roots (the batch
    path; the single path refines with its cheap scalar Gauss-Newton instead).

    Every bracketed solution of the exact 1-D reduction
    (:func:`_root_starts`), the thesis's analytical approximation (both signs
    of sin omega) where the reduction found none (a reading far from any
    pose), and the prior pose when given, else, where the reduction's
    solutions may cluster, the hint's heading with the approximation's two omegas.  Start headings where the probe cannot rest
    are moved to the nearest heading where it can.
    """
    a_apx, w_apx = approximate(target, pipe, g)
    a_rt, w_rt, used_rt, clustered, everywhere = _root_starts(target, probe, pipe, newton)
    # the approximation is refined where the grid found nothing
    fallback = np.broadcast_to(~np.any(used_rt, -1)[:, None], a_apx.shape)
    parts_a, parts_w, parts_u = [a_apx, a_rt], [w_apx, w_rt], [fallback, used_rt]
    if prior is not None:
        pa, pw = (np.broadcast_to(np.asarray(v, dtype=float).reshape(-1, 1), a_apx[..., :1].shape) for v in prior)
        parts_u.append(np.ones(pa.shape, bool))
    else:
        # where solutions may cluster within a grid step, start at the hint too
        pa = np.broadcast_to(np.asarray(heading_hint, dtype=float).reshape(-1, 1), a_apx.shape)
        pw = w_apx
        parts_u.append(np.broadcast_to((clustered | force_hint)[:, None], a_apx.shape))
    parts_a.append(pa)
    parts_w.append(pw)
    a0 = np.concatenate(parts_a, -1)
    w0 = np.concatenate(parts_w, -1)
    used = np.concatenate(parts_u, -1)
    if everywhere:  # every heading is feasible: so is every start
        return a0, w0, used
    _, _, v0 = reading_and_jacobian(a0[used], w0[used], probe, pipe, g)
    bad = np.zeros(used.shape, dtype=bool)
    bad[used] = ~v0
    if np.any(bad):
        feas = _feasible_alpha(probe, pipe)
        nearest = np.argmin(np.abs(_wrap_alpha(a0[bad][:, None] - feas[None, :])), -1)
        a0 = a0.copy()
        a0[bad] = feas[nearest]
    return a0, w0, used


def _select(
    alpha: np.ndarray,
    omega: np.ndarray,
    chi2: np.ndarray,
    ok: np.ndarray,
    heading_hint: float,
    prior: tuple[float, float] | None,
) -> np.ndarray:
    """Index (N,) of the chosen start among S for each reading; arrays are (N, S)."""
    chi = np.where(ok, chi2, np.inf)
    best = chi[:, 0]
    for col in chi.T[1:]:  # column by column: much faster than a reduction over a short axis
        best = np.minimum(best, col)
    best = np.where(np.isfinite(best), best, 0.0)[:, None]
    # the distances of the plausible solutions only (a few per reading)
    rows, cols = np.divmod(np.flatnonzero(chi <= best + SIDE_CHI2), chi.shape[-1])

    def at(v):  # a scalar, (N, 1) or (N, S) angle at the plausible solutions
        return np.broadcast_to(np.asarray(v, dtype=float), chi.shape)[rows, cols]

    if prior is None:
        dist = np.abs(_wrap_alpha(alpha[rows, cols] - at(heading_hint)))
    else:
        da = _wrap_alpha(alpha[rows, cols] - at(prior[0]))
        dw = _wrap_alpha(omega[rows, cols] - at(prior[1]))
        dist = np.hypot(da, dw)
    # nearest plausible; ties broken by the better fit
    score = np.full(chi.shape, np.inf)
    score[rows, cols] = dist + 1e-9 * (chi[rows, cols] - best[rows, 0]) / (SIDE_CHI2 + 1.0)
    return np.argmin(score, -1)


def _prepare(readings, mounts, sigma, g: float, k_axis: int):
    y = np.asarray(readings, dtype=float)
    if y.shape[-1] != 3 or y.ndim != k_axis + 2:
        raise ValueError(f"readings must be 3-vectors (m/s^2), one per sensor; got shape {y.shape}")
    if not np.all(np.isfinite(y)):
        raise EstimationError("readings must be finite numbers")
    k = y.shape[-2]
    if k < 1:
        raise ValueError("at least one sensor reading is needed")
    r_bs = _as_mounts(mounts, k)
    s = _as_sigma(sigma, k)
    if not (np.isfinite(g) and g > 0):
        raise ValueError(f"g must be > 0 m/s^2, got {g!r}")
    mag = np.linalg.norm(y, axis=-1)
    bad_mag = np.any(np.abs(mag - g) > MAGNITUDE_TOL * g, axis=-1)
    return y, r_bs, s, mag, bad_mag


def _iteration_caps(n_s: int, max_iter: int, side_iter: int = SIDE_ITER) -> np.ndarray:
    """Iterations allowed per start column: the bracketed roots get ``max_iter``
    (slow, linear convergence at folds), the other starts ``side_iter``."""
    caps = np.full(n_s, min(max_iter, side_iter))
    caps[2 : 2 + MAX_ROOTS] = max_iter
    return caps


def _normal_matrix(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(J^T J)_aa, (J^T J)_aw, (J^T J)_ww (N,) of J (N, 3, 2), (m/s^2 per rad)^2."""
    ja, jw = jac[..., 0], jac[..., 1]
    ja0, ja1, ja2, jw0, jw1, jw2 = ja[:, 0], ja[:, 1], ja[:, 2], jw[:, 0], jw[:, 1], jw[:, 2]
    return (
        ja0 * ja0 + ja1 * ja1 + ja2 * ja2,
        ja0 * jw0 + ja1 * jw1 + ja2 * jw2,
        jw0 * jw0 + jw1 * jw1 + jw2 * jw2,
    )


def _folded(jac: np.ndarray) -> np.ndarray:
    """(N,) bool: J (N, 3, 2) nearly loses rank (a fold of the forward map: twins nearby)."""
    h11, h12, h22 = _normal_matrix(jac)
    tr = h11 + h22
    det = h11 * h22 - h12**2
    # lambda_min / lambda_max of J^T J below FOLD_RATIO^2 (det/tr^2 ~ lambda_min/lambda_max)
    return det < (FOLD_RATIO**2) * tr * tr


def _solve_arrays(y, r_bs, s, probe, pipe, g, heading_hint, prior, max_iter, force_hint=None):
    """Core over N readings y (N, k, 3): returns chosen (alpha, omega, cov, residual, iters, conv).

    Readings whose chosen pose lies at a fold are solved again with the
    hint's starts refined to ``max_iter`` (``force_hint``)."""
    n = y.shape[0]
    target, weight = _body_target(y, r_bs, s)
    second = force_hint is not None
    a0, w0, used = _starts(
        target, probe, pipe, g, heading_hint, prior, ROOT_NEWTON, force_hint if second else False
    )
    caps = _iteration_caps(a0.shape[-1], max_iter, max_iter if second else SIDE_ITER)
    # drop the start columns no reading uses
    cols = np.flatnonzero(np.any(used, 0))
    a0, w0, used, caps = a0[:, cols], w0[:, cols], used[:, cols], caps[cols]
    n_s = a0.shape[-1]
    caps = np.tile(caps, n)
    used = used.reshape(-1)
    a, w, cost, jac_used, iters, conv = _gauss_newton(
        a0.reshape(-1), w0.reshape(-1), target, used, probe, pipe, g, caps, n_s
    )
    shape = (n, n_s)
    a, w, cost, iters, conv = (v.reshape(shape) for v in (a, w, cost, iters, conv))
    chi2 = weight * cost
    pick = _select(a, w, chi2, conv, heading_hint, prior)
    rows = np.arange(n)
    # J (n, 3, 2) of the chosen starts (zero for an unused one: no start converged)
    chosen = rows * n_s + pick
    k_used = np.cumsum(used)[chosen] - 1
    j6 = jac_used[:, np.maximum(k_used, 0)]
    j6[:, ~used[chosen]] = 0.0
    jac = j6.reshape(2, 3, n).transpose(2, 1, 0)
    out = _finish(a[rows, pick], w[rows, pick], jac, weight, y, r_bs, probe, pipe, g, iters[rows, pick], conv[rows, pick])
    if second or prior is not None:
        return out
    fold = np.flatnonzero(_folded(jac))
    if fold.size:
        hint = np.broadcast_to(np.asarray(heading_hint, dtype=float).reshape(-1, 1), (n, 1))[fold]
        again = _solve_arrays(y[fold], r_bs, s, probe, pipe, g, hint, None, max_iter, np.ones(fold.size, bool))
        for full, part in zip(out, again):
            full[fold] = part
    return out


def _solve_point(y, r_bs, s, probe, pipe, g, heading_hint, prior, max_iter, force_hint=False):
    """One reading y (k, 3): multi-start scalar Gauss-Newton, the side selection, the covariance.

    A pose at a fold is solved again with the hint's starts refined to ``max_iter``."""
    target, weight = _body_target(y, r_bs, s)
    a0, w0, used = _starts(target[None], probe, pipe, g, heading_hint, prior, 0, force_hint)
    consts = _kernel_constants(probe, pipe, g)
    b = (float(target[0]), float(target[1]), float(target[2]))
    caps = _iteration_caps(a0.shape[-1], max_iter, max_iter if force_hint else SIDE_ITER)[np.flatnonzero(used[0])]
    sols = [_gn_point(float(a), float(w), b, consts, g, int(c)) for a, w, c in zip(a0[used], w0[used], caps)]
    a, w, cost, iters, conv = (np.array([[v[i] for v in sols]]) for i in (0, 1, 2, 4, 5))
    pick = int(_select(a, w, weight * cost, conv, heading_hint, prior)[0])
    j = np.array(sols[pick][3]).reshape(2, 3).T[None]
    if not force_hint and prior is None and _folded(j)[0]:
        return _solve_point(y, r_bs, s, probe, pipe, g, heading_hint, prior, max_iter, True)
    return _finish(a[:, pick], w[:, pick], j, weight, y[None], r_bs, probe, pipe, g, iters[:, pick], conv[:, pick])


def _finish(a, w, jac, weight, y, r_bs, probe, pipe, g, iters, conv):
    """Wrap the chosen poses (N,), their covariance from J (N, 3, 2) and the stacked residual."""
    # cov = (W J^T J + I / VAR_MAX)^-1, the 2 x 2 inverse written out
    h11, h12, h22 = _normal_matrix(jac)
    i11 = weight * h11 + 1.0 / VAR_MAX
    i22 = weight * h22 + 1.0 / VAR_MAX
    i12 = weight * h12
    det = i11 * i22 - i12 * i12
    cov = np.empty(jac.shape[:1] + (2, 2))
    cov[:, 0, 0] = i22 / det
    cov[:, 1, 1] = i11 / det
    cov[:, 0, 1] = cov[:, 1, 0] = -i12 / det
    o = _kernel(np.cos(a), np.sin(a), np.cos(w), np.sin(w), *_kernel_constants(probe, pipe, g), np.sqrt, _where)
    # f_S = f_B @ R_BS, sensor by sensor
    model = np.empty(y.shape)
    for k, r in enumerate(r_bs.tolist()):
        for j in range(3):
            model[:, k, j] = o[0] * r[0][j] + o[1] * r[1][j] + o[2] * r[2][j]
    model -= y
    resid = np.sqrt(np.einsum("nkj,nkj->n", model, model))
    # no pose of this probe on this pipe explains the reading
    conv = conv & (resid <= RESIDUAL_TOL * g)
    return _wrap_alpha(a), _wrap_omega(w), cov, resid, iters, conv


def solve(
    readings,
    probe: Probe,
    pipe: Pipe,
    mounts=None,
    heading_hint: float = 0.0,
    prior: tuple[float, float] | None = None,
    g: float = STANDARD_GRAVITY,
    sigma: float | Sequence[float] | None = None,
    method: str = "gn",
    max_iter: int = MAX_ITER,
) -> InverseResult:
    """Pose (alpha, omega) from one reading of one or more sensors at rest.

    Args:
        readings: (3,) one sensor, or (k, 3) k sensors; m/s^2 in each
            sensor's frame.
        mounts: R_BS of the sensors: None (identity), one 3x3, or (k, 3, 3).
        heading_hint: rad; picks the side of the pipe when gravity cannot.
        prior: (alpha, omega) rad; when given, the solution nearest to it is
            picked instead (continuity).
        g: m/s^2.
        sigma: per-axis 1-sigma noise, m/s^2 (scalar or one per sensor);
            default :data:`DEFAULT_SIGMA`.
        method: ``"gn"`` (damped Gauss-Newton on Python floats, default,
            fastest for one reading), ``"batch"`` (the vectorized solver of
            :func:`solve_batch` on one reading) or ``"lm"``
            (``scipy.optimize.least_squares(method="lm")`` on the stacked
            sensor residuals with the analytic Jacobian ``R_BS^T J``).
            All three use the same start points and side selection.
    Raises:
        GeometryError: the probe cannot rest on three contacts on this pipe.
        EstimationError: a reading's magnitude is not near g, or no convergence.
    """
    y = np.asarray(readings, dtype=float)
    if y.ndim == 1:
        y = y[None, :]
    y, r_bs, s, mag, bad_mag = _prepare(y[None], mounts, sigma, g, 1)
    if bad_mag[0]:
        i = int(np.argmax(np.abs(mag[0] - g)))
        raise EstimationError(
            f"reading of sensor {i} has magnitude {mag[0, i]:.4g} m/s^2, not near g = {g:.6g} m/s^2 "
            f"(more than {MAGNITUDE_TOL:.0%} off): the probe is moving or the sensor is faulty"
        )
    if method == "gn":
        a, w, cov, resid, it, conv = _solve_point(y[0], r_bs, s, probe, pipe, g, heading_hint, prior, max_iter)
    elif method == "batch":
        a, w, cov, resid, it, conv = _solve_arrays(y, r_bs, s, probe, pipe, g, heading_hint, prior, max_iter)
    elif method == "lm":
        a, w, cov, resid, it, conv = _solve_lm(y[0], r_bs, s, probe, pipe, g, heading_hint, prior, max_iter)
    else:
        raise ValueError(f"method must be 'gn', 'batch' or 'lm', got {method!r}")
    if not conv[0]:
        err = EstimationError(
            f"no pose fits the reading: best residual {resid[0]:.3g} m/s^2 after {int(it[0])} iterations "
            "(check the sensor mounts, the probe's track and length and the pipe's OD and incline)"
        )
        err.residual_mps2 = float(resid[0])  # the best fit, for a diagnosis (estimation.refusal)
        raise err
    return InverseResult(float(a[0]), float(w[0]), cov[0], float(resid[0]), int(it[0]), True)


def _solve_lm(y, r_bs, s, probe, pipe, g, heading_hint, prior, max_iter):
    """``scipy.optimize.least_squares(method="lm")`` from each start; one reading y (k, 3)."""
    from scipy.optimize import least_squares

    target, weight = _body_target(y, r_bs, s)
    a0, w0, used = _starts(target[None], probe, pipe, g, heading_hint, prior)
    starts = list(zip(a0[used], w0[used]))
    inv_s = (1.0 / s)[:, None]

    def fun(x):
        f, _, _ = reading_and_jacobian(x[0], x[1], probe, pipe, g)
        # r_i = (f_B @ R_i - y_i) / s_i, stacked
        return ((f @ r_bs - y) * inv_s).ravel()

    def jac(x):
        _, j, _ = reading_and_jacobian(x[0], x[1], probe, pipe, g)
        # J_i = R_i^T J / s_i, stacked
        return (np.einsum("kji,jb->kib", r_bs, j) * inv_s[..., None]).reshape(-1, 2)

    sols = []
    for a_start, w_start in starts:
        res = least_squares(
            fun, [a_start, w_start], jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15,
            max_nfev=max_iter * 10,
        )
        _, _, ok = reading_and_jacobian(res.x[0], res.x[1], probe, pipe, g)
        sols.append((res.x[0], res.x[1], 2.0 * res.cost, bool(ok) and res.status > 0, res.nfev, res.jac))
    a, w, chi2, conv, nfev = (np.array([[v[i] for v in sols]]) for i in range(5))
    pick = int(_select(a, w, chi2, conv, heading_hint, prior)[0])
    _, j_s, _ = reading_and_jacobian(a[0, pick], w[0, pick], probe, pipe, g)
    return _finish(a[:, pick], w[:, pick], j_s[None], weight, y[None], r_bs, probe, pipe, g, nfev[:, pick], conv[:, pick])


def solve_batch(
    readings,
    probe: Probe,
    pipe: Pipe,
    mounts=None,
    heading_hint: float = 0.0,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
    g: float = STANDARD_GRAVITY,
    sigma: float | Sequence[float] | None = None,
    max_iter: int = MAX_ITER,
    strict: bool = False,
) -> InverseResult:
    """N readings at once (vectorized damped Gauss-Newton, same side selection as :func:`solve`).

    Args:
        readings: (N, 3) one sensor or (N, k, 3) k sensors, m/s^2 in the
            sensors' frames.
        heading_hint: rad, a scalar or one per reading (N,).
        prior: (alpha (N,), omega (N,)) rad, or None.
        strict: raise EstimationError if any reading is unusable; otherwise
            such rows come back with ``ok`` False (their values finite but
            meaningless).
        Other arguments as :func:`solve`.
    Returns:
        InverseResult of arrays (N,), cov (N, 2, 2).
    Raises:
        GeometryError: the probe cannot rest on three contacts on this pipe.
    """
    y = np.asarray(readings, dtype=float)
    if y.ndim == 2:
        y = y[:, None, :]
    y, r_bs, s, mag, bad_mag = _prepare(y, mounts, sigma, g, 1)
    if prior is not None:
        prior = (np.asarray(prior[0], dtype=float)[:, None], np.asarray(prior[1], dtype=float)[:, None])
    hint = np.asarray(heading_hint, dtype=float)
    heading_hint = hint.reshape(-1, 1) if hint.ndim else float(hint)
    if y.shape[0] == 0:
        empty = np.zeros(0)
        return InverseResult(empty, empty, np.zeros((0, 2, 2)), empty, np.zeros(0, dtype=int), np.zeros(0, dtype=bool))
    a, w, cov, resid, it, conv = _solve_arrays(y, r_bs, s, probe, pipe, g, heading_hint, prior, max_iter)
    ok = conv & ~bad_mag
    if strict and not np.all(ok):
        bad = np.flatnonzero(~ok)
        why = "magnitude not near g" if bad_mag[bad[0]] else f"no pose fits, residual {resid[bad[0]]:.3g} m/s^2"
        raise EstimationError(f"{bad.size} of {y.shape[0]} readings unusable (first: index {bad[0]}, {why})")
    return InverseResult(a, w, cov, resid, it, ok)
